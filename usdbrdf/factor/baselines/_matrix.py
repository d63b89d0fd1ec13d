"""The texel-pair matrix M[c, a, b] ≈ f_c(π_a⁻¹(a), π_b⁻¹(b)) that the separable baselines factor.

Row a runs over the n·n texels of the first map, column b over those of the
second (flat index j·n + i, :func:`usdbrdf.geometry.bilinear_taps`). A
separable approximation of rank J is a rank-J approximation of each channel's
matrix, and evaluating it at a direction pair interpolates the factor textures
bilinearly, exactly as a GPU does.

Where the values come from:

* **The format's evaluator** (MERL tables, RGL tensors, analytic models):
  M is the measurement evaluated at the texel-centre direction pairs,
  directions clamped to the measured range of polar angles (:mod:`._pairs`).
* **Scattered samples without an evaluator** (goniometer tables, CSV): M is
  the weighted least-squares fit

      min_M  Σ_k w_k (Σ_{a,b} B_a[k,a] B_b[k,b] M[a,b] − f_k)² + λ ‖L₄ M‖²,

  where B are the bilinear weights of sample k's two projections (so the
  bilinear interpolation of M reproduces the samples, the same forward model
  the GPU uses) and L₄ is the 4-D grid Laplacian (second differences along
  the four texel axes, Neumann at the borders), which fills the entries no
  sample touches. λ = ``smoothness`` × the mean of diag(BᵀWB) over touched
  entries, so it is relative to the data term. The normal equations are
  solved by Jacobi-preconditioned conjugate gradients, started from the
  splatted weighted average with untouched entries set to their nearest
  touched neighbour (so CG only has to smooth, not to propagate values across
  the whole table). The table has n⁴ entries per channel: use n <= 32.

In the ``"hd"`` parameterization, entries whose direction pair is not physical
(w_i or w_o below the horizon) are flagged unknown; the low-rank fits impute
them instead of fitting a made-up value there. They start from the value of
the nearest known entry in the 4-D texel grid (:func:`_fill_unknown`), a
better first guess for the imputation than zero, and also what they keep when
the rank is high enough for the imputation to have nothing to say.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import numpy as np

from ...errors import InputError
from ...geometry import bilinear_taps
from ...samples import MeasuredBrdf
from ._pairs import HORIZON_Z, pair_directions, project_pair

__all__ = ["TexelPairMatrix", "texel_pair_matrix", "DEFAULT_SMOOTHNESS"]

#: Relative weight of the 4-D Laplacian in the scattered-sample fit of M.
DEFAULT_SMOOTHNESS = 1e-2

#: Direction pairs evaluated per call of the format's evaluator.
_CHUNK_PAIRS = 1 << 20


@dataclass
class TexelPairMatrix:
    """M (C, P, P) with P = n², the mask of known (physical) entries (P, P), and where M came from."""

    values: np.ndarray
    known: np.ndarray
    resolution: int
    parameterization: str
    source: str
    details: dict = field(default_factory=dict)


def _row_chunks(p: int):
    step = max(1, _CHUNK_PAIRS // p)
    for start in range(0, p, step):
        yield np.arange(start, min(p, start + step))


def _measured_z_min(brdf: MeasuredBrdf) -> float:
    """Smallest z of a valid sample's w_i or w_o: the edge of the measured range."""
    m = brdf.valid & (brdf.weights > 0)
    if not np.any(m):
        return HORIZON_Z
    return max(HORIZON_Z, float(min(brdf.wi[m, 2].min(), brdf.wo[m, 2].min())))


def _known_mask(n: int, parameterization: str, z_min: float) -> np.ndarray:
    p = n * n
    known = np.empty((p, p), dtype=bool)
    for rows in _row_chunks(p):
        known[rows] = pair_directions(rows, n, parameterization, z_min)[2]
    return known


def _nearest_index(missing: np.ndarray, n: int) -> np.ndarray:
    """Flat index of the nearest entry with ``missing`` False, for every entry of the (P, P) grid."""
    from scipy.ndimage import distance_transform_edt

    # (distances, indices): scipy's return type also covers the calls that ask for one or neither
    result = distance_transform_edt(missing.reshape(n, n, n, n), return_indices=True)
    _, nearest = cast("tuple[np.ndarray, np.ndarray]", result)
    return np.ravel_multi_index(tuple(nearest), (n, n, n, n)).ravel()


def _fill_unknown(values: np.ndarray, known: np.ndarray, n: int) -> None:
    """Set the unknown entries of every channel of ``values`` (C, P, P) to their nearest known entry."""
    if np.all(known) or not np.any(known):
        return
    nearest = _nearest_index(~known, n)
    unknown = ~known.ravel()
    for ch in range(values.shape[0]):
        flat = values[ch].reshape(-1)
        flat[unknown] = flat[nearest[unknown]]


