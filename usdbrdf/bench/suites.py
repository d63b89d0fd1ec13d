"""Benchmark inputs: the ABC-MERL suite, the real RGL files, any measurement file, and the stiff suite.

Every bench input is a :class:`BenchMaterial`: training samples (what a fit
sees, *without* an evaluator, so that no method reads the truth between the
samples), held-out samples (where the errors are measured), and optionally a
measurement file that the verifier uses as its reference.

* **ABC-MERL** (:func:`abc_merl_suite`): the published ABC fits of the 100
  MERL materials (Löw et al. 2012), evaluated at a subsampled MERL cell grid:
  ``samples`` cells drawn at random (seeded) from the 1,458,000 cell centres
  with both directions above the horizon, weighted by the cell measure
  (:func:`usdbrdf.formats.merl.merl_cell_weights`). The full grid takes ~6 s
  per fit on a 2-core machine; a subsample keeps a 20-material run within
  minutes and keeps MERL's distribution of pairs. Held-out: ``samples // 4``
  *other* cells, each pair rotated about the normal by a random azimuth (the
  value is the same by isotropy, and a render sees every azimuth, while MERL
  cells all have φ_h = 0). :data:`ABC_MERL_SUBSET` is the 20-material subset
  the documentation uses (diffuse, plastic/paint, metal).
* **RGL** (:func:`file_suite`): each file read as it is; a seeded 20 % of the
  valid samples is held out, the rest trains. The file is the verifier's
  reference.
* **stiff** (:data:`STIFF_CASES`): generated hostile inputs, each with the
  behaviour it is expected to show written next to it; tests/test_stiff.py
  holds the bound each must meet and checks every one (:func:`run_stiff_case`
  does the work).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..samples import MeasuredBrdf, SourceInfo

__all__ = [
    "BenchMaterial",
    "ABC_MERL_SUBSET",
    "ABC_MIN_COS",
    "abc_merl_suite",
    "file_suite",
    "rgl_files",
    "StiffCase",
    "STIFF_CASES",
    "stiff_case",
    "stiff_suite",
    "run_stiff_case",
    "quantize_8bit",
]

#: 20 MERL materials spanning the suite: 5 diffuse/fabric, 8 plastics and paints, 7 metals
#: and metallic paints (chosen by their ABC parameters: B from 12 to 8e6, kd from 0 to 0.33).
ABC_MERL_SUBSET = (
    "white-diffuse-bball", "pink-felt", "blue-fabric", "white-fabric2", "light-brown-fabric",
    "gray-plastic", "red-plastic", "yellow-matte-plastic", "green-acrylic", "specular-black-phenolic",
    "white-paint", "teflon", "dark-red-paint",
    "chrome", "aluminium", "brass", "nickel", "steel", "gold-metallic-paint", "two-layer-silver",
)


@dataclass(eq=False)
class BenchMaterial:
    """One material of a bench run: training and held-out samples, and the verifier's reference file.

    ``source`` is a measurement file or a callable ``source(dir) -> path`` that
    writes one on demand (the ABC materials write a MERL table, 35 MB, only
    when the verifier needs it).
    """

    name: str
    group: str
    train: MeasuredBrdf
    test: MeasuredBrdf
    source: str | Path | Callable[[Path], Path] | None = None
    notes: str = ""
    evaluator: Callable | None = None

    def train_with_evaluator(self) -> MeasuredBrdf:
        """The training samples with the format's evaluator attached (what the separable baselines build
        their texel-pair matrix from, as they would from a real MERL or RGL file)."""
        return replace(self.train, evaluator=self.evaluator) if self.evaluator is not None else self.train

    def source_file(self, work: Path) -> Path | None:
        """The reference measurement file, written into ``work`` if it is generated."""
        if self.source is None or isinstance(self.source, (str, Path)):
            return None if self.source is None else Path(self.source)
        return Path(self.source(Path(work)))


def _no_evaluator(brdf: MeasuredBrdf) -> MeasuredBrdf:
    return replace(brdf, evaluator=None)


def _resolve_names(materials, names: list[str]) -> list[str]:
    """``materials``: None (the 20-subset), an int N (the first N of the subset, then of the table), or names."""
    from ..analytic import abc_material

    if materials is None:
        return list(ABC_MERL_SUBSET)
    if isinstance(materials, int) or (isinstance(materials, str) and materials.isdigit()):
        n = int(materials)
        if n <= 0:
            raise InputError(f"--materials must be >= 1, got {n}")
        order = list(ABC_MERL_SUBSET) + [m for m in names if m not in ABC_MERL_SUBSET]
        return order[:n]
    if isinstance(materials, str):
        materials = [m for m in materials.split(",") if m.strip()]
    return [abc_material(m).material for m in materials]


#: Smallest cos θ of either direction of an ABC-MERL cell that is used (θ ≤ 87.1°), see :func:`abc_merl_suite`.
ABC_MIN_COS = 0.05


def abc_merl_suite(materials=None, samples: int = 20_000, seed: int = 0, min_cos: float = ABC_MIN_COS) -> list[BenchMaterial]:
    """ABC fits of MERL materials at a subsampled MERL cell grid (module docstring).

    Cells with cos θ_i or cos θ_o below ``min_cos`` are left out of training and held-out sets: the ABC
    model has a 1/(cos θ_i cos θ_o) factor and reaches 1e4 /sr in MERL's near-horizon cells (θ_d → 90°),
    which a real measurement does not; with them, every method's log-space error is dominated by a few
    cells at the horizon (measured: white-diffuse-bball pqp 32² held-out log_rmse 0.32 with them, 0.034
    without them).
    """
    from .. import geometry as _g
    from ..analytic import abc_material, abc_material_names, as_measurement
    from ..formats.merl import merl_cell_directions, merl_cell_weights, write_merl

    wi_all, wo_all = merl_cell_directions()
    weights_all = merl_cell_weights()
    above = np.flatnonzero((wi_all[:, 2] >= min_cos) & (wo_all[:, 2] >= min_cos))
    rng = np.random.default_rng(seed)
    pick = rng.choice(above, size=min(len(above), int(samples) + int(samples) // 4), replace=False)
    train_idx, test_idx = np.sort(pick[: int(samples)]), np.sort(pick[int(samples):])
    phi = rng.uniform(0.0, 2.0 * math.pi, size=len(test_idx))
    test_wi = _g.rotate_about_z(wi_all[test_idx], phi)
    test_wo = _g.rotate_about_z(wo_all[test_idx], phi)
    out = []
    for name in _resolve_names(materials, abc_material_names()):
        model = abc_material(name)
        train = as_measurement(model, wi_all[train_idx], wo_all[train_idx], source_name=f"abc:{name}")
        train = replace(_no_evaluator(train), weights=np.array(weights_all[train_idx]))
        test = replace(as_measurement(model, test_wi, test_wo, source_name=f"abc:{name}"),
                       weights=np.array(weights_all[test_idx]))

        def source(work: Path, model=model, name=name) -> Path:
            path = Path(work) / f"{name}.binary"
            if not path.exists():
                write_merl(model, path)
            return path

        out.append(BenchMaterial(name, "abc-merl", train, test, source,
                                 notes=f"ABC fit (Löw 2012), {len(train_idx)} MERL cells", evaluator=model))
    return out


def rgl_files() -> list[Path]:
    """The four RGL measurements of the shared data folder (``USDBRDF_SHARED_DATA`` or ../shared/data)."""
    import os

    root = os.environ.get("USDBRDF_SHARED_DATA")
    base = Path(root) if root else Path(__file__).resolve().parents[3] / "shared" / "data"
    return sorted((base / "rgl").glob("*.bsdf"))


def file_suite(paths, holdout: float = 0.2, seed: int = 0, samples: int | None = None,
               group: str = "file") -> list[BenchMaterial]:
    """Measurement files: a seeded ``holdout`` share of the valid samples held out, the rest trains.

    ``samples`` caps the training samples (a seeded subset), for quick runs.
    """
    from ..formats import read_measurement

    out = []
    for p in paths:
        p = Path(p)
        brdf = read_measurement(p)
        idx = np.flatnonzero(brdf.valid & (brdf.weights > 0))
        rng = np.random.default_rng(seed)
        idx = rng.permutation(idx)
        n_test = max(1, int(round(holdout * len(idx))))
        test_idx, train_idx = np.sort(idx[:n_test]), np.sort(idx[n_test:])
        if samples is not None and len(train_idx) > samples:
            train_idx = np.sort(rng.choice(train_idx, size=int(samples), replace=False))
        mask = np.zeros(brdf.count, bool)
        mask[train_idx] = True
        train = _no_evaluator(brdf.subset(mask))
        mask = np.zeros(brdf.count, bool)
        mask[test_idx] = True
        test = brdf.subset(mask)
        name = p.name.split(".")[0]
        out.append(BenchMaterial(name, group, train, test, p,
                                 notes=f"{brdf.source.format}, {len(train_idx)} train / {len(test_idx)} held out",
                                 evaluator=brdf.evaluator))
    return out


# --- the stiff suite ------------------------------------------------------------------------


@dataclass(frozen=True)
class StiffCase:
    """A generated hostile input and what must happen to it.

    Attributes:
        name: short identifier.
        expected: the behaviour, in words (the documentation prints it).
        build: ``build() -> (train, test)`` measurements; for a case whose
            policy is to refuse the input, ``build`` raises the promised error.
        kind: "fit" (fit, write, read back, measure the held-out error),
            "refuse" (``build`` must raise ``error`` with ``match`` in the message),
            "half" (texel values beyond half range: rescale, never clamp),
            "quantize" (8-bit export against half).
        resolution, layout: what is fitted.
        error, match: for "refuse", the exception class and a substring of its message.
        fit_options: extra keyword arguments of :func:`usdbrdf.factor.factorize`.
    """

    name: str
    expected: str
    build: Callable[[], tuple]
    kind: str = "fit"
    resolution: int = 16
    layout: str = "pqp"
    error: type | None = None
    match: str = ""
    fit_options: dict = field(default_factory=dict)


def _pairs(n, seed):
    from ..analytic import sample_pairs

    return sample_pairs(n, "uniform", seed)


def _model_case(model, n=3000, n_test=1000, seed=1, pair_filter=None):
    from ..analytic import as_measurement

    def build():
        wi, wo = _pairs(n * (8 if pair_filter else 1), seed)
        ti, to = _pairs(n_test * (8 if pair_filter else 1), seed + 100)
        if pair_filter is not None:
            k = pair_filter(wi, wo)
            wi, wo = wi[k][:n], wo[k][:n]
            k = pair_filter(ti, to)
            ti, to = ti[k][:n_test], to[k][:n_test]
        return _no_evaluator(as_measurement(model, wi, wo)), as_measurement(model, ti, to)

    return build


def _near_mirror():
    from ..analytic import Microfacet
    from ..geometry import half_vector, normalize

    model = Microfacet(distribution="ggx", alpha_x=0.005, f0=(0.9, 0.9, 0.9), kd=(0.05, 0.05, 0.05))
    from ..analytic import as_measurement

    def build():
        wi, wo = _pairs(3000, 3)
        # a third of the pairs at the mirror configuration ± a few α, so that the lobe is sampled at all
        rng = np.random.default_rng(3)
        k = len(wi) // 3
        wo_m = wi[:k] * np.array([-1.0, -1.0, 1.0])
        wo_m = normalize(wo_m + rng.normal(scale=0.01, size=wo_m.shape))
        wo_m[:, 2] = np.abs(wo_m[:, 2]) + 1e-3
        wo = np.concatenate([normalize(wo_m), wo[k:]])
        ti, to = _pairs(1000, 103)
        return _no_evaluator(as_measurement(model, wi, wo)), as_measurement(model, ti, to)

    del half_vector
    return build


def _dynamic_range():
    """f = 10^(−6 + 11 h_z^8), grey: 1e-6 at grazing half vectors to 1e5 at the normal, a function of h only."""
    from ..geometry import half_vector

    def value(wi, wo):
        hz = half_vector(wi, wo)[:, 2]
        return np.repeat((10.0 ** (-6.0 + 11.0 * hz**8))[:, None], 3, axis=1)

    def build():
        wi, wo = _pairs(4000, 5)
        ti, to = _pairs(1000, 105)
        mk = lambda a, b: MeasuredBrdf(wi=a, wo=b, values=value(a, b), weights=np.ones(len(a)),  # noqa: E731
                                       valid=np.ones(len(a), bool))
        return mk(wi, wo), mk(ti, to)

    return build


def _black(zero_channel: bool):
    from ..analytic import Microfacet, as_measurement

    model = Microfacet(distribution="ggx", alpha_x=0.3, f0=(0.5, 0.5, 0.5), kd=(0.3, 0.3, 0.3))

    def build():
        out = []
        for n, seed in ((2000, 7), (500, 107)):
            b = as_measurement(model, *_pairs(n, seed))
            v = b.values.copy()
            if zero_channel:
                v[:, 1] = 0.0
            else:
                v[:] = 0.0
            out.append(replace(b, values=v, evaluator=None))
        return tuple(out)

    return build


def _merl_missing():
    """ABC gray-plastic as a MERL file with a third of the cells marked missing (−1), read back."""

    def build():
        import tempfile

        from ..analytic import abc_material, as_measurement
        from ..formats.merl import merl_cell_directions, merl_cell_weights, read_merl, write_merl_table

        model = abc_material("gray-plastic")
        wi, wo = merl_cell_directions()
        table = np.zeros((len(wi), 3))
        above = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        table[above] = model(wi[above], wo[above])
        missing = np.random.default_rng(9).random(len(wi)) < 1.0 / 3.0
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "missing.binary"
            write_merl_table(table.T.reshape(3, 90, 90, 180), path, missing=missing.reshape(90, 90, 180))
            brdf = read_merl(path)
        if brdf.valid[missing].any():
            raise AssertionError("missing cells read back as valid")
        rng = np.random.default_rng(10)
        usable = (wi[:, 2] >= ABC_MIN_COS) & (wo[:, 2] >= ABC_MIN_COS)  # as in abc_merl_suite
        train_idx = rng.choice(np.flatnonzero(brdf.valid & usable), size=20_000, replace=False)
        mask = np.zeros(brdf.count, bool)
        mask[train_idx] = True
        train = _no_evaluator(brdf.subset(mask))
        test_idx = rng.choice(np.flatnonzero(missing & usable), size=3000, replace=False)  # where nothing was measured
        test = as_measurement(model, wi[test_idx], wo[test_idx])
        return train, replace(test, weights=np.array(merl_cell_weights()[test_idx]))

    return build


def _nan_valid():
    def build():
        wi, wo = _pairs(100, 11)
        v = np.ones((100, 3))
        v[3, 1] = np.nan
        v[7, 0] = np.inf
        MeasuredBrdf(wi=wi, wo=wo, values=v, weights=np.ones(100), valid=np.ones(100, bool))
        raise AssertionError("unreachable: MeasuredBrdf accepted non-finite valid samples")

    return build


def _nan_masked():
    """NaN and Inf at samples marked invalid: ignored by the fit and the metrics."""
    from ..analytic import Microfacet, as_measurement

    model = Microfacet(distribution="ggx", alpha_x=0.3, kd=(0.2, 0.2, 0.2))

    def build():
        b = as_measurement(model, *_pairs(3000, 12))
        v, valid = b.values.copy(), b.valid.copy()
        v[::10, 0] = np.nan
        v[5::10, 2] = np.inf
        valid[::10] = valid[5::10] = False
        test = as_measurement(model, *_pairs(1000, 112))
        return replace(b, values=v, valid=valid, evaluator=None), test

    return build


def _nan_file():
    """A scattered CSV with a NaN value: the reader refuses the file, naming the line."""

    def build():
        import tempfile

        from ..formats import read_measurement
        from ..formats.scattered import write_scattered_csv

        wi, wo = _pairs(50, 13)
        v = np.ones((50, 3))
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "nan.csv"
            write_scattered_csv(path, wi, wo, v, ("R", "G", "B"))
            lines = path.read_text().splitlines()
            # replace the last value column of the 10th data row by "nan"
            head = next(i for i, line in enumerate(lines) if line and not line.startswith("#"))
            row = lines[head + 10].split(",")
            row[-1] = "nan"
            lines[head + 10] = ",".join(row)
            path.write_text("\n".join(lines) + "\n")
            read_measurement(path)
        raise AssertionError("unreachable: the reader accepted a NaN value")

    return build


def _negative(floor=None):
    """Dark Lambert (0.02/π) plus Gaussian noise σ = 0.01: 26 % of the entries negative."""
    from ..analytic import Lambert, as_measurement

    model = Lambert(albedo=(0.02, 0.02, 0.02)) if "albedo" in Lambert.__dataclass_fields__ else None

    def build():
        wi, wo = _pairs(4000, 14)
        truth = np.full((4000, 3), 0.02 / math.pi)
        noisy = truth + np.random.default_rng(14).normal(scale=0.01, size=truth.shape)
        train = MeasuredBrdf(wi=wi, wo=wo, values=noisy, weights=np.ones(4000), valid=np.ones(4000, bool))
        ti, to = _pairs(1000, 114)
        test = MeasuredBrdf(wi=ti, wo=to, values=np.full((1000, 3), 0.02 / math.pi), weights=np.ones(1000),
                            valid=np.ones(1000, bool))
        return train, test

    del model, as_measurement
    return build


def _grazing(wi, wo):
    c = math.cos(math.radians(75.0))
    return (wi[:, 2] < c) & (wo[:, 2] < c)


def _anisotropic():
    from ..analytic import Microfacet

    return Microfacet(distribution="ggx", alpha_x=0.5, alpha_y=0.01, f0=(0.5, 0.5, 0.5), kd=(0.1, 0.1, 0.1))


def _few():
    from ..analytic import Microfacet

    return Microfacet(distribution="ggx", alpha_x=0.3, f0=(0.5, 0.5, 0.5), kd=(0.2, 0.2, 0.2))


def _half_overflow():
    """A Lambert material scaled by 1e9 (f ≈ 3e8 /sr): every texel product far beyond half range."""
    from ..analytic import Lambert, as_measurement

    model = Lambert()

    def build():
        a = as_measurement(model, *_pairs(2000, 15))
        b = as_measurement(model, *_pairs(500, 115))
        return (replace(a, values=a.values * 1e9, evaluator=None), replace(b, values=b.values * 1e9, evaluator=None))

    return build


def _quantize_case():
    from ..analytic import Microfacet

    return Microfacet(distribution="ggx", alpha_x=0.2, f0=(0.5, 0.5, 0.5), kd=(0.1, 0.1, 0.1))


#: The stiff cases, each with its expected behaviour in words. The bounds each must meet live with the
#: tests that check them (tests/test_stiff.py), apart from the code they judge; the bench reports the
#: measured values.
STIFF_CASES: tuple[StiffCase, ...] = (
    StiffCase(
        "near_mirror",
        "GGX α = 0.005 (peak ≈ 2900 /sr), a third of the pairs within ~0.01 rad of the mirror direction, 32². "
        "The lobe is far narrower than a texel of q (≈ 3.6°): the fit cannot represent it and spreads the peak "
        "over a texel, so the held-out error is large (measured log_rmse 2.4 at 32², 2.0 at 128²). What must "
        "hold: finite, positive factors, no overshoot beyond 1.5× the largest measured value, and an asset "
        "that writes and reads back without NaN.",
        _near_mirror(), resolution=32),
    StiffCase(
        "dynamic_range",
        "Values from 1e-6 to 1e5 /sr (f = 10^(−6 + 11 h_z⁸)), fitted with floor 1e-13 so that nothing is "
        "floored. The log-space solve spans the 11 decades (finite, positive factors); the GPU's bilinear "
        "interpolation of *linear* texels across a ×5 step per texel near the peak biases it (measured "
        "log_rmse 0.55). q spans 11 decades, more than half float holds at full precision (≈ 8.4 decades of "
        "normal numbers below the writer's 2^14 ceiling), so the smallest texels become half subnormals: "
        "read-back differs by up to 0.12 relative (bound 0.25), never NaN or clamped.",
        _dynamic_range(), resolution=32,
        fit_options={"floor": 1e-13}),
    StiffCase(
        "black",
        "Every value 0. Every channel is dead: scale 0, the model evaluates to exactly 0, textures are finite "
        "(all ones) and write without NaN; cos_nrmse is 0/0, defined as 0 by the metric.",
        _black(False)),
    StiffCase(
        "zero_channel",
        "The G channel is 0 everywhere, R and B are GGX α = 0.3: G is dead (scale 0, exactly 0 output), "
        "R and B fit as usual.",
        _black(True)),
    StiffCase(
        "merl_third_missing",
        "ABC gray-plastic written as a MERL file with a random third of the cells −1 ('not measured') and "
        "read back: those cells are invalid (never fitted), the fit uses 20k measured cells, and the error "
        "measured at 3000 of the *missing* cells (the MERL pairs) stays within the bound. Cells with cos θ < 0.05 "
        "are left out as in the ABC-MERL suite, and floor 1e-8 is used: with the default floor (1e-4 × the "
        "robust maximum) 80 % of this material's cells are floored and log_rmse is 0.92 (see docs/accuracy.md).",
        _merl_missing(), resolution=32, fit_options={"floor": 1e-8}),
    StiffCase(
        "nan_valid_refused",
        "NaN and Inf at samples marked valid: MeasuredBrdf refuses them with InputError "
        "('valid samples have non-finite values') before any fit.",
        _nan_valid(), kind="refuse", error=InputError, match="non-finite values"),
    StiffCase(
        "nan_masked",
        "NaN and Inf at samples marked invalid (20 % of them): masked, never reach the fit or the metrics; "
        "the result is finite and as good as on clean data.",
        _nan_masked()),
    StiffCase(
        "nan_in_file_refused",
        "A scattered CSV with 'nan' in one value: the reader refuses the file with BrdfFormatError "
        "('NaN or infinite value'), naming the line.",
        _nan_file(), kind="refuse", error=InputError, match="NaN or infinite value"),
    StiffCase(
        "negative_26pct",
        "A dark Lambert (0.0064 /sr) plus noise σ = 0.01: 26 % of entries negative. Kept as measured and valid "
        "(NEGATIVE_POLICY), raised to the floor before the log; factors stay positive and finite. With the "
        "default floor (1e-4 × robust max ≈ 4e-6) the negative quarter becomes ln 4e-6 against ln 6e-3 and the "
        "log fit chases that noise: texels up to 1e9, cos_nrmse ≈ 1e3 against the noise-free truth (a known "
        "failure, bounded only in log_rmse); the 15-decade texels put the smallest into half subnormals, so "
        "the asset reads back within 2 % (not 0.2 %). See negative_26pct_floor for the remedy.",
        _negative()),
    StiffCase(
        "negative_26pct_floor",
        "The same data fitted with floor 0.1 (× robust max): negatives and small positives become 0.0037, the "
        "fit is stable and close to the truth (measured log_rmse 0.0012, cos_nrmse 0.32).",
        _negative(), fit_options={"floor": 0.1}),
    StiffCase(
        "grazing_only",
        "GGX α = 0.3 sampled only where both θ_i and θ_o exceed 75°: the rest of each map is filled by the "
        "smoothness term. Finite, positive everywhere; the error is bounded on held-out grazing pairs.",
        _model_case(_few(), n=2000, n_test=500, seed=16, pair_filter=_grazing)),
    StiffCase(
        "anisotropy_1_50",
        "GGX α_x = 0.5, α_y = 0.01 (1:50), pgp at 32²: an anisotropic lobe the isotropic-looking products can "
        "only approximate. Must be finite; the held-out log error is bounded loosely.",
        _model_case(_anisotropic(), n=4000, n_test=1000, seed=17), layout="pgp",
        resolution=32),
    StiffCase(
        "fewer_than_500",
        "300 samples of GGX α = 0.3 for a 16² pqp (768 texels a channel): under-determined, held by the "
        "smoothness term; finite, and the held-out error within the bound.",
        _model_case(_few(), n=300, n_test=1000, seed=18)),
    StiffCase(
        "half_overflow",
        "Lambert × 1e9 (1.6e8 /sr): the product is far beyond half range (65504). The asset writer rescales "
        "each texture with half_range_scale (scale moved into the material's channel scales) instead of "
        "clamping; write_factor_texture refuses unscaled texels with TextureError. The model read back "
        "from the asset equals the fitted one to half precision (relative 2e-3).",
        _half_overflow(), kind="half"),
    StiffCase(
        "quantize_8bit",
        "GGX α = 0.2 at 64²: the factor textures quantised to 8 bits (linear, per-channel max → 255, the "
        "common LDR export) against half float. Half adds < 1e-3 to the held-out log error; linear 8-bit "
        "adds more than half does (dark texels round to 0 or to a few levels) — measured and reported.",
        _model_case(_quantize_case(), n=6000, n_test=2000, seed=19), kind="quantize", resolution=64),
)


def stiff_case(name: str) -> StiffCase:
    """The stiff case called ``name``."""
    for c in STIFF_CASES:
        if c.name == name:
            return c
    raise InputError(f"no stiff case {name!r}; known: {', '.join(c.name for c in STIFF_CASES)}")


def stiff_suite() -> list[StiffCase]:
    """All stiff cases, in order."""
    return list(STIFF_CASES)


def quantize_8bit(texels: np.ndarray) -> np.ndarray:
    """Linear 8-bit quantisation of a positive factor map: per channel v → round(255 v / max) · max / 255."""
    t = np.asarray(texels, dtype=np.float64)
    hi = np.max(t.reshape(-1, t.shape[-1]), axis=0)
    hi = np.where(hi > 0, hi, 1.0)
    return np.round(t / hi * 255.0) * hi / 255.0


def _half_roundtrip(texels: np.ndarray) -> np.ndarray:
    from ..textures import half_range_scale

    s = half_range_scale(texels)
    return (texels / s).astype(np.float16).astype(np.float64) * s


def run_stiff_case(case: StiffCase, out_dir: str | Path, backend: str = "scipy") -> dict:
    """Run one stiff case: fit, write the asset (or the textures), read back, measure; returns a result dict.

    Keys: ``outcome`` ("fitted", "refused", "unexpected-success"), ``message``,
    ``errors`` (held-out, of the fitted model), ``errors_read_back`` (of the
    model read back from the written asset), ``finite`` (every texel, scale and
    held-out output finite), ``files_finite`` (every written texture read back
    has no NaN/Inf), ``fit_seconds``, and case-specific entries.
    """
    from ..factor import Factorization, factorize
    from ..metrics import brdf_errors

    out_dir = Path(out_dir)
    result: dict = {"case": case.name, "kind": case.kind, "expected": case.expected}
    if case.kind == "refuse":
        try:
            case.build()
        except Exception as exc:  # the promised error is checked by the caller
            result.update(outcome="refused", error_type=type(exc).__name__, message=str(exc),
                          as_promised=bool(case.error and isinstance(exc, case.error) and case.match in str(exc)))
            return result
        result.update(outcome="unexpected-success", as_promised=False)
        return result

    train, test = case.build()
    fac = factorize(train, layout=case.layout, resolution=case.resolution, backend=backend, **case.fit_options)
    result["fit_seconds"] = fac.diagnostics["fit_seconds"]
    result["samples"] = train.count
    m = test.valid
    pred = fac.evaluate(test.wi[m], test.wo[m])
    result["errors"] = brdf_errors(pred, test.values[m], test.wi[m], test.weights[m])
    result["dead_channels"] = fac.diagnostics.get("dead_channels", [])
    result["max_abs_output"] = float(np.max(np.abs(pred))) if pred.size else 0.0
    result["max_abs_output_per_channel"] = [float(x) for x in np.max(np.abs(pred), axis=0)] if pred.size else []
    result["asset_dir"] = str(out_dir / case.name)
    vmax = float(np.max(train.values[train.valid])) if train.valid.any() else 0.0
    result["max_output_ratio"] = result["max_abs_output"] / vmax if vmax > 0 else 0.0
    result["finite"] = bool(np.all(np.isfinite(pred)) and np.all(np.isfinite(fac.scale))
                            and all(np.all(np.isfinite(t)) for t in fac.textures.values()))
    result["min_texel"] = float(min(t.min() for t in fac.textures.values()))
    result["max_texel"] = float(max(t.max() for t in fac.textures.values()))
    result["max_texel_product"] = float(max(np.max(t) * np.max(fac.scale) for t in fac.textures.values()))

    if case.kind == "quantize":
        base = result["errors"]
        for label, q in (("half", _half_roundtrip), ("8bit_linear", quantize_8bit)):
            qf = Factorization(layout=fac.layout, textures={k: q(v) for k, v in fac.textures.items()},
                               scale=fac.scale, channels=fac.channels)
            e = brdf_errors(qf.evaluate(test.wi[m], test.wo[m]), test.values[m], test.wi[m], test.weights[m])
            result[f"errors_{label}"] = e
            result[f"{label}_log_rmse_increase"] = e["log_rmse"] - base["log_rmse"]
            result[f"{label}_cos_nrmse_increase"] = e["cos_nrmse"] - base["cos_nrmse"]

    # write the asset (as convert does) and read it back
    from ..textures import read_factor_texture
    from ..usd import read_material_asset, write_material_asset

    asset = out_dir / case.name
    written = write_material_asset(fac, asset, f"stiff_{case.name}")
    files = sorted(asset.rglob("*.exr"))
    finite_files = True
    for f in files:
        texels, _ = read_factor_texture(f)
        finite_files &= bool(np.all(np.isfinite(texels)))
    back = read_material_asset(asset / written["layer"])
    pred_back = back.evaluate(test.wi[m], test.wo[m])
    result["files"] = [str(f.relative_to(out_dir)) for f in files]
    result["files_finite"] = finite_files and bool(np.all(np.isfinite(pred_back)))
    result["errors_read_back"] = brdf_errors(pred_back, test.values[m], test.wi[m], test.weights[m])
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(pred_back - pred) / np.maximum(np.abs(pred), 1e-300)
    result["read_back_max_rel_diff"] = float(np.max(np.where(np.abs(pred) > 0, rel, np.abs(pred_back)))) if pred.size else 0.0
    result["outcome"] = "fitted"
    return result
