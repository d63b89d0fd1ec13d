"""Measurement in, factorization out: :func:`factorize`.

Stages: select the valid samples → (isotropic data) rotate each pair about
the normal → build the log-space system (:mod:`.system`) → solve it
(:mod:`.solve`) → fix the gauge (:mod:`.gauge`) → measure the errors of the
result, evaluated the way the GPU evaluates it (:func:`usdbrdf.metrics.brdf_errors`),
on the valid samples at the pairs the fit used — with the solver's own
texture taps, which saves recomputing every projection. For rotated
isotropic data (below) those are the rotated pairs, where the measured
value is the same by isotropy; the errors then average the model over all
azimuths, as a render sees it, rather than over the one azimuth the
measurement happened to use.

Isotropic rotation: an isotropic BRDF is unchanged when wi and wo rotate
together about the normal, but many isotropic measurements sample only one
azimuth of the half vector (MERL's cells all have φ_h = 0, the RGL files
one incidence azimuth). Parabolic factors fitted to such data would see h
only along one line of q's map and leave the rest to the smoothness fill.
With ``rotate_isotropic`` each kept pair is rotated by its own
pseudo-random angle (seeded, so fits are reproducible) before the system is
built: the same number of equations, the same values (exactly, by
isotropy), now spread over all azimuths. The default applies it to data
marked isotropic whenever the layout has a projection that is not itself
rotation-invariant.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Mapping

import numpy as np

from .. import geometry as _g
from ..errors import InputError
from ..metrics import brdf_errors
from ..samples import MeasuredBrdf
from ._kernels import quiet_blas
from .gauge import apply_gauge
from .layouts import DEFAULT_RESOLUTION, Layout, get_layout
from .model import Factorization, combine_terms
from .precondition import PRECONDITIONERS
from .projections import get_projection
from .solve import DEFAULT_MAXITER, DEFAULT_RTOL, solve
from .system import DEFAULT_FLOOR, DEFAULT_RIDGE, build_system

__all__ = ["factorize", "rotate_pairs", "DEFAULT_SMOOTHNESS", "SPARSE_SMOOTHNESS"]

#: Default λ (see :mod:`usdbrdf.factor.system` for its scaling). Chosen on
#: GGX fits (α 0.1 and 0.3, 32² and 64², dense data) and on a 20 % held-out
#: split of each of the four RGL measurements (7–8k scattered samples, 64²,
#: λ from 1e-10 to 1e-6): 1e-8 gave the lowest held-out log_rmse on two of the
#: four and was within 5 % of the lowest on the other two; 1e-7 blurs α = 0.1
#: lobes (cos_nrmse 0.12 → 0.29); 1e-9 and below fit noise on the sparse
#: measurements and need 2–4× more CG iterations.
DEFAULT_SMOOTHNESS = 1e-8
#: λ that ``auto`` also tries on scattered data without a dense evaluator (a goniometer run), keeping it where
#: the held-out error falls (:func:`usdbrdf.factor.lobes.auto_material`): with about 1,500 samples the default
#: leaves texel-sized blotches between them. On the sparse cases of ``usdbrdf.bench.sparse`` (λ from 1e-8 to
#: 1e-2, FLIP against the dense truth, docs/tuning.md) 1e-3 gave the lowest held-out render error on the glossy
#: and colour-shifting paints and rendered 5-10 % closer; on paper and felt the default stays.
SPARSE_SMOOTHNESS = 1e-3
#: Largest λ taken: 1e14 × the default already leaves the data term nothing to say (a constant fit); at 1e308
#: the normal equations are singular in float64.
MAX_SMOOTHNESS = 1e6

Progress = Callable[[str, float], None]

# Fractions of the whole fit at which each stage starts (for a progress bar).
_STAGES = {"prepare": 0.0, "system": 0.05, "solve": 0.25, "evaluate": 0.9, "done": 1.0}


#: The fit's own errors (``diagnostics["errors"]``) are measured on at most this many of the samples it
#: fitted (a seeded subset, ``numpy.random.default_rng(0)``; ``diagnostics["error_samples"]`` says how
#: many); docs/tuning.md has the measurement that chose it.
ERROR_SAMPLES = 100_000


def rotate_pairs(wi: np.ndarray, wo: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Each pair (wi, wo) (N, 3) rotated about the normal by its own angle, uniform in [0, 2π).

    The draw is ``numpy.random.default_rng(seed).uniform(0, 2π, N)``: the
    rotation :func:`factorize` applies to the kept samples of isotropic data,
    reproducible from ``settings["seed"]``.
    """
    phi = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, size=np.shape(wi)[0])
    return _g.rotate_pair_about_z(wi, wo, phi)


