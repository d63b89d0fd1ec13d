"""Rank-J approximations of one matrix with unknown entries: truncated SVD and NMF.

Both minimise the Frobenius error over the *known* entries,
Σ_{(a,b) known} (M[a,b] − (G Hᵀ)[a,b])², G (P, J), H (P, J).

* With every entry known, the optimum is the truncated SVD (Eckart–Young):
  G = U_J S_J^½, H = V_J S_J^½.
* With unknown entries (the non-physical pairs of the "hd" parameterization)
  there is no closed form; we use hard imputation (EM for low-rank
  approximation, Srebro & Jaakkola 2003): fill the unknown entries with the
  current rank-J reconstruction (starting from the values given there), take the truncated SVD of the filled matrix,
  repeat. Each step cannot increase the error over the known entries, and the
  unknown entries end up with the values the low-rank structure predicts —
  which matters because the GPU's bilinear taps near the horizon read them.
* NMF (G, H >= 0) by hierarchical alternating least squares (HALS; Cichocki &
  Phan 2009): each column of G, then of H, is the exact non-negative
  least-squares minimiser with the others fixed, a projected coordinate
  descent that converges much faster than Lee–Seung multiplicative updates
  and never increases the error. Unknown entries are imputed the same way
  before every sweep. Started from NNDSVDa (Boutsidis & Gallopoulos 2008), so
  the result is deterministic.
"""

from __future__ import annotations

import numpy as np

__all__ = ["truncated_svd", "svd_lowrank", "nmf_lowrank"]

#: Dense LAPACK SVD below this many rows; ARPACK (scipy svds) above.
_DENSE_SVD_MAX = 1100
#: Floor of NMF entries, so a column that reaches zero can come back.
_NMF_FLOOR = 1e-300


def truncated_svd(x: np.ndarray, rank: int):
    """The leading ``rank`` singular triplets (U (P, J), s (J,), Vt (J, Q)), s descending, signs fixed.

    The sign of each pair (u_j, v_j) is chosen so that Σ u_j >= 0, making the
    result deterministic.
    """
    p, q = x.shape
    rank = min(rank, p, q)
    if min(p, q) <= _DENSE_SVD_MAX or rank >= min(p, q) - 1:
        u, s, vt = np.linalg.svd(x, full_matrices=False)
        u, s, vt = u[:, :rank], s[:rank], vt[:rank]
    else:
        from scipy.sparse.linalg import svds

        v0 = np.full(min(p, q), 1.0 / np.sqrt(min(p, q)))
        # svds's tol=0 default makes the checker read tol as int
        u, s, vt = svds(x, k=rank, v0=v0, tol=1e-10)  # pyright: ignore[reportArgumentType]
        assert u is not None and vt is not None  # return_singular_vectors=True
        order = np.argsort(s)[::-1]
        u, s, vt = u[:, order], s[order], vt[order]
    sign = np.where(u.sum(axis=0) < 0, -1.0, 1.0)
    return u * sign, s, vt * sign[:, None]


def _subspace_svd(x: np.ndarray, rank: int, basis: np.ndarray | None, power: int = 2):
    """Approximate leading singular triplets by block power (subspace) iteration, warm-started.

    ``basis`` (Q, k) is the right subspace of the previous call (or None for a
    deterministic start); returns (U, s, Vt, basis). Used inside the
    imputation loop, where the matrix changes a little per step, so a couple
    of power steps from the previous subspace replace a full SVD (mostly
    matrix products, no large LAPACK call).
    """
    q = x.shape[1]
    k = min(rank + 8, min(x.shape))
    if basis is None:
        basis = np.linalg.qr(np.cos(np.outer(np.arange(q) + 0.5, np.arange(k) + 1.0)))[0]
    for _ in range(power):
        left = np.linalg.qr(x @ basis)[0]
        basis = np.linalg.qr(x.T @ left)[0]
    left = np.linalg.qr(x @ basis)[0]
    ub, s, vt = np.linalg.svd(left.T @ x, full_matrices=False)
    u = left @ ub
    return u[:, :rank], s[:rank], vt[:rank], basis


