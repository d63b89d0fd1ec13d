"""Measurement in, USD material asset out: the stages of `usdbrdf convert` as one function.

read → (working colour space) → factorize [+ refine] → fit the UsdPreviewSurface
fallback → write the asset folder atomically [→ usdz]. Every stage is the
library's own; this module only wires them and gathers one report.
"""

from __future__ import annotations

import re
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .color import in_working_space
from .errors import InputError
from .memory import check_memory
from .reports import ConvertReport, FitReport, PreviewReport
from .samples import MeasuredBrdf, seeded_subset

__all__ = [
    "convert_measurement",
    "asset_name_for",
    "recommended_layout",
    "recommended_resolution",
    "PREVIEW_FIT_SAMPLES",
    "PREVIEW_FIT_TOL",
    "DENSE_SAMPLES",
    "RECOMMENDED_LAYOUTS",
]

#: What ``layout="recommended"`` can resolve to (:func:`recommended_layout`).
RECOMMENDED_LAYOUTS = ("pgp", "pqp")

#: The UsdPreviewSurface fit uses at most this many valid samples (a seeded subset) and stops at this relative
#: tolerance: seven parameters are determined long before 1.5M samples. Probe FLIP of the fallback (128²,
#: :mod:`usdbrdf.verify.probe`) with 60,000 samples to 1e-14 against 20,000 to 1e-10: paper_white 0.0850 /
#: 0.0850, acrylic_felt_green 0.4083 / 0.4083, vch_golden_yellow 0.6035 / 0.6034, cc_ibiza_sunset 0.6872 /
#: 0.6872, retro-gray-tape 0.8804 / 0.8804, ABC chrome 0.756 / 0.762, at 5.5 s → 2.7 s of fit on chrome (a
#: fit that runs beside the factor fit and took 8 s of a 20 s convert from it on two cores).
PREVIEW_FIT_SAMPLES = 20_000
PREVIEW_FIT_TOL = 1e-10


#: From this many valid samples on, a measurement counts as dense enough for 64² factors.
DENSE_SAMPLES = 100_000


def recommended_layout(brdf: MeasuredBrdf) -> str:
    """``pgp`` for isotropic data, ``pqp`` otherwise: what ``--layout recommended`` resolves to.

    p(w_o) g(θ_h, θ_d) p(w_i) holds the Fresnel and shadowing dependence on θ_d
    that the paper's p(w_o) q(h) p(w_i) cannot (measured: the four RGL
    materials verified at 256² have FLIP 0.08–0.17 with pgp at 32² against
    0.13–0.35 with pqp; docs/verify/README.md), and an isotropic BRDF needs
    no azimuth of h. Anisotropic data keeps the paper's pqp.
    """
    return "pgp" if brdf.isotropic else "pqp"


def recommended_resolution(brdf: MeasuredBrdf) -> int:
    """64 texels per side for dense data (>= :data:`DENSE_SAMPLES` valid samples), else 32.

    Sparse measurements (an RGL file has about 7,000 valid samples) leave most
    texels of a 64² map held by one or two samples; at 32² the refinement does
    not chase their noise (FLIP 0.076 against 0.094 on RGL white paper).
    """
    return 64 if brdf.valid_count >= DENSE_SAMPLES else 32


def largest_map_texels(layout: str, resolution: int | None) -> int:
    """Factor-map texels (over the factor textures) of the largest layout a conversion may fit: what its memory
    grows with (:mod:`usdbrdf.memory`). ``auto`` tries every default candidate; ``recommended`` and a named
    layout without a resolution may take 64²."""
    from .factor.lobes import default_material_candidates
    from .factor.layouts import get_layout

    if layout == "auto":
        sizes = [(name, resolution or r) for iso in (True, False) for name, r in default_material_candidates(None, iso)]
    else:
        names = {"pgp", "pqp"} if layout == "recommended" else {layout}
        sizes = [(name, resolution or 64) for name in names]
    return max(sum(t.resolution ** 2 for t in get_layout(name, r).factor_textures) for name, r in sizes)


def asset_name_for(path: str | Path) -> str:
    """A USD identifier from a file name: letters, digits and underscores, not starting with a digit."""
    from .usd.material import MAX_NAME_LENGTH

    stem = Path(path).name.split(".")[0]
    name = re.sub(r"[^A-Za-z0-9_]", "_", stem)[:MAX_NAME_LENGTH - 2] or "material"
    return f"m_{name}" if name[0].isdigit() else name