def _report(progress: Progress | None, stage: str, fraction: float | None = None) -> None:
    if progress is not None:
        progress(stage, float(_STAGES[stage] if fraction is None else fraction))


def factorize(
    brdf: MeasuredBrdf,
    layout: str | Layout = "pqp",
    resolution: int | Mapping[str, int] | None = DEFAULT_RESOLUTION,
    smoothness: float = DEFAULT_SMOOTHNESS,
    backend: str = "auto",
    progress: Progress | None = None,
    *,
    floor: float = DEFAULT_FLOOR,
    preconditioner: str = "block",
    rtol: float = DEFAULT_RTOL,
    maxiter: int = DEFAULT_MAXITER,
    rotate_isotropic: bool | None = None,
    seed: int = 0,
    ridge: float = DEFAULT_RIDGE,
) -> Factorization:
    """Fit ``layout`` to ``brdf`` by homomorphic factorization; returns a :class:`Factorization`.

    Args:
        brdf: the measurement; only valid samples with weight > 0 are used.
        layout: a layout name (``"pqp"``, ``"pq"``, ``"pgp"``) or :class:`Layout`.
        resolution: texels per side for every texture, or a mapping
            texture name → resolution; None keeps the layout's own.
        smoothness: λ, the weight of the integrated squared Laplacian of each
            log factor against the mean squared log error (scaling in
            :mod:`usdbrdf.factor.system`).
        backend: "auto", "jax" or "scipy" (:mod:`usdbrdf.factor.solve`).
        progress: optional ``progress(stage, fraction)`` with ``fraction`` the
            share of the whole fit done (0 … 1, non-decreasing); stages
            "prepare", "system", "solve", "evaluate", "done".
        floor: values ≤ floor × the channel's robust maximum are raised to it
            before the logarithm.
        preconditioner: one of :data:`usdbrdf.factor.precondition.PRECONDITIONERS`.
        rtol: relative residual at which CG stops.
        maxiter: CG iteration limit (the result reports whether it converged).
        rotate_isotropic: rotate pairs of isotropic data by random azimuths
            (module docstring); None decides from the data and the layout.
        seed: seed of those rotations.
        ridge: ε relative to the mean data diagonal.

    Additive terms of the layout are returned as zero textures (the log solve
    cannot fit a sum; a refinement can). ``diagnostics`` holds ``errors``
    (log_rmse, cos_nrmse, rel_rmse, render_rmse on the valid samples, at most :data:`ERROR_SAMPLES` of
    them), ``iterations``,
    ``residual``, ``converged``, ``timings`` (seconds per stage),
    ``fit_seconds`` and what the value policy did.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    _report(progress, "prepare")
    if not isinstance(brdf, MeasuredBrdf):
        raise InputError(f"factorize expects a MeasuredBrdf, got {type(brdf).__name__}")
    lay = get_layout(layout, resolution)
    if preconditioner not in PRECONDITIONERS:
        raise InputError(f"preconditioner must be one of {PRECONDITIONERS}, got {preconditioner!r}")
    try:
        ok = 0 < float(smoothness) <= MAX_SMOOTHNESS
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"smoothness must be a number in (0, {MAX_SMOOTHNESS:g}], got {smoothness!r}")
    smoothness = float(smoothness)
    if lay.table_textures:
        raise InputError(f"layout {lay.name!r} has a residual table lobe, which the log-space solve does not fit; "
                         f"use `usdbrdf convert --layout {lay.name}` (usdbrdf.factor.lobes.fit_material)")

    keep = brdf.valid & (brdf.weights > 0)
    if not np.any(keep):
        raise InputError("the measurement has no valid samples with positive weight")
    kept = np.flatnonzero(keep)  # take by index: 5x faster than a boolean mask on (N, 3) rows
    wi, wo, values, weights = (np.take(a, kept, axis=0) for a in (brdf.wi, brdf.wo, brdf.values, brdf.weights))

    if rotate_isotropic is None:
        rotate_isotropic = bool(brdf.isotropic) and not all(
            get_projection(t.projection).isotropic for t in lay.terms)
    if rotate_isotropic:
        wi, wo = rotate_pairs(wi, wo, seed)
    t = time.perf_counter()
    timings["prepare"] = t - t_start

    _report(progress, "system")
    with quiet_blas():  # build_system runs a thread per term
        system = build_system(wi, wo, values, weights, lay, smoothness, floor=floor, ridge=ridge)
    timings["system"] = time.perf_counter() - t

    _report(progress, "solve")
    span = _STAGES["evaluate"] - _STAGES["solve"]

    def on_iteration(it: int) -> None:
        # CG needs a few tens of iterations with the block preconditioner; the bar creeps beyond.
        _report(progress, "solve", _STAGES["solve"] + span * (1.0 - 1.0 / (1.0 + it / 20.0)))

    result = solve(system, backend, rtol=rtol, maxiter=maxiter, preconditioner=preconditioner,
                   progress=on_iteration if progress is not None else None)
    timings.update({f"solve_{k}": v for k, v in result.timings.items()})

    t = time.perf_counter()
    textures, scale = apply_gauge(system, result.x)
    for spec in lay.additive_textures:
        textures[spec.name] = np.zeros((spec.resolution, spec.resolution, brdf.num_channels))
    settings = {
        "layout": lay.name,
        "resolution": {s.name: s.resolution for s in lay.textures},
        "smoothness": float(smoothness),
        "floor": float(floor),
        "ridge": float(ridge),
        "rtol": float(rtol),
        "maxiter": int(maxiter),
        "preconditioner": preconditioner,
        "backend": backend,
        "rotate_isotropic": bool(rotate_isotropic),
        "seed": int(seed),
    }
    fact = Factorization(
        layout=lay,
        textures=textures,
        scale=scale,
        channels=brdf.channels,
        color_space=brdf.color_space,
        settings=settings,
        diagnostics={},
        source_sha256=brdf.source.sha256,
    )
    timings["gauge"] = time.perf_counter() - t

    _report(progress, "evaluate")
    t = time.perf_counter()
    rows = np.arange(system.num_samples)  # the kept samples, in the order of the system
    if rows.size > ERROR_SAMPLES:
        rows = np.sort(np.random.default_rng(0).choice(rows, size=ERROR_SAMPLES, replace=False))
    # one gather of the rows, then each term's columns
    sub_idx, sub_w, sub_values, sub_wi, sub_wo, sub_weights = (
        np.take(a, rows, axis=0) for a in (system.idx, system.w, values, wi, wo, weights))
    lookups = [_g.gather_taps(textures[tex], sub_idx[:, cols] - system.offsets[tex][0], sub_w[:, cols])
               for tex, cols in system.term_columns()]
    f_hat = combine_terms(lay, scale, lookups)  # additive textures are still zero
    errors = brdf_errors(f_hat, sub_values, sub_wi, sub_weights, wo=sub_wo)
    timings["evaluate"] = time.perf_counter() - t

    fit_seconds = time.perf_counter() - t_start
    fact.diagnostics = {
        "errors": errors,
        "error_samples": int(rows.size),
        "iterations": result.iterations,
        "residual": result.residual,
        "converged": result.converged,
        "backend": result.backend,
        "preconditioner": result.preconditioner,
        "assembled": result.assembled,
        "samples_total": brdf.count,
        "samples_used": system.num_samples,
        "unknowns": system.n_unknowns,
        "floor": system.targets.floor.tolist(),
        "floored": system.targets.floored.tolist(),
        "dead_channels": [ch for ch, d in zip(brdf.channels, system.targets.dead) if d],
        "timings": timings,
        "fit_seconds": fit_seconds,
    }
    _report(progress, "done")
    return fact
