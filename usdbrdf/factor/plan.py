"""One front door to fitting: :class:`FitPlan` turns a conversion's settings into the fit it runs.

Every command that fits (``convert``, ``fit``, ``scene``, ``batch``, the bench's ``auto`` method) builds
one plan from :class:`usdbrdf.settings.ConvertSettings` and asks it:

* the candidates a measurement gets (:meth:`FitPlan.candidates`): ``auto`` fits the registry's
  :data:`~usdbrdf.factor.layouts.AUTO_CANDIDATES` and keeps the best, ``recommended`` is the registry's
  :data:`~usdbrdf.factor.layouts.RECOMMENDED`, a named layout is itself. A resolution left unset is the
  candidate's own (``auto``) or :func:`recommended_resolution` of the data;
* before the file is read, the most factor-map texels (the memory check, :mod:`usdbrdf.memory`) and the
  most texture bytes (a scene's budget) any measurement can need: :meth:`largest_map_texels`,
  :meth:`texture_bytes`, both counted by :meth:`usdbrdf.factor.Factorization.texture_bytes`;
* what identifies the asset it makes (:meth:`identity`, hashed into the conversion cache's key);
* the fit (:meth:`fit`): :func:`usdbrdf.factor.lobes.auto_material` for ``auto``, else
  :func:`usdbrdf.factor.lobes.fit_material`.

The judge (what ranks ``auto``'s candidates and keeps a refinement, ``settings.judge``) is a callable the
caller passes in: the probe render lives in :mod:`usdbrdf.verify`, which builds on this package
(:func:`usdbrdf.convert.judge_for` makes it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..errors import InputError
from ..samples import MeasuredBrdf
from .layouts import AUTO, AUTO_CANDIDATES, RECOMMENDED, RECOMMENDED_NAME, Layout, get_layout
from .model import Factorization, candidate_texture_bytes

if TYPE_CHECKING:  # settings imports this package's registry: the plan imports it where it is used
    from ..settings import ConvertSettings

__all__ = ["FitPlan", "recommended_layout", "recommended_resolution", "DENSE_SAMPLES",
           "DENSE_RESOLUTION", "SPARSE_RESOLUTION", "SCATTERED_RESOLUTIONS"]

#: From this many valid samples on, a measurement counts as dense enough for :data:`DENSE_RESOLUTION`² factors.
DENSE_SAMPLES = 100_000
#: Texels per side of a named layout's maps on dense data, and the most any measurement gets without a resolution.
DENSE_RESOLUTION = 64
#: …and on sparse data.
SPARSE_RESOLUTION = 32
#: ``auto`` on data without a dense evaluator tries every candidate at each of these resolutions: a few
#: thousand scattered samples determine coarse maps better than fine ones, and the held-out samples that
#: judge them say which (docs/tuning.md).
SCATTERED_RESOLUTIONS = (8, 12, 16, 32)


def recommended_layout(brdf: MeasuredBrdf) -> str:
    """What ``--layout recommended`` resolves to: ``pgp`` for isotropic data, ``pqp`` otherwise.

    p(w_o) g(θ_h, θ_d) p(w_i) holds the Fresnel and shadowing dependence on θ_d that the paper's
    p(w_o) q(h) p(w_i) cannot, and an isotropic BRDF needs no azimuth of h (docs/verify/README.md has the
    measured comparison). Anisotropic data keeps the paper's pqp.
    """
    return RECOMMENDED[bool(brdf.isotropic)]


def recommended_resolution(brdf: MeasuredBrdf) -> int:
    """:data:`DENSE_RESOLUTION` for dense data (>= :data:`DENSE_SAMPLES` valid samples), else
    :data:`SPARSE_RESOLUTION`: sparse measurements leave most texels of a 64² map held by one or two samples,
    whose noise a refinement would chase (docs/accuracy.md)."""
    return DENSE_RESOLUTION if brdf.valid_count >= DENSE_SAMPLES else SPARSE_RESOLUTION


@dataclass(frozen=True)
class FitPlan:
    """The fit that ``settings`` ask for (see the module docstring); ``backend`` is the linear solver's."""

    settings: ConvertSettings
    backend: str = "auto"

    @classmethod
    def of(cls, settings: ConvertSettings | None = None, backend: str = "auto", **given) -> "FitPlan":
        """A plan from settings, or from keyword settings each None taking its default (checked as every
        command checks them: InputError naming the flag)."""
        from ..settings import convert_settings
        from .solve import check_backend

        check_backend(backend, "--backend")
        if settings is None:
            settings = convert_settings(**given)
        elif given:
            settings = settings.with_(**{k: v for k, v in given.items() if v is not None})
        return cls(settings, backend)

    @property
    def budget(self) -> int:
        """The texture budget in bytes (``auto``'s; the default :data:`usdbrdf.factor.lobes.DEFAULT_BUDGET`)."""
        from .lobes import DEFAULT_BUDGET

        return DEFAULT_BUDGET if self.settings.budget is None else int(self.settings.budget)

    def candidates(self, brdf: MeasuredBrdf | None = None) -> list[tuple[str, int]]:
        """(layout, resolution) pairs the fit may try on ``brdf``; without a measurement, every pair any
        measurement may get (both isotropies, a free resolution at its largest). ``auto`` on scattered data
        without a resolution tries its candidates at each of :data:`SCATTERED_RESOLUTIONS`."""
        from .sampling import has_dense_evaluator

        layout, res = self.settings.layout, self.settings.resolution
        isotropies = (True, False) if brdf is None else (bool(brdf.isotropic),)
        if layout == AUTO and res is None and brdf is not None and not has_dense_evaluator(brdf):
            pairs = [(name, r) for r in SCATTERED_RESOLUTIONS for name, _ in AUTO_CANDIDATES[bool(brdf.isotropic)]]
        elif layout == AUTO:
            pairs = [(name, res or r) for iso in isotropies for name, r in AUTO_CANDIDATES[iso]]
        else:
            names = [RECOMMENDED[iso] for iso in isotropies] if layout == RECOMMENDED_NAME else [layout]
            free = DENSE_RESOLUTION if brdf is None else recommended_resolution(brdf)
            pairs = [(name, res or free) for name in names]
        return list(dict.fromkeys(pairs))

    def largest_map_texels(self) -> int:
        """Factor-map texels of the largest candidate any measurement may get: what the fit's memory grows with
        (:func:`usdbrdf.memory.check_memory`, before the file is read)."""
        return max(sum(t.resolution ** 2 for t in get_layout(name, r).factor_textures)
                   for name, r in self.candidates())

    def texture_bytes(self, channels: int = 3) -> int:
        """Half-float texture bytes of the largest candidate any measurement may get (a scene's budget share)."""
        return max(candidate_texture_bytes(name, r, channels) for name, r in self.candidates())

    def identity(self, measurement_sha256: str) -> dict:
        """What identifies the asset this plan makes of a measurement (the conversion cache hashes it)."""
        from .. import __version__

        return {"measurement_sha256": measurement_sha256, "settings": self.settings.to_dict(), "usdbrdf": __version__}

    def fit(self, brdf: MeasuredBrdf, judge=None, progress=None) -> Factorization:
        """Fit ``brdf``: ``auto`` through :func:`~usdbrdf.factor.lobes.auto_material` within :attr:`budget`,
        else the resolved layout through :func:`~usdbrdf.factor.lobes.fit_material` (refused when an explicit
        budget is smaller than its textures). ``judge``: a score of a factorization, lower is better (None: the
        held-out render error)."""
        from .fit import DEFAULT_SMOOTHNESS, SPARSE_SMOOTHNESS
        from .lobes import auto_material, fit_material
        from .sampling import has_dense_evaluator

        s = self.settings
        smoothness = DEFAULT_SMOOTHNESS if s.smoothness is None else s.smoothness
        if s.layout == AUTO:
            # scattered data without a dense evaluator also tries the sparse λ, unless the user set one
            also = (SPARSE_SMOOTHNESS,) if s.smoothness is None and not has_dense_evaluator(brdf) else ()
            return auto_material(brdf, self.budget, self.candidates(brdf), refine=s.refine, smoothness=smoothness,
                                 backend=self.backend, judge=judge, loss=s.loss, progress=progress,
                                 flat_table=s.resolution is None, also_smoothness=also)
        ((layout, resolution),) = self.candidates(brdf)
        if s.budget is not None:
            nbytes = candidate_texture_bytes(layout, resolution, brdf.num_channels)
            if nbytes > s.budget:
                raise InputError(f"--budget {s.budget}: layout {layout} at {resolution}² takes {nbytes} texture "
                                 "bytes")
        return fit_material(brdf, layout, resolution, smoothness, s.refine, backend=self.backend, judge=judge,
                            loss=s.loss, progress=progress)
