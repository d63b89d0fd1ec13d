"""Baselines that homomorphic factorization is measured against, in the same harness and texture budget.

* :func:`svd_factorize` — Kautz & McCool (1999) truncated-SVD separable
  approximation, Σ_j g_j h_j with signed factors.
* :func:`nmf_factorize` — the same sum with non-negative factors (NMF by HALS,
  Lawrence et al. 2004 style).
* the fitted analytic GGX model lives in :mod:`usdbrdf.ggx_fit`.

Every result has ``evaluate(wi, wo) -> (N, C)``, ``texture_bytes(dtype="half")`` (as
:meth:`usdbrdf.factor.Factorization.texture_bytes` counts) and a
``diagnostics`` dict with ``fit_seconds`` and ``errors`` (brdf_errors on the
measurement's valid samples).
"""

from ._pairs import PARAMETERIZATIONS
from .nmf import nmf_factorize
from .separable import SeparableApproximation, separable_texture_bytes, terms_for_budget
from .svd import svd_factorize

__all__ = [
    "PARAMETERIZATIONS",
    "SeparableApproximation",
    "separable_texture_bytes",
    "terms_for_budget",
    "svd_factorize",
    "nmf_factorize",
]
