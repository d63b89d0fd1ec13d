"""Homomorphic factorization of measured BRDFs (McCool, Ang & Ahmad 2001).

f(wi, wo) ≈ scale · Π_j p_j(π_j(wi, wo)): positive 2D factor textures p_j
looked up at projections π_j of the direction pair. Taking logarithms makes
the fit a sparse linear least-squares problem (:mod:`.system`), solved by
block-preconditioned conjugate gradients (:mod:`.solve`).

Modules, one concern each:

* :mod:`.projections` — registry of (wi, wo) → (s, t) maps;
* :mod:`.layouts` — registry of which textures and terms a model has (products ``pqp``, ``pq``, ``pgp``;
  sums of lobes ``d+…``; residual table lobes ``…+t``), and what ``auto`` and ``recommended`` choose among;
* :mod:`.model` — :class:`Factorization`: evaluation as the GPU does it, texture bytes, file I/O;
* :mod:`.system` — the log-space linear system and its value policy;
* :mod:`.precondition` — the block-Jacobi preconditioner;
* :mod:`.solve` — conjugate gradients, JAX or scipy;
* :mod:`.fit` — :func:`factorize`, one product's log-space solve;
* :mod:`.refine` — joint refinement of every texture (jaxopt L-BFGS-B);
* :mod:`.lobes` — sums of lobes fitted for what a render shows (:func:`~.lobes.fit_material`,
  :func:`~.lobes.auto_material`); :mod:`.table` — the residual table lobe;
* :mod:`.plan` — :class:`FitPlan`, the one front door every command fits through;
* :mod:`.auto` — a product-only layout search on held-out error (a library tool; commands use the plan).

The registry listings are exported as :func:`registered_projections` and
:func:`registered_layouts`, so that ``usdbrdf.factor.projections`` and
``usdbrdf.factor.layouts`` stay the modules.
"""

from .layouts import DEFAULT_RESOLUTION, Layout, Term, TextureSpec, get_layout, register_layout
from .layouts import layouts as registered_layouts
from .model import Factorization, combine_terms, evaluate_layout, evaluate_taps
from .projections import Projection, get_projection, register_projection
from .projections import projections as registered_projections
from .system import DEFAULT_FLOOR, LogSystem, build_system, laplacian
from .precondition import PRECONDITIONERS, Preconditioner
from .solve import BACKENDS, SolveResult, solve
from .gauge import apply_gauge
from .fit import DEFAULT_SMOOTHNESS, factorize, rotate_pairs
from .plan import FitPlan

__all__ = [
    "Projection",
    "register_projection",
    "get_projection",
    "registered_projections",
    "TextureSpec",
    "Term",
    "Layout",
    "register_layout",
    "get_layout",
    "registered_layouts",
    "DEFAULT_RESOLUTION",
    "Factorization",
    "evaluate_layout",
    "evaluate_taps",
    "combine_terms",
    "LogSystem",
    "build_system",
    "laplacian",
    "DEFAULT_FLOOR",
    "Preconditioner",
    "PRECONDITIONERS",
    "SolveResult",
    "solve",
    "BACKENDS",
    "apply_gauge",
    "factorize",
    "rotate_pairs",
    "DEFAULT_SMOOTHNESS",
    "FitPlan",
]