def svd_lowrank(m: np.ndarray, known: np.ndarray, rank: int, iterations: int = 30, tol: float = 1e-6):
    """(G, H, s, info): rank-J fit of m over its known entries (truncated SVD, with EM imputation if needed)."""
    x = np.array(m, dtype=np.float64)
    unknown = ~known
    steps = 0
    change = 0.0
    if np.any(unknown):
        scale = max(float(np.linalg.norm(x)), 1e-300)
        basis = None
        for steps in range(1, iterations + 1):
            u, s, vt, basis = _subspace_svd(x, rank, basis)
            recon = (u * s) @ vt
            change = float(np.linalg.norm(recon[unknown] - x[unknown])) / scale
            x[unknown] = recon[unknown]
            if change < tol:
                break
    u, s, vt = truncated_svd(x, rank)
    root = np.sqrt(s)
    info = {"singular_values": s.tolist(), "imputation_steps": steps, "imputation_change": change}
    return u * root, vt.T * root, s, info


def _nndsvda(x: np.ndarray, rank: int):
    """NNDSVDa initialisation: the larger-norm sign part of each singular pair, zeros set to the mean."""
    u, s, vt = truncated_svd(x, rank)
    g = np.zeros((x.shape[0], rank))
    h = np.zeros((x.shape[1], rank))
    for j in range(len(s)):
        a, b = u[:, j], vt[j]
        ap, an = np.maximum(a, 0), np.maximum(-a, 0)
        bp, bn = np.maximum(b, 0), np.maximum(-b, 0)
        pos = np.linalg.norm(ap) * np.linalg.norm(bp)
        neg = np.linalg.norm(an) * np.linalg.norm(bn)
        if pos >= neg:
            ua, vb, sigma = ap / max(np.linalg.norm(ap), 1e-300), bp / max(np.linalg.norm(bp), 1e-300), pos
        else:
            ua, vb, sigma = an / max(np.linalg.norm(an), 1e-300), bn / max(np.linalg.norm(bn), 1e-300), neg
        g[:, j] = np.sqrt(s[j] * sigma) * ua
        h[:, j] = np.sqrt(s[j] * sigma) * vb
    mean = float(x.mean())
    g[g == 0] = mean / 100 if mean > 0 else _NMF_FLOOR
    h[h == 0] = mean / 100 if mean > 0 else _NMF_FLOOR
    return g, h


def _hals_sweep(x, g, h):
    """One HALS sweep: every column of g, then of h, set to its exact non-negative LS minimiser."""
    xh = x @ h
    hh = h.T @ h
    for j in range(g.shape[1]):
        if hh[j, j] > 0:
            g[:, j] = np.maximum(_NMF_FLOOR, g[:, j] + (xh[:, j] - g @ hh[:, j]) / hh[j, j])
    xg = x.T @ g
    gg = g.T @ g
    for j in range(h.shape[1]):
        if gg[j, j] > 0:
            h[:, j] = np.maximum(_NMF_FLOOR, h[:, j] + (xg[:, j] - h @ gg[:, j]) / gg[j, j])


def nmf_lowrank(m: np.ndarray, known: np.ndarray, rank: int, iterations: int = 300, tol: float = 1e-7):
    """(G, H, info): non-negative rank-J fit of max(m, 0) over its known entries (HALS + imputation)."""
    x = np.maximum(np.array(m, dtype=np.float64), 0.0)
    unknown = ~known
    has_unknown = bool(np.any(unknown))
    g, h = _nndsvda(x, rank)
    norm = max(float(np.linalg.norm(x[known])), 1e-300)
    previous = np.inf
    err = np.inf
    sweeps = 0
    for sweeps in range(1, iterations + 1):
        if has_unknown:
            x[unknown] = (g @ h.T)[unknown]
        _hals_sweep(x, g, h)
        r = x - g @ h.T
        err = float(np.linalg.norm(r[known])) / norm
        if previous - err < tol * max(err, 1e-12):
            break
        previous = err
    # balance the two factors of each term (equal norms), as the SVD's S^½ split does
    gn = np.linalg.norm(g, axis=0)
    hn = np.linalg.norm(h, axis=0)
    k = np.sqrt(np.where(gn > 0, hn / np.where(gn > 0, gn, 1), 1.0))
    g, h = g * k, h / np.where(k > 0, k, 1)
    return g, h, {"sweeps": sweeps, "relative_error": err}
