"""Measurement in, USD material asset out: the stages of `usdbrdf convert` as one function.

read → (working colour space) → factorize [+ refine] → fit the fallbacks
(UsdPreviewSurface, OpenPBR Surface) → write the asset folder atomically [→ usdz]. Every stage is the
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
from .reports import ConvertReport, FitReport, OpenPbrReport, PreviewReport
from .samples import MeasuredBrdf, seeded_subset

__all__ = [
    "convert_measurement",
    "asset_name_for",
    "judge_for",
    "fit_judged",
    "PREVIEW_FIT_SAMPLES",
    "PREVIEW_FIT_TOL",
    "OPENPBR_FIT_SAMPLES",
]

#: The UsdPreviewSurface fit uses at most this many valid samples (a seeded subset) and stops at this relative
#: tolerance: seven parameters are determined long before 1.5M samples (the measured comparison, fallback probe
#: FLIP with more samples and a tighter tolerance, is in docs/tuning.md).
PREVIEW_FIT_SAMPLES = 20_000
PREVIEW_FIT_TOL = 1e-10
#: The OpenPBR fit's seeded subset (its BRDF costs several times the preview's per sample; fit times in
#: docs/tuning.md).
OPENPBR_FIT_SAMPLES = 10_000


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


#: With the held-out judge, a factored result at or below this held-out render_rmse is faithful on its own.
FAITHFUL_RENDER_RMSE = 0.05


def check_not_worse_than_fallback(fac, preview, judge, source, brdf: MeasuredBrdf | None = None) -> None:
    """Refuse (one InputError) a factorization that its judge scores worse than its own UsdPreviewSurface fallback
    (and not faithful on its own): the asset would draw worse in Storm than a plain UsdPreviewSurface, while
    saying it converted. With the probe judge: probe FLIP (:data:`FAITHFUL_FLIP`); without one (``brdf``
    given): render_rmse on the fit's own held-out samples (:func:`usdbrdf.factor.lobes.held_out_part`),
    both models on the same samples and ε (:data:`FAITHFUL_RENDER_RMSE`). Scattered data gets the held-out
    comparison either way, recorded per channel in ``diagnostics["held_out"]``."""
    from .factor.sampling import has_dense_evaluator

    if brdf is not None and (judge is None or not has_dense_evaluator(brdf)):
        from .factor.lobes import as_stored, held_out_part
        from .metrics import held_out_render_errors

        # the fit's own split (its seed): the one a refit's record of the choice was measured on
        held, method = held_out_part(brdf, int((fac.settings or {}).get("seed", 0)))
        refit = fac.diagnostics.get("refit") or {}
        if refit.get("kept"):  # the asset holds a refit that saw these samples: the choice's fit never did
            errors = {"factored": refit["choice_held_out"],
                      **held_out_render_errors({"fallback": preview.evaluate}, held)}
        else:
            errors = held_out_render_errors({"factored": as_stored(fac).evaluate, "fallback": preview.evaluate}, held)
        factored, fallback = errors["factored"], errors["fallback"]
        fac.diagnostics["held_out"] = {**errors, "samples": method}
        f, g = factored["render_rmse"], fallback["render_rmse"]
        if judge is None and not f <= g + FALLBACK_TOLERANCE and not f <= FAITHFUL_RENDER_RMSE:
            raise InputError(f"{source}: the factored fit is worse than its own UsdPreviewSurface fallback on the "
                             f"held-out samples (render_rmse {f:.3f} against {g:.3f}); not written (try another "
                             "--layout or --resolution)")
    if judge is None:
        return
    factored = fac.diagnostics.get("judge")
    factored = float(judge(fac)) if factored is None else float(factored)
    fallback = float(judge(preview))
    fac.diagnostics["judge_fallback"] = fallback
    if factored > fallback + FALLBACK_TOLERANCE and factored > FAITHFUL_FLIP:
        raise InputError(f"{source}: the factored fit is worse than its own UsdPreviewSurface fallback (probe FLIP "
                         f"{factored:.3f} against {fallback:.3f}); not written (try another --layout or "
                         "--resolution)")


def judge_for(name: str, brdf: MeasuredBrdf):
    """The judge ``settings.judge`` names for data with a dense evaluator: ``probe`` the probe render's FLIP
    (:func:`usdbrdf.verify.probe.probe_judge`), ``held-out`` None (the held-out render error). Scattered data
    is judged by :func:`fit_judged`."""
    from .factor.sampling import has_dense_evaluator

    if name == "probe" and has_dense_evaluator(brdf):
        from .verify.probe import probe_judge

        return probe_judge(brdf)
    return None


def fit_judged(plan, brdf: MeasuredBrdf, progress=None):
    """(factorization, judge) of :meth:`usdbrdf.factor.FitPlan.fit` with the judge the settings name: the fit of
    ``convert`` and ``fit`` alike.

    Scattered data (no dense evaluator, :func:`usdbrdf.factor.sampling.has_dense_evaluator`) is fitted on its
    held-out samples first. Only where its interpolant — the reference the verifier renders,
    :func:`usdbrdf.interpolate.choose_interpolant` — predicts those samples better than that fit does is it
    fitted again with the probe against the interpolant (``probe``, the default judge): a sparse run's
    interpolant is a guess between the samples, and a probe would rank fits by how they copy the guess.
    ``diagnostics["judge_choice"]`` records both held-out errors and the decision. A fit of scattered data
    chosen on held-out samples is then fitted again on all of them (:func:`_refit`; ``diagnostics["refit"]``)."""
    from .factor.sampling import has_dense_evaluator

    name = plan.settings.judge
    if has_dense_evaluator(brdf) or name != "probe":
        judge = judge_for(name, brdf)
        fac = plan.fit(brdf, judge=judge, progress=progress)
        return (fac if judge is not None else _refit(plan, brdf, fac)), judge
    from .interpolate import with_interpolator
    from .verify.probe import probe_judge

    fac = plan.fit(brdf, judge=None, progress=progress)
    reference = with_interpolator(brdf)
    choice = reference.source.extra.get("interpolant") or {}
    interpolant = (choice.get("held_out_render_rmse") or {}).get(choice.get("chosen"), float("inf"))
    fitted = float((fac.diagnostics.get("holdout_errors") or {}).get("render_rmse", float("inf")))
    decision = {"interpolant_held_out_render_rmse": interpolant, "fit_held_out_render_rmse": fitted,
                "interpolant": choice.get("chosen")}
    if interpolant < fitted:
        judge = probe_judge(reference)
        fac = plan.fit(brdf, judge=judge, progress=progress)
        fac.diagnostics["judge_choice"] = {**decision, "judge": "probe against the interpolant (it predicts the "
                                                                "held-out samples better than the fit)"}
        return fac, judge
    fac.diagnostics["judge_choice"] = {**decision, "judge": "held-out samples (the fit predicts them better than "
                                                            "the interpolant)"}
    return _refit(plan, brdf, fac), None


def _refit(plan, brdf: MeasuredBrdf, fac):
    """The fit an asset of raw samples holds: the choice refitted on all of them
    (:func:`usdbrdf.factor.lobes.refit_on_all_samples`; dense data is returned as it is)."""
    from .factor.lobes import refit_on_all_samples

    return refit_on_all_samples(brdf, fac, backend=plan.backend, loss=plan.settings.loss)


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
    fallbacks: tuple[str, ...] | None = None,
    keep_fallback: bool | None = None,
    progress=None,
) -> ConvertReport:
    """Convert one measurement file into a material asset folder; returns its report (``to_dict()``: the JSON).

    The fit is :meth:`usdbrdf.factor.FitPlan.fit` of the settings (``auto``, the default, fits the registry's
    candidates within ``budget`` and keeps the one ``judge`` scores best: ``probe``, the default, is the
    HDR-FLIP of a small CPU render of the verifier's default scene, :func:`usdbrdf.verify.probe.probe_judge`;
    ``held-out`` the held-out ``render_rmse``). A setting left None takes its default from
    :class:`usdbrdf.settings.ConvertSettings`. Refused (InputError, nothing written): a fit that diverges
    (:func:`check_fit_range`) or that the judge scores worse than its own fallback
    (:func:`check_not_worse_than_fallback`). ``fallbacks`` (default both) names the fitted fallbacks the asset
    carries: ``preview`` (UsdPreviewSurface) and ``openpbr`` (OpenPBR Surface on ``outputs:mtlx:surface``); the
    UsdPreviewSurface is fitted either way, as the floor the factored fit must beat. ``keep_fallback``: where the
    factorization is refused, write an asset that keeps the fallbacks only
    (:func:`usdbrdf.usd.write_fallback_asset`) and report why (``fallback_only``) instead of refusing.
    """
    from . import read
    from .factor import FitPlan
    from .ggx_fit import fit_ggx
    from .openpbr_fit import fit_openpbr
    from .usd import write_fallback_asset, write_material_asset, write_usdz
    from .usd.material import check_identifier

    plan = FitPlan.of(name=name, layout=layout, resolution=resolution, refine=refine, smoothness=smoothness,
                      loss=loss, color_space=color_space, file_format=file_format, format=format, budget=budget,
                      judge=judge, fallbacks=fallbacks, keep_fallback=keep_fallback, backend=backend)
    color_space, file_format = plan.settings.color_space, plan.settings.file_format
    progress = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    name = name or asset_name_for(source)
    check_identifier("asset name", name)  # before the fit, not after it
    out_dir = Path(out_dir)
    _check_outputs(Path(source), out_dir, usdz)
    check_memory(plan.largest_map_texels(), source, f"converting {source}")
    brdf = in_working_space(read(source, format=format), color_space)

    def fit_progress(stage: str, fraction: float) -> None:
        progress(f"fit {stage}", fraction)


    # The preview fit needs only the measurement: it runs beside the factor fit, on the second core (its
    # work is compiled JAX, which releases the interpreter while it computes). Results do not depend on it.
    preview_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="usdbrdf-preview")
    preview_future = preview_pool.submit(fit_ggx, seeded_subset(brdf, PREVIEW_FIT_SAMPLES), model="preview",
                                        tol=PREVIEW_FIT_TOL)
    with_openpbr = "openpbr" in plan.settings.fallbacks
    openpbr_future = (preview_pool.submit(lambda: fit_openpbr(seeded_subset(brdf, OPENPBR_FIT_SAMPLES),
                                                              preview=preview_future.result()))
                      if with_openpbr else None)
    preview_pool.shutdown(wait=False)
    fac, scorer = fit_judged(plan, brdf, progress=fit_progress)
    def refusal(check, *args) -> str | None:
        """None where ``check`` passes; with keep_fallback, why it refuses (else its InputError propagates)."""
        try:
            check(*args)
        except InputError as exc:
            if not plan.settings.keep_fallback:
                raise
            return str(exc)
        return None

    refused = refusal(check_fit_range, fac, brdf, source)  # why the factorization is not written
    progress("preview surface fit", 0.0)
    ggx = preview_future.result()
    progress("preview surface fit", 1.0)
    if refused is None:
        refused = refusal(check_not_worse_than_fallback, fac, ggx, scorer, source, brdf)
    openpbr = None
    if openpbr_future is not None:
        progress("OpenPBR fit", 0.0)
        openpbr = openpbr_future.result()
        progress("OpenPBR fit", 1.0)
    progress("write asset", 0.0)
    preview_inputs = ggx.asset_preview() if "preview" in plan.settings.fallbacks else None
    openpbr_inputs = openpbr.asset_openpbr() if openpbr is not None else None
    if refused is not None:
        reason = refused.split(": ", 1)[-1].split("; not written")[0]
        written = write_fallback_asset(out_dir, name, f"the factorization was refused: {reason}",
                                       preview=preview_inputs, openpbr=openpbr_inputs, source_path=source,
                                       color_space=color_space, file_format=file_format)
    else:
        written = write_material_asset(
            fac, out_dir, name, preview=preview_inputs, openpbr=openpbr_inputs, source_path=source, lods=lods,
            color_space=color_space, file_format=file_format, with_preview="preview" in plan.settings.fallbacks,
        )
    progress("write asset", 1.0)
    report = ConvertReport(
        asset=written,
        fit=FitReport.of(brdf, fac, time.perf_counter() - t0),
        preview=PreviewReport.of(ggx),
        color_space=color_space,
        openpbr=OpenPbrReport.of(openpbr) if openpbr is not None else None,
        fallbacks=list(plan.settings.fallbacks),
        fallback_only=written.get("fallback_only"),
    )
    if usdz:
        layer = out_dir / written["layer"]
        report.usdz = str(write_usdz(layer, usdz_path_for(out_dir)))
    report.seconds = time.perf_counter() - t0
    return report
