"""What a conversion is asked for, with every default in one place: :class:`ConvertSettings`.

``usdbrdf convert``, ``batch`` and ``scene`` (and the library's
:func:`usdbrdf.convert.convert_measurement`) take these settings; an option
or argument left unset (None) takes the field's default here, so a file
converts alike through every front. Defaults that depend on the data are
None here and decided by the conversion from the measurement: the resolution
(:func:`usdbrdf.factor.plan.recommended_resolution` for a named layout; ``auto``
tries its candidates at their own), the smoothness (the solver's
:data:`usdbrdf.factor.DEFAULT_SMOOTHNESS`) and the budget
(:data:`usdbrdf.factor.lobes.DEFAULT_BUDGET`). :class:`usdbrdf.factor.FitPlan`
turns these settings into the fit; the same fields identify the asset in the
conversion cache (:func:`usdbrdf.pipeline.cache.cache_key`).
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass, fields, replace

from .errors import InputError
from .factor.layouts import AUTO

__all__ = ["ConvertSettings", "convert_settings", "parse_fallbacks", "JUDGES", "USD_FORMATS", "FALLBACKS",
           "SETTING_FLAGS"]

#: What ranks auto's candidates and keeps a refinement (``judge``).
JUDGES = ("probe", "held-out")
#: Layer formats of an asset (``file_format``).
USD_FORMATS = ("usda", "usdc")
#: The fitted fallbacks an asset can carry beside the factored node (``fallbacks``): ``preview``, the
#: UsdPreviewSurface on the universal ``outputs:surface`` (every renderer), and ``openpbr``, an OpenPBR Surface
#: on ``outputs:mtlx:surface`` (the renderers that read MaterialX).
FALLBACKS = ("preview", "openpbr")
#: The command-line flag of each setting, named in its error messages (the same in every command).
SETTING_FLAGS = {"name": "--name", "layout": "--layout", "resolution": "--resolution", "refine": "--refine",
                 "smoothness": "--smoothness", "loss": "--loss", "color_space": "--color-space",
                 "file_format": "--usd-format", "format": "--format", "budget": "--budget", "judge": "--judge",
                 "fallbacks": "--fallbacks", "keep_fallback": "--keep-fallback"}


@dataclass(frozen=True)
class ConvertSettings:
    """The settings of one conversion that change the asset's bytes (the module docstring has the rules)."""

    #: Asset and material name (None: from the file name, :func:`usdbrdf.convert.asset_name_for`).
    name: str | None = None
    #: ``auto`` (sums of lobes within ``budget``, judged by ``judge``), a registered layout, or ``recommended``
    #: (:data:`usdbrdf.factor.layouts.CHOSEN_LAYOUTS`).
    layout: str = AUTO
    resolution: int | None = None
    refine: bool = True
    smoothness: float | None = None
    #: What the refinement minimises (:data:`usdbrdf.factor.refine.LOSSES`): the render-weighted error by default.
    loss: str = "render"
    color_space: str = "lin_rec709"
    file_format: str = "usda"
    #: Input format name (None: from the file's magic bytes, then its extension).
    format: str | None = None
    budget: int | None = None
    #: ``probe`` (HDR-FLIP of a small render of the verifier's default scene) or ``held-out``.
    judge: str = "probe"
    #: Which of :data:`FALLBACKS` the asset carries (one or both; kept in that order).
    fallbacks: tuple[str, ...] = FALLBACKS
    #: Where the factorization is refused (it diverges, or renders worse than its own fallback), write an asset
    #: that keeps the fitted fallbacks only (:func:`usdbrdf.usd.write_fallback_asset`) instead of refusing it.
    keep_fallback: bool = False

    def __post_init__(self):
        """Every setting checked once, here, for every command that takes it: InputError naming its flag."""
        from .color import WORKING_SPACES
        from .factor.fit import MAX_SMOOTHNESS
        from .factor.layouts import MAX_RESOLUTION, check_layout_name
        from .factor.refine import LOSSES
        from .formats import formats

        def bad(field: str, expected: str):
            raise InputError(f"{SETTING_FLAGS[field]}: expected {expected}, got {getattr(self, field)!r}")

        def is_int(v) -> bool:
            return isinstance(v, numbers.Integral) and not isinstance(v, bool)

        if self.name is not None and not (isinstance(self.name, str) and self.name):
            bad("name", "a non-empty name")
        if not isinstance(self.layout, str):
            bad("layout", "a layout name")
        try:
            check_layout_name(self.layout)
        except InputError as exc:
            raise InputError(f"--layout: {exc}") from None
        if self.resolution is not None and not (is_int(self.resolution) and 2 <= self.resolution <= MAX_RESOLUTION):
            bad("resolution", f"an integer in [2, {MAX_RESOLUTION}]")
        if not isinstance(self.refine, bool):
            bad("refine", "true or false")
        if self.smoothness is not None and not (isinstance(self.smoothness, (int, float)) and
                                                not isinstance(self.smoothness, bool) and
                                                0 < self.smoothness <= MAX_SMOOTHNESS):
            bad("smoothness", f"a number in (0, {MAX_SMOOTHNESS:g}]")
        if self.loss not in LOSSES:
            bad("loss", f"one of {', '.join(LOSSES)}")
        if self.color_space not in WORKING_SPACES:
            bad("color_space", f"one of {', '.join(WORKING_SPACES)}")
        if self.file_format not in USD_FORMATS:
            bad("file_format", f"one of {', '.join(USD_FORMATS)}")
        if self.format is not None and self.format not in formats():
            bad("format", f"one of {', '.join(sorted(formats()))}")
        if self.budget is not None and not (is_int(self.budget) and self.budget >= 1):
            bad("budget", "a positive number of bytes")
        if self.judge not in JUDGES:
            bad("judge", f"one of {', '.join(JUDGES)}")
        if not (isinstance(self.fallbacks, tuple) and self.fallbacks and all(f in FALLBACKS for f in self.fallbacks)
                and len(set(self.fallbacks)) == len(self.fallbacks)):
            bad("fallbacks", f"one or both of {', '.join(FALLBACKS)}, each once")
        object.__setattr__(self, "fallbacks", tuple(f for f in FALLBACKS if f in self.fallbacks))  # one order
        if not isinstance(self.keep_fallback, bool):
            bad("keep_fallback", "true or false")

    def to_dict(self) -> dict:
        """Plain dict (JSON-serialisable, stable key order)."""
        return asdict(self)

    def with_(self, **changes) -> "ConvertSettings":
        """A copy with some fields changed."""
        return replace(self, **changes)


def parse_fallbacks(text: str | None) -> tuple[str, ...] | None:
    """``--fallbacks`` text (``"preview,openpbr"``, ``"openpbr"``) → the ``fallbacks`` setting (None stays None:
    the default); one clear error for an unknown name or none at all."""
    if text is None:
        return None
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in FALLBACKS]
    if unknown or not names:
        raise InputError(f"--fallbacks {text!r}: expected one or both of {', '.join(FALLBACKS)}, comma-separated "
                         "(an asset without a fallback draws nothing outside Storm and this plugin)")
    return names


def convert_settings(**given) -> ConvertSettings:
    """:class:`ConvertSettings` from keyword values, each None taking the field's default."""
    names = {f.name for f in fields(ConvertSettings)}
    unknown = sorted(set(given) - names)
    if unknown:
        raise TypeError(f"unknown conversion settings: {', '.join(unknown)}")
    return ConvertSettings(**{k: v for k, v in given.items() if v is not None})