def usdz_path_for(out_dir: Path) -> Path:
    """``DIR.usdz`` beside the asset folder: the folder's whole name plus ``.usdz`` (``o_v1.2`` → ``o_v1.2.usdz``)."""
    return out_dir.parent / f"{out_dir.name}.usdz"


#: A fit whose largest value over the hemisphere² exceeds the measurement's largest by this factor has diverged
#: where the data says nothing (the sparse paint of the reports reached 1e14 with data of at most 28 /sr); it is
#: refused rather than written. Generous on purpose: a measurement that misses a lobe's peak is no divergence.
DIVERGENCE_FACTOR = 1e3
#: Direction pairs, uniform over the hemisphere², on which that largest value is looked for (besides the data's).
DIVERGENCE_PAIRS = 20_000


def check_fit_range(fac, brdf: MeasuredBrdf, source) -> None:
    """Refuse (one InputError) a factorization that reaches far beyond its measurement (:data:`DIVERGENCE_FACTOR`)."""
    import numpy as np

    from .geometry import uniform_hemisphere

    top = float(np.max(np.abs(brdf.values[brdf.valid]), initial=0.0))
    wi = np.concatenate([uniform_hemisphere(DIVERGENCE_PAIRS, 11), brdf.wi[brdf.valid]])
    wo = np.concatenate([uniform_hemisphere(DIVERGENCE_PAIRS, 12), brdf.wo[brdf.valid]])
    with np.errstate(all="ignore"):
        model = np.asarray(fac.evaluate(wi, wo), dtype=np.float64)
    reach = float(np.max(np.where(np.isfinite(model), model, np.inf), initial=0.0))
    if reach > DIVERGENCE_FACTOR * top and reach > 0.0:
        raise InputError(f"{source}: the fit diverged where the data is silent: it reaches {reach:.4g} /sr, the "
                         f"measurement at most {top:.4g} /sr; not written (try a lower --resolution or a named "
                         "--layout)")


#: How much worse (probe FLIP) than its own UsdPreviewSurface fallback a factored result may be and still be
#: written: ties within the probe's own repeatability, not a real loss.
FALLBACK_TOLERANCE = 0.005
#: A factored result at or below this probe FLIP is faithful on its own and is written even where the fallback
#: is closer still (data that one GGX lobe describes exactly, a Lambertian say, where both look alike).
FAITHFUL_FLIP = 0.05


def check_not_worse_than_fallback(fac, preview, judge, source) -> None:
    """Refuse (one InputError) a factorization whose probe FLIP is worse than its own fallback's (and not faithful
    on its own, :data:`FAITHFUL_FLIP`): the asset would draw worse in Storm than a plain UsdPreviewSurface, while
    saying it converted."""
    factored = fac.diagnostics.get("judge")
    factored = float(judge(fac)) if factored is None else float(factored)
    fallback = float(judge(preview))
    fac.diagnostics["judge_fallback"] = fallback
    if factored > fallback + FALLBACK_TOLERANCE and factored > FAITHFUL_FLIP:
        raise InputError(f"{source}: the factored fit is worse than its own UsdPreviewSurface fallback (probe FLIP "
                         f"{factored:.3f} against {fallback:.3f}); not written (try another --layout or "
                         "--resolution)")


def _check_outputs(source: Path, out_dir: Path, usdz: bool) -> None:
    """Refuse, before any work, outputs that would replace what the tool did not write (one line each)."""
    from .atomic import check_output_dir, check_output_file
    from .errors import check_utf8_path

    check_utf8_path(source, "input file")
    check_utf8_path(out_dir.absolute(), "output folder")
    check_output_dir(out_dir)
    try:
        inside = source.resolve().is_relative_to(out_dir.resolve())
    except OSError:
        inside = False
    if inside:
        raise InputError(f"{out_dir}: holds the input {source}; the output folder is replaced whole, so write it "
                         "elsewhere")
    if usdz:
        check_output_file(usdz_path_for(out_dir), inputs=[source])


