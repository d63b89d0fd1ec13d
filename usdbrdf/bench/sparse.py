"""Sparse gonioreflectometer cases: dense truths sampled as an in-plane goniometer does, converted as a user would.

Each case samples a truth at a few incidences in one plane (φ_i = 0) and about 180 outgoing directions
each — :data:`SPREAD_FRACTION` of them spread over the hemisphere by a Fibonacci lattice turned per
incidence, the rest within :data:`NEAR_MIRROR_DEG` of the mirror direction, where goniometers measure
densely — optionally with multiplicative log-normal noise, and writes them as the scattered CSV, which has no
evaluator of its own. The truths are the RGL files of ``../shared/data`` (their own evaluator is the dense
truth), an analytic GGX with a dynamic range beyond 10⁴, and the ALTA tape as it is (real sparse data, no
denser truth).

:func:`run_sparse_case` converts the file with ``convert``'s defaults, validates the asset, measures the
factored material and its UsdPreviewSurface fallback on the conversion's own held-out samples (render-weighted,
per channel: the report's ``fit.held_out``, convert's own fallback floor), and where a dense truth exists
verifies the asset against it (``verify --source``: FLIP of the default scene). The bounds live in
tests/test_stiff.py; ``benchmarks/bench_sparse.py`` prints the table.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import geometry as _g
from ..samples import MeasuredBrdf

__all__ = ["SparseCase", "SPARSE_CASES", "sparse_case", "gonio_pairs", "build_sparse", "run_sparse_case",
           "SPREAD_FRACTION", "NEAR_MIRROR_DEG"]

#: Share of each incidence's outgoing directions spread over the hemisphere (the rest near the mirror direction).
SPREAD_FRACTION = 5 / 6
#: Outgoing directions near the mirror direction lie within this many degrees of it.
NEAR_MIRROR_DEG = 15.0
#: The eight incidences of an in-plane goniometer run.
PLANE8 = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)


@dataclass(frozen=True)
class SparseCase:
    """One sparse case: ``truth`` is ``rgl:<file stem>`` (../shared/data/rgl), ``ggx:<alpha>`` or ``file:<path
    under ../shared/data>`` (used as it is); ``incidences`` in degrees (φ_i = 0), ``outgoing`` directions each,
    ``noise`` the standard deviation of the log-normal factor on every value."""

    name: str
    truth: str
    incidences: tuple[float, ...] = PLANE8
    outgoing: int = 180
    noise: float = 0.0
    seed: int = 0
    expected: str = ""

    @property
    def dense_truth(self) -> bool:
        """Whether a denser truth than the samples exists (the verifier renders against it)."""
        return not self.truth.startswith("file:")


SPARSE_CASES: tuple[SparseCase, ...] = (
    SparseCase("paper_plane8", "rgl:paper_white_rgb", expected="matte paper, 8 incidences × 180"),
    SparseCase("felt_plane8", "rgl:acrylic_felt_green_rgb", expected="retro-reflective felt, 8 × 180"),
    SparseCase("vch_plane8", "rgl:vch_golden_yellow_rgb", expected="glossy coloured paint, 8 × 180"),
    SparseCase("cc_plane8", "rgl:cc_ibiza_sunset_rgb", expected="colour-shifting lacquer, 8 × 180"),
    SparseCase("vch_plane8_noise", "rgl:vch_golden_yellow_rgb", noise=0.1, expected="as vch, 10 % noise"),
    SparseCase("paper_plane8_noise", "rgl:paper_white_rgb", noise=0.1, expected="as paper, 10 % noise"),
    SparseCase("ggx_range", "ggx:0.06", expected="analytic GGX α 0.06: dynamic range beyond 10⁴"),
    SparseCase("felt_single", "rgl:acrylic_felt_green_rgb", incidences=(30.0,), outgoing=1500,
               expected="one incidence, 1,500 outgoing"),
    SparseCase("paper_grazing", "rgl:paper_white_rgb", incidences=(65.0, 70.0, 75.0, 80.0, 85.0), outgoing=300,
               expected="a plane of incidence at grazing angles only"),
    SparseCase("alta_tape", "file:alta/retro-gray-tape.dat", expected="the real ALTA tape, as measured"),
)


def sparse_case(name: str) -> SparseCase:
    for case in SPARSE_CASES:
        if case.name == name:
            return case
    raise KeyError(f"unknown sparse case {name!r}; known: {', '.join(c.name for c in SPARSE_CASES)}")


def gonio_pairs(incidences, outgoing: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo) of an in-plane goniometer run: per incidence θ_i (degrees, φ_i = 0) ``outgoing`` directions,
    :data:`SPREAD_FRACTION` on a Fibonacci lattice of the hemisphere turned by a seeded angle, the rest uniform
    within :data:`NEAR_MIRROR_DEG` of the mirror direction (seeded)."""
    rng = np.random.default_rng(seed)
    n_spread = int(round(outgoing * SPREAD_FRACTION))
    n_mirror = outgoing - n_spread
    k = np.arange(n_spread) + 0.5
    z = 1.0 - k / n_spread  # equal-area rings of the hemisphere
    phi_lattice = math.pi * (3.0 - math.sqrt(5.0)) * k
    wis, wos = [], []
    for theta in incidences:
        t = math.radians(float(theta))
        wi = np.array([math.sin(t), 0.0, math.cos(t)])
        phi = phi_lattice + 2.0 * math.pi * rng.random()
        r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
        spread = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
        mirror = np.array([-wi[0], -wi[1], wi[2]])
        # uniform in the cap of half-angle NEAR_MIRROR_DEG about the mirror direction
        cap = 1.0 - rng.random(n_mirror) * (1.0 - math.cos(math.radians(NEAR_MIRROR_DEG)))
        a = 2.0 * math.pi * rng.random(n_mirror)
        local = np.stack([np.sqrt(1.0 - cap * cap) * np.cos(a), np.sqrt(1.0 - cap * cap) * np.sin(a), cap], axis=-1)
        tangent = _g.normalize(np.cross([0.0, 1.0, 0.0], mirror))
        bitangent = np.cross(mirror, tangent)
        near = local[:, :1] * tangent + local[:, 1:2] * bitangent + local[:, 2:] * mirror
        wo = np.concatenate([spread, near[near[:, 2] > 0.02]])
        wis.append(np.repeat(wi[None], len(wo), axis=0))
        wos.append(wo)
    return _g.normalize(np.concatenate(wis)), _g.normalize(np.concatenate(wos))


