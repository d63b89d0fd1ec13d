"""What a conversion is asked for, with every default in one place: :class:`ConvertSettings`.

``usdbrdf convert``, ``batch`` and ``scene`` (and the library's
:func:`usdbrdf.convert.convert_measurement`) take these settings; an option
or argument left unset (None) takes the field's default here, so a file
converts alike through every front. Defaults that depend on the data are
None here and decided by the conversion from the measurement: the resolution
(:func:`usdbrdf.convert.recommended_resolution` for a named layout; ``auto``
tries its candidates at their own), the smoothness (the solver's
:data:`usdbrdf.factor.DEFAULT_SMOOTHNESS`) and the budget
(:data:`usdbrdf.factor.lobes.DEFAULT_BUDGET`). The same fields are the part
of a conversion cache key that changes an asset's bytes
(:func:`usdbrdf.pipeline.cache.cache_key`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

__all__ = ["ConvertSettings", "convert_settings"]


@dataclass(frozen=True)
class ConvertSettings:
    """The settings of one conversion that change the asset's bytes (the module docstring has the rules)."""

    #: Asset and material name (None: from the file name, :func:`usdbrdf.convert.asset_name_for`).
    name: str | None = None
    #: ``auto`` (sums of lobes within ``budget``, judged by ``judge``), a registered layout, or ``recommended``.
    layout: str = "auto"
    resolution: int | None = None
    refine: bool = True
    smoothness: float | None = None
    loss: str = "log"
    color_space: str = "lin_rec709"
    file_format: str = "usda"
    #: Input format name (None: from the file's magic bytes, then its extension).
    format: str | None = None
    budget: int | None = None
    #: ``probe`` (HDR-FLIP of a small render of the verifier's default scene) or ``held-out``.
    judge: str = "probe"

    def to_dict(self) -> dict:
        """Plain dict (JSON-serialisable, stable key order)."""
        return asdict(self)

    def with_(self, **changes) -> "ConvertSettings":
        """A copy with some fields changed."""
        return replace(self, **changes)


def convert_settings(**given) -> ConvertSettings:
    """:class:`ConvertSettings` from keyword values, each None taking the field's default."""
    names = {f.name for f in fields(ConvertSettings)}
    unknown = sorted(set(given) - names)
    if unknown:
        raise TypeError(f"unknown conversion settings: {', '.join(unknown)}")
    return ConvertSettings(**{k: v for k, v in given.items() if v is not None})