def convert_measurement(
    source: str | Path,
    out_dir: str | Path,
    name: str | None = None,
    layout: str | None = None,
    resolution: int | None = None,
    smoothness: float | None = None,
    refine: bool | None = None,
    loss: str | None = None,
    lods: list[int] | None = None,
    color_space: str | None = None,
    file_format: str | None = None,
    usdz: bool = False,
    budget: int | None = None,
    backend: str = "auto",
    format: str | None = None,
    judge: str | None = None,
    progress=None,
) -> ConvertReport:
    """Convert one measurement file into a material asset folder; returns its report (``to_dict()``: the JSON).

    ``layout="auto"`` (the default) fits the candidates of
    :func:`usdbrdf.factor.lobes.default_material_candidates` (at ``resolution``
    if given) within ``budget`` bytes (default
    :data:`usdbrdf.factor.lobes.DEFAULT_BUDGET`) and keeps the one with the
    lowest error; a named layout is fitted by
    :func:`usdbrdf.factor.lobes.fit_material`. ``judge`` says what "error"
    means for that choice and for keeping the refinement: ``"probe"`` (the
    default) is the HDR-FLIP of a small CPU render of the verifier's default
    scene (:func:`usdbrdf.verify.probe.probe_judge`), ``"held-out"`` the
    held-out ``render_rmse``. ``loss`` is kept for compatibility: the fit's
    refinement minimises the render-weighted error. A setting left None takes its default from
    :class:`usdbrdf.settings.ConvertSettings` (``auto``, refined, ``lin_rec709``, ``usda``, ``probe``).
    """
    from . import read
    from .ggx_fit import fit_ggx
    from .factor import DEFAULT_SMOOTHNESS
    from .factor.lobes import auto_material, default_material_candidates, fit_material
    from .usd import write_material_asset, write_usdz
    from .settings import convert_settings
    from .usd.material import check_identifier

    settings = convert_settings(name=name, layout=layout, resolution=resolution, refine=refine, smoothness=smoothness,
                                loss=loss, color_space=color_space, file_format=file_format, format=format,
                                budget=budget, judge=judge)
    layout, refine, judge = settings.layout, settings.refine, settings.judge
    color_space, file_format = settings.color_space, settings.file_format
    progress = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    name = name or asset_name_for(source)
    check_identifier("asset name", name)  # before the fit, not after it
    out_dir = Path(out_dir)
    _check_outputs(Path(source), out_dir, usdz)
    check_memory(largest_map_texels(layout, resolution), source, f"converting {source}")
    brdf = in_working_space(read(source, format=format), color_space)
    smoothness = DEFAULT_SMOOTHNESS if smoothness is None else smoothness

    def fit_progress(stage: str, fraction: float) -> None:
        progress(f"fit {stage}", fraction)

    scorer = None
    if judge == "probe":
        from .verify.probe import probe_judge

        progress("probe reference render", 0.0)
        scorer = probe_judge(brdf)

    # The preview fit needs only the measurement: it runs beside the factor fit, on the second core (its
    # work is compiled JAX, which releases the interpreter while it computes). Results do not depend on it.
    preview_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="usdbrdf-preview")
    preview_future = preview_pool.submit(fit_ggx, seeded_subset(brdf, PREVIEW_FIT_SAMPLES), model="preview",
                                        tol=PREVIEW_FIT_TOL)
    preview_pool.shutdown(wait=False)

    if layout == "auto":
        candidates = None
        if resolution is not None:
            candidates = [(candidate, resolution) for candidate, _ in default_material_candidates(brdf)]
        fac = auto_material(brdf, budget, candidates, refine=refine, smoothness=smoothness, backend=backend,
                            judge=scorer, progress=fit_progress, flat_table=resolution is None)
    else:
        if layout == "recommended":
            layout = recommended_layout(brdf)
        if resolution is None:
            resolution = recommended_resolution(brdf)
        fac = fit_material(brdf, layout, resolution, smoothness, refine, backend=backend, judge=scorer,
                           progress=fit_progress)
    check_fit_range(fac, brdf, source)
    progress("preview surface fit", 0.0)
    ggx = preview_future.result()
    progress("preview surface fit", 1.0)
    if scorer is not None:
        check_not_worse_than_fallback(fac, ggx, scorer, source)
    progress("write asset", 0.0)
    written = write_material_asset(
        fac, out_dir, name, preview=ggx.asset_preview(), source_path=source, lods=lods,
        color_space=color_space, file_format=file_format,
    )
    progress("write asset", 1.0)
    report = ConvertReport(
        asset=written,
        fit=FitReport.of(brdf, fac, time.perf_counter() - t0),
        preview=PreviewReport.of(ggx),
        color_space=color_space,
    )
    if usdz:
        layer = out_dir / written["layer"]
        report.usdz = str(write_usdz(layer, usdz_path_for(out_dir)))
    report.seconds = time.perf_counter() - t0
    return report
