"""Choose a factor layout and resolution automatically, within a texture budget.

The seed paper names "finding good parameterizations automatically" as its
outlook. :func:`auto_factorize` does the simplest sound version of it: fit
every candidate (layout × resolution) whose textures fit the budget, measure
each on samples it was not fitted to, keep the lowest chosen error, and refit
the winner on all samples.

Why held-out samples: a finer texture has more texels, so on the samples it
was fitted to its error can only go down (sparse data, a few samples per
texel, is fitted ever more exactly); what is displayed is the model
*between* the samples. Measuring on held-out samples turns resolution into a
real trade-off between detail and overfitting, so a higher resolution wins
only where the data supports it.

The split is deterministic: the valid samples are permuted with
``numpy.random.default_rng(seed)`` and the first ``holdout`` fraction is held
out. A random permutation rather than every k-th sample, because
measurement files are ordered by angle: a stride can alias with the
measurement grid (RGL files are 8 incidences × N×N outgoing directions,
MERL tables are nested loops), and a contiguous block would hold out whole
incidence angles, testing extrapolation instead of fit. Held-out errors are
:func:`usdbrdf.metrics.brdf_errors` of the candidate evaluated as the GPU
evaluates it (:meth:`Factorization.evaluate`) at the held-out pairs as
measured.

Ties (equal chosen error to 1e-12 relative) go to the candidate with fewer
texture bytes. Candidates over the budget are listed in the table, marked
``within_budget = False``, and not fitted.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Callable, Iterable, Sequence

import numpy as np

from ..errors import InputError
from ..metrics import brdf_errors
from ..samples import DEFAULT_HOLDOUT, MeasuredBrdf, holdout_split
from .fit import DEFAULT_SMOOTHNESS, factorize
from .layouts import Layout, get_layout
from .model import Factorization, candidate_texture_bytes
from .refine import PQP_S  # noqa: F401  (registers the pqp+s layout that candidates may name)

__all__ = [
    "auto_factorize",
    "default_candidates",
    "holdout_split",
    "format_table",
    "ERRORS",
    "DEFAULT_RESOLUTIONS",
    "DEFAULT_HOLDOUT",
]

#: The errors a candidate can be chosen by (keys of :func:`usdbrdf.metrics.brdf_errors`).
ERRORS = ("log_rmse", "cos_nrmse", "rel_rmse")
#: Resolutions tried by :func:`default_candidates`.
DEFAULT_RESOLUTIONS = (16, 32, 64)

Progress = Callable[[str, float], None]


def default_candidates(brdf: MeasuredBrdf, refine: bool = False,
                       resolutions: Sequence[int] = DEFAULT_RESOLUTIONS) -> list[tuple[str, int]]:
    """(layout, resolution) pairs worth trying on ``brdf``.

    ``pq`` and ``pqp`` always; ``pgp`` (its middle factor is a function of
    θ_h, θ_d only) when the data is isotropic; ``pqp+s`` only with
    refinement, because the log solve leaves its additive term at zero, so
    without refinement it is ``pqp`` plus unused texture bytes.
    """
    names = ["pq", "pqp"]
    if brdf.isotropic:
        names.append("pgp")
    if refine:
        names.append(PQP_S.name)
    return [(n, int(r)) for n, r in itertools.product(names, resolutions)]


def _fit(brdf, layout, resolution, smoothness, backend, refine_loss, refine_maxiter, refine_smoothness):
    fact = factorize(brdf, layout, resolution, smoothness, backend)
    if refine_loss is not None:
        from .refine import refine

        fact = refine(fact, brdf, loss=refine_loss, maxiter=refine_maxiter, smoothness=refine_smoothness)
    return fact


def auto_factorize(
    brdf: MeasuredBrdf,
    budget_bytes: int,
    candidates: Iterable[tuple[str | Layout, int]] | None = None,
    error: str = "log_rmse",
    *,
    holdout: float = DEFAULT_HOLDOUT,
    seed: int = 0,
    refit: bool = True,
    smoothness: float = DEFAULT_SMOOTHNESS,
    backend: str = "auto",
    refine_loss: str | None = None,
    refine_maxiter: int = 200,
    refine_smoothness: float = 0.0,
    texture_dtype: str = "half",
    progress: Progress | None = None,
) -> tuple[Factorization, list[dict]]:
    """Fit every candidate within ``budget_bytes`` and keep the one with the lowest held-out ``error``.

    Args:
        brdf: the measurement.
        budget_bytes: most texture bytes (all textures, ``texture_dtype``, no mipmaps).
        candidates: (layout, resolution) pairs; None: :func:`default_candidates`.
        error: "log_rmse", "cos_nrmse" or "rel_rmse", measured on the held-out samples.
        holdout: fraction of valid samples held out (:func:`holdout_split`).
        seed: seed of the split.
        refit: refit the winner on all valid samples (else return the
            candidate fitted on the fit split).
        smoothness, backend: passed to :func:`usdbrdf.factor.factorize`.
        refine_loss: if given, every candidate is refined
            (:func:`usdbrdf.factor.refine.refine`) with this loss,
            ``refine_maxiter`` iterations and ``refine_smoothness``.
        texture_dtype: how texture bytes are counted ("half" as written).
        progress: optional ``progress(message, fraction)``.
    Returns:
        ``(best, table)``: the chosen :class:`Factorization` (its
        ``diagnostics["auto"]`` holds the table, the split and the choice)
        and one dict per candidate, in the order given, with ``layout``,
        ``resolution``, ``texture_bytes``, ``within_budget``, ``fitted``,
        ``fit_seconds``, ``fit_errors`` (on the fit split, as factorize
        measures), ``holdout_errors``, ``error`` (the chosen one, held out)
        and ``selected``.
    Raises:
        InputError: unknown error name, or no candidate fits the budget.
    """
    if error not in ERRORS:
        raise InputError(f"error must be one of {ERRORS}, got {error!r}")
    if not isinstance(budget_bytes, (int, np.integer)) or budget_bytes <= 0:
        raise InputError(f"budget_bytes must be a positive integer, got {budget_bytes!r}")
    cands = list(default_candidates(brdf, refine_loss is not None) if candidates is None else candidates)
    if not cands:
        raise InputError("auto_factorize: no candidates given")
    fit_mask, held_mask = holdout_split(brdf, holdout, seed)
    train, held = brdf.subset(fit_mask), brdf.subset(held_mask)

    table: list[dict] = []
    for layout, resolution in cands:
        lay = get_layout(layout, resolution)
        nbytes = candidate_texture_bytes(lay, int(resolution), brdf.num_channels, texture_dtype)
        table.append({
            "layout": lay.name,
            "resolution": int(resolution),
            "texture_bytes": int(nbytes),
            "within_budget": bool(nbytes <= budget_bytes),
            "fitted": False,
            "fit_seconds": None,
            "fit_errors": None,
            "holdout_errors": None,
            "error": None,
            "selected": False,
        })
    todo = [row for row in table if row["within_budget"]]
    if not todo:
        smallest = min(row["texture_bytes"] for row in table)
        raise InputError(f"no candidate fits the texture budget of {budget_bytes} bytes "
                         f"(the smallest needs {smallest})")

    for k, (row, (layout, resolution)) in enumerate(zip(table, cands)):
        if not row["within_budget"]:
            continue
        if progress is not None:
            progress(f"{row['layout']} {row['resolution']}²", k / len(cands))
        t = time.perf_counter()
        fact = _fit(train, layout, resolution, smoothness, backend, refine_loss, refine_maxiter, refine_smoothness)
        seconds = time.perf_counter() - t
        errors = brdf_errors(fact.evaluate(held.wi, held.wo), held.values, held.wi, held.weights, held.valid)
        row.update({"fitted": True, "fit_seconds": seconds, "fit_errors": dict(fact.diagnostics.get("errors", {})),
                    "holdout_errors": errors, "error": errors[error]})

    def key(row):
        e = row["error"]
        return (math.inf if e is None or not math.isfinite(e) else e, row["texture_bytes"])

    fitted = [row for row in table if row["fitted"]]
    best_row = min(fitted, key=key)
    # ties within rounding go to the smaller candidate
    tied = [r for r in fitted if key(r)[0] <= key(best_row)[0] * (1 + 1e-12)]
    best_row = min(tied, key=lambda r: (r["texture_bytes"], key(r)[0]))
    best_row["selected"] = True
    index = table.index(best_row)
    layout, resolution = cands[index]

    if progress is not None:
        progress(f"refit {best_row['layout']} {best_row['resolution']}²", 1.0 - 1.0 / (len(cands) + 1))
    t = time.perf_counter()
    source = brdf if refit else train
    best = _fit(source, layout, resolution, smoothness, backend, refine_loss, refine_maxiter, refine_smoothness)
    refit_seconds = time.perf_counter() - t
    best.diagnostics["auto"] = {
        "budget_bytes": int(budget_bytes),
        "error": error,
        "holdout": float(holdout),
        "seed": int(seed),
        "fit_samples": int(np.count_nonzero(fit_mask)),
        "holdout_samples": int(np.count_nonzero(held_mask)),
        "selected": {"layout": best_row["layout"], "resolution": best_row["resolution"]},
        "refit": bool(refit),
        "refit_seconds": refit_seconds,
        "refine_loss": refine_loss,
        "table": table,
    }
    best.settings["auto"] = {"budget_bytes": int(budget_bytes), "error": error, "holdout": float(holdout),
                             "seed": int(seed), "refit": bool(refit), "refine_loss": refine_loss}
    if progress is not None:
        progress("done", 1.0)
    return best, table


def format_table(table: list[dict], error: str | None = None) -> str:
    """The candidate table as fixed-width text (one line per candidate, the selected one starred)."""
    keys = ERRORS if error is None else (error,)
    head = f"{'':1} {'layout':8} {'res':>4} {'bytes':>9} {'fit s':>7} " + " ".join(f"{k:>10}" for k in keys)
    lines = [head]
    for row in table:
        mark = "*" if row["selected"] else ("-" if not row["within_budget"] else " ")
        secs = f"{row['fit_seconds']:7.2f}" if row["fit_seconds"] is not None else f"{'over':>7}"
        errs = " ".join(
            f"{row['holdout_errors'][k]:10.5f}" if row["holdout_errors"] else f"{'':>10}" for k in keys)
        lines.append(f"{mark:1} {row['layout']:8} {row['resolution']:4d} {row['texture_bytes']:9d} {secs} {errs}")
    return "\n".join(lines)