def _from_evaluator(brdf: MeasuredBrdf, n: int, parameterization: str) -> TexelPairMatrix:
    p = n * n
    c = brdf.num_channels
    z_min = _measured_z_min(brdf)
    values = np.zeros((c, p, p))
    known = np.empty((p, p), dtype=bool)
    for rows in _row_chunks(p):
        wi, wo, ok = pair_directions(rows, n, parameterization, z_min)
        known[rows] = ok
        block = np.zeros((len(rows), p, c))
        if np.any(ok):
            block[ok] = brdf.evaluate(wi[ok], wo[ok])
        values[:, rows, :] = np.moveaxis(block, -1, 0)
    _fill_unknown(values, known, n)
    return TexelPairMatrix(values, known, n, parameterization, "evaluator at texel-centre pairs",
                           {"z_min": z_min})


def _laplacian4(x: np.ndarray) -> np.ndarray:
    """4-D grid Laplacian with Neumann borders (symmetric, so LᵀL x = L(L x))."""
    out = np.zeros_like(x)
    for axis in range(x.ndim):
        d = np.diff(x, axis=axis)
        pad_lo = [(0, 0)] * x.ndim
        pad_hi = [(0, 0)] * x.ndim
        pad_lo[axis] = (1, 0)
        pad_hi[axis] = (0, 1)
        out += np.pad(d, pad_hi) - np.pad(d, pad_lo)
    return out


def _from_samples(brdf: MeasuredBrdf, n: int, parameterization: str, smoothness: float, maxiter: int) -> TexelPairMatrix:
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator, cg

    m = brdf.valid & (brdf.weights > 0)
    if not np.any(m):
        raise InputError("cannot build a texel-pair matrix: the measurement has no valid samples")
    wi, wo = brdf.wi[m], brdf.wo[m]
    f = brdf.values[m]
    w = brdf.weights[m]
    p = n * n
    st_a, st_b = project_pair(wi, wo, parameterization)
    ia, wa = bilinear_taps(st_a, n)
    ib, wb = bilinear_taps(st_b, n)
    cols = (ia[:, :, None].astype(np.int64) * p + ib[:, None, :]).reshape(len(w), 16)
    vals = (wa[:, :, None] * wb[:, None, :]).reshape(len(w), 16)
    rows = np.repeat(np.arange(len(w)), 16)
    a = sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(len(w), p * p))
    at = a.T.tocsr()

    diag = np.bincount(cols.ravel(), weights=(w[:, None] * vals**2).ravel(), minlength=p * p)
    touch = np.bincount(cols.ravel(), weights=(w[:, None] * vals).ravel(), minlength=p * p)
    touched = touch > 0
    lam = smoothness * float(np.mean(diag[touched]))
    eps = 1e-9 * float(np.mean(diag[touched]))
    precond = 1.0 / (diag + lam * 72.0 + eps)

    def normal(x):
        lx = _laplacian4(x.reshape(n, n, n, n))
        return at @ (w * (a @ x)) + lam * _laplacian4(lx).ravel() + eps * x

    # LinearOperator.__new__ builds a matvec subclass; the checker only sees the base __init__(dtype, shape)
    pp = (p * p, p * p)
    op = LinearOperator(pp, matvec=normal, dtype=np.float64)  # pyright: ignore[reportCallIssue]
    pre = LinearOperator(pp, matvec=lambda r: precond * r, dtype=np.float64)  # pyright: ignore[reportCallIssue]
    # nearest touched entry of every entry, for the starting guess
    nearest_flat = _nearest_index(~touched, n)

    values = np.zeros((brdf.num_channels, p, p))
    iterations = []
    for ch in range(brdf.num_channels):
        splat = np.bincount(cols.ravel(), weights=(w[:, None] * vals * f[:, ch : ch + 1]).ravel(), minlength=p * p)
        avg = np.where(touched, splat / np.where(touched, touch, 1.0), 0.0)
        x0 = avg[nearest_flat]
        rhs = at @ (w * f[:, ch])
        count = [0]

        def _cb(_xk, count=count):
            count[0] += 1

        x, _info = cg(op, rhs, x0=x0, rtol=1e-7, maxiter=maxiter, M=pre, callback=_cb)
        values[ch] = x.reshape(p, p)
        iterations.append(count[0])
    details = {
        "samples": int(len(w)),
        "touched_fraction": float(np.mean(touched)),
        "smoothness": smoothness,
        "cg_iterations": iterations,
    }
    details["z_min"] = _measured_z_min(brdf)
    return TexelPairMatrix(
        values, _known_mask(n, parameterization, details["z_min"]), n, parameterization,
        "weighted least squares from scattered samples", details,
    )


def texel_pair_matrix(
    brdf: MeasuredBrdf,
    resolution: int,
    parameterization: str = "hd",
    *,
    smoothness: float = DEFAULT_SMOOTHNESS,
    maxiter: int = 400,
    use_evaluator: bool | None = None,
) -> TexelPairMatrix:
    """Build the texel-pair matrix of ``brdf`` (see the module docstring for the two sources).

    ``use_evaluator=None`` uses the format's evaluator when there is one.
    """
    if resolution < 2:
        raise InputError(f"resolution must be >= 2, got {resolution}")
    if use_evaluator is None:
        use_evaluator = brdf.can_evaluate
    if use_evaluator:
        return _from_evaluator(brdf, resolution, parameterization)
    return _from_samples(brdf, resolution, parameterization, smoothness, maxiter)