def _truth(case: SparseCase, shared: Path) -> MeasuredBrdf | None:
    """The dense truth as a measurement with its evaluator (None for a ``file:`` case)."""
    from .. import read

    kind, _, arg = case.truth.partition(":")
    if kind == "rgl":
        return read(shared / "rgl" / f"{arg}.bsdf")
    if kind == "ggx":
        from ..analytic import Microfacet, as_measurement

        model = Microfacet(distribution="ggx", alpha_x=float(arg), f0=(0.9, 0.7, 0.4), kd=(0.005, 0.008, 0.01))
        return as_measurement(model, _g.uniform_hemisphere(16, 0), _g.uniform_hemisphere(16, 1))
    return None


def build_sparse(case: SparseCase, shared: Path) -> tuple[MeasuredBrdf, MeasuredBrdf | None]:
    """(the sparse samples, without an evaluator; the dense truth or None)."""
    from .. import read

    truth = _truth(case, shared)
    if truth is None:
        sparse = read(shared / case.truth.partition(":")[2])
        return replace(sparse, evaluator=None), None
    wi, wo = gonio_pairs(case.incidences, case.outgoing, case.seed)
    values = np.asarray(truth.evaluate(wi, wo), dtype=np.float64).reshape(len(wi), -1)
    if case.noise > 0:
        rng = np.random.default_rng(case.seed + 1)
        values = values * np.exp(case.noise * rng.standard_normal(values.shape))
    valid = np.all(np.isfinite(values), axis=1) & (wi[:, 2] > 0) & (wo[:, 2] > 0)
    sparse = MeasuredBrdf(wi=wi, wo=wo, values=np.where(valid[:, None], values, 0.0), weights=np.ones(len(wi)),
                          valid=valid, channels=truth.channels, color_space=truth.color_space,
                          isotropic=truth.isotropic)
    return sparse, truth


def run_sparse_case(case: SparseCase, out_dir: str | Path, shared: str | Path, size: int = 128) -> dict:
    """Convert ``case`` as a user would and measure it (the module docstring); returns one row of the table.

    ``outcome`` is ``converted`` or ``refused`` (with ``error``: convert's one line)."""
    from ..errors import InputError
    from ..formats import write_measurement
    from ..usd import read_material_asset, validate_asset
    from ..verify import verify
    from ..verify.reference import PreviewGgx

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sparse, truth = build_sparse(case, Path(shared))
    path = write_measurement(sparse, out / f"{case.name}.csv")
    incid = len(np.unique(np.round(sparse.wi[:, 2], 9)))
    row: dict = {"case": case.name, "samples": int(sparse.valid.sum()), "incidences": incid,
                 "channels": sparse.num_channels,
                 "dynamic_range": float(sparse.values.max() / max(np.quantile(sparse.values[sparse.values > 0], 0.01),
                                                                  1e-30))}
    t0 = time.perf_counter()
    from ..convert import convert_measurement

    try:
        report = convert_measurement(path, out / case.name)
    except InputError as exc:
        row.update(outcome="refused", error=str(exc), convert_seconds=time.perf_counter() - t0)
        return row
    row["convert_seconds"] = time.perf_counter() - t0
    layer = out / case.name / report.asset["layer"]
    validation = validate_asset(layer)
    fac = read_material_asset(layer)
    from pxr import Usd, UsdShade

    stage = Usd.Stage.Open(str(layer))
    material = next(UsdShade.Material(p) for p in stage.Traverse() if p.IsA(UsdShade.Material))
    preview = PreviewGgx.from_material(material)
    scales = [float(v) for v in np.ravel(fac.scale)]
    row.update(outcome="converted", layout=fac.layout.name, resolution=fac.layout.resolution, valid=validation.ok,
               scale_min=min(scales), scale_max=max(scales), selected_by=report.fit.selected_by,
               held_out=report.fit.held_out)
    if truth is not None:
        t1 = time.perf_counter()
        source = truth.source.path if case.truth.startswith("rgl:") else None
        if source is not None:
            v = verify(layer, out / f"{case.name}_verify", size=size, frames=0, table_shape=None, truth=source)
            row.update(flip_factored=v.flip_factored, flip_fallback=v.flip_fallback)
        else:  # an analytic truth: the probe against the model itself
            from ..verify.probe import Probe

            probe = Probe(truth.evaluate, size)
            row.update(flip_factored=probe.flip(fac.evaluate), flip_fallback=probe.flip(preview.evaluate))
        row["verify_seconds"] = time.perf_counter() - t1
    return row
