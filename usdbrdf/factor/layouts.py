"""Factor layouts: which textures a factorization has and how their lookups combine.

A :class:`Layout` is

* ``textures`` — named square textures with their resolution R (R×R texels);
* ``terms`` — multiplicative terms, each a (texture name, projection name)
  pair; the model is f ≈ scale · Π_terms texture(projection(wi, wo));
* ``additive`` — optional additive terms of the same form, evaluated with
  their own per-channel scale and added to the product:
  f ≈ scale · Π_terms (…) + Σ_additive scale_a · texture_a(projection_a(wi, wo)).
  McCool's shaders add a separately stored specular s(h) this way. The
  log-space solve cannot fit an additive term (a sum has no logarithm that is
  linear in its parts): :func:`usdbrdf.factor.factorize` leaves additive
  textures at zero, and a non-linear refinement fits them.

A texture may be used by several terms. That is how the classic
parameterization of McCool et al. stays reciprocal by construction:
``pqp`` = p(wo) · q(h) · p(wi) uses one texture p for both directions, so
exchanging wi and wo exchanges two identical lookups.

Named layouts (:func:`get_layout`):

==============  ===========================================  ======================================
name            model                                        use
==============  ===========================================  ======================================
``pqp``         p(wo) · q(h) · p(wi)                         the paper's choice, reciprocal, any data
``pq``          p(wi) · q(h)                                 cheapest, light-dependent factor only
``pgp``         p(θ_o) · g(θ_h, θ_d) · p(θ_i)                isotropic data: g on the MERL-spaced grid,
                                                             p by θ alone (``wo_radial``, ``wi_radial``)
``pqp+s``       pqp + s(h)                                   McCool's separately stored specular
``d+pqp``       d(θ_i, θ_o) + pqp                            diffuse body plus a factored lobe
``d+pgp``       d(θ_i, θ_o) + pgp                            the same, isotropic lobe (Fresnel in θ_d)
``d+pgep``      d(θ_i, θ_o) + p g(θ_h, θ_d) e(θ_h, |φ_d|) p  a lobe that sees φ_d (colour shifts)
``d+pgp+g``     d(θ_i, θ_o) + pgp + g₂(θ_h, θ_d)             a second lobe: two highlights, sheen,
                                                             retro-reflection
``…+t``         one of the above + M(θ_h, θ_d, |φ_d|)        a residual table of what the factors
                (``d+pgep+t``, ``d+pgp+t``, ``pgp+t``;       miss (:mod:`usdbrdf.factor.table`)
                ``…+tw``: more cells along φ_d)
==============  ===========================================  ======================================

The ``d+`` layouts are sums of lobes: a pure product cannot hold a diffuse
body next to a sharp highlight (the log fit spends its factors on the
highlight and the body goes dark). d is an 8×8 map of the sorted polar
angles (projection ``theta_io``), fixed in size; see
:mod:`usdbrdf.factor.lobes` for how such a sum is fitted.

A texture used additively must not also be used multiplicatively (the two
roles need different value ranges and different solvers).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping

from ..errors import InputError
from .projections import get_projection

__all__ = [
    "MAX_RESOLUTION",
    "TextureSpec",
    "Term",
    "Layout",
    "register_layout",
    "get_layout",
    "layouts",
    "DEFAULT_RESOLUTION",
    "DIFFUSE_RESOLUTION",
    "TABLE_VARIANTS",
    "with_table",
    "base_layout",
    "AUTO",
    "RECOMMENDED_NAME",
    "CHOSEN_LAYOUTS",
    "AUTO_CANDIDATES",
    "RECOMMENDED",
    "check_layout_name",
    "layout_names_help",
]

#: Texture resolution of the named layouts when none is given.
DEFAULT_RESOLUTION = 64
#: Largest texels per side of a factor map: 3 × 1024² unknowns per map and channel already take minutes
#: to solve; larger maps ask for more memory than the fit's samples can constrain.
MAX_RESOLUTION = 1024


@dataclass(frozen=True)
class TextureSpec:
    """A square factor texture: ``name`` and resolution (``resolution`` × ``resolution`` texels).

    A ``fixed`` texture keeps its resolution when the layout is given one
    resolution for all (:meth:`Layout.with_resolution` with an int): the
    8×8 diffuse body of the ``d+…`` layouts does not grow with the lobe.
    """

    name: str
    resolution: int = DEFAULT_RESOLUTION
    fixed: bool = False

    def __post_init__(self):
        if not isinstance(self.resolution, int) or not 2 <= self.resolution <= MAX_RESOLUTION:
            raise InputError(f"texture {self.name!r}: resolution must be an integer in [2, {MAX_RESOLUTION}], "
                             f"got {self.resolution!r}")


@dataclass(frozen=True)
class Term:
    """One lookup: texture ``texture`` sampled at projection ``projection`` of (wi, wo)."""

    texture: str
    projection: str


@dataclass(frozen=True)
class Layout:
    """Textures plus multiplicative and additive terms (see the module docstring)."""

    name: str
    textures: tuple[TextureSpec, ...]
    terms: tuple[Term, ...]
    additive: tuple[Term, ...] = field(default=())

    def __post_init__(self):
        names = [t.name for t in self.textures]
        if len(set(names)) != len(names):
            raise InputError(f"layout {self.name!r}: duplicate texture names {names}")
        if not self.terms:
            raise InputError(f"layout {self.name!r}: needs at least one multiplicative term")
        for term in self.terms + self.additive:
            if term.texture not in names:
                raise InputError(f"layout {self.name!r}: term uses unknown texture {term.texture!r}")
            get_projection(term.projection)  # raises for an unknown projection
        mult = {t.texture for t in self.terms}
        add = {t.texture for t in self.additive}
        if mult & add:
            raise InputError(f"layout {self.name!r}: textures {sorted(mult & add)} are used both "
                             "multiplicatively and additively")
        for term in self.terms:
            if get_projection(term.projection).is_table:
                raise InputError(f"layout {self.name!r}: a table projection ({term.projection}) is an additive "
                                 "lobe, not a factor")
        tables = [k for k, t in enumerate(self.additive) if get_projection(t.projection).is_table]
        if tables and tables != [len(self.additive) - 1]:
            raise InputError(f"layout {self.name!r}: a table term is the last additive term, and there is one")
        if tables:
            from .table import table_shape

            term = self.additive[-1]
            shape = table_shape(term.projection)
            if self.texture(term.texture).resolution != shape.resolution:
                raise InputError(f"layout {self.name!r}: table texture {term.texture!r} on {term.projection} "
                                 f"must be {shape.resolution}² (usdbrdf.factor.table), got "
                                 f"{self.texture(term.texture).resolution}²")
        unused = set(names) - mult - add
        if unused:
            raise InputError(f"layout {self.name!r}: textures {sorted(unused)} are used by no term")

    # --- facts -------------------------------------------------------------------------

    def texture(self, name: str) -> TextureSpec:
        for t in self.textures:
            if t.name == name:
                return t
        raise KeyError(name)

    @property
    def factor_textures(self) -> tuple[TextureSpec, ...]:
        """The textures of multiplicative terms, in layout order (the unknowns of the log solve)."""
        used = {t.texture for t in self.terms}
        return tuple(t for t in self.textures if t.name in used)

    @property
    def additive_textures(self) -> tuple[TextureSpec, ...]:
        used = {t.texture for t in self.additive}
        return tuple(t for t in self.textures if t.name in used)

    @property
    def resolution(self) -> int:
        """The layout's resolution as users name it: the largest texture that grows with it (not ``fixed``:
        the 8×8 diffuse body and the 112² residual table keep their sizes), else the largest texture."""
        grown = [t.resolution for t in self.textures if not t.fixed]
        return max(grown or [t.resolution for t in self.textures])

    @property
    def table_textures(self) -> tuple[str, ...]:
        """Textures of the residual table lobe (table projections, :mod:`usdbrdf.factor.table`)."""
        return tuple(t.texture for t in self.additive if get_projection(t.projection).is_table)

    def multiplicity(self, texture: str) -> int:
        """How many multiplicative terms use ``texture`` (its gauge weight: scaling the texture by
        c scales the product by c**multiplicity)."""
        return sum(1 for t in self.terms if t.texture == texture)

    @property
    def is_reciprocal(self) -> bool:
        """Whether exchanging wi and wo maps the multiset of terms onto itself (Helmholtz reciprocity
        by construction), judged from each projection's ``swap``."""

        def swapped(terms):
            out = []
            for t in terms:
                s = get_projection(t.projection).swap
                if s is None:
                    return None
                out.append((t.texture, s))
            return sorted(out)

        for terms in (self.terms, self.additive):
            s = swapped(terms)
            if s is None or s != sorted((t.texture, t.projection) for t in terms):
                return False
        return True

    def with_resolution(self, resolution: int | Mapping[str, int] | None) -> "Layout":
        """A copy with all textures at ``resolution`` (int) or per texture (mapping name → R)."""
        if resolution is None:
            return self
        if isinstance(resolution, Mapping):
            unknown = set(resolution) - {t.name for t in self.textures}
            if unknown:
                raise InputError(f"layout {self.name!r} has no textures {sorted(unknown)}")
            tex = tuple(replace(t, resolution=int(resolution.get(t.name, t.resolution))) for t in self.textures)
        else:
            if isinstance(resolution, bool) or int(resolution) != resolution:
                raise InputError(f"resolution must be an integer, got {resolution!r}")
            tex = tuple(t if t.fixed else replace(t, resolution=int(resolution)) for t in self.textures)
        return replace(self, textures=tex)

    def with_additive(self, texture: str, projection: str, resolution: int | None = None,
                      fixed: bool = False) -> "Layout":
        """A copy with an additive term ``texture(projection)`` (a new texture of that name)."""
        res = resolution or max(t.resolution for t in self.textures)
        return replace(self, textures=self.textures + (TextureSpec(texture, res, fixed),),
                       additive=self.additive + (Term(texture, projection),))

    @property
    def product(self) -> "Layout":
        """The multiplicative part alone (the layout the log-space solve fits)."""
        if not self.additive:
            return self
        return replace(self, name=f"{self.name}:product", textures=self.factor_textures, additive=())

    # --- serialisation -----------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "textures": [{"name": t.name, "resolution": t.resolution, **({"fixed": True} if t.fixed else {})}
                         for t in self.textures],
            "terms": [{"texture": t.texture, "projection": t.projection} for t in self.terms],
            "additive": [{"texture": t.texture, "projection": t.projection} for t in self.additive],
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "Layout":
        return cls(
            name=str(d["name"]),
            textures=tuple(TextureSpec(str(t["name"]), int(t["resolution"]), bool(t.get("fixed", False)))
                           for t in d["textures"]),
            terms=tuple(Term(str(t["texture"]), str(t["projection"])) for t in d["terms"]),
            additive=tuple(Term(str(t["texture"]), str(t["projection"])) for t in d.get("additive", ())),
        )


_REGISTRY: dict[str, Layout] = {}


def register_layout(layout: Layout, replace: bool = False) -> Layout:
    """Add a named layout (re-registering a name needs ``replace=True``)."""
    if layout.name in _REGISTRY and not replace:
        raise InputError(f"layout {layout.name!r} is already registered (pass replace=True to override)")
    _REGISTRY[layout.name] = layout
    return layout


def get_layout(layout: str | Layout, resolution: int | Mapping[str, int] | None = None) -> Layout:
    """A registered layout by name (or a :class:`Layout` as is), at ``resolution`` if given."""
    if isinstance(layout, Layout):
        return layout.with_resolution(resolution)
    try:
        base = _REGISTRY[layout]
    except KeyError:
        raise InputError(f"unknown layout {layout!r}; registered: {', '.join(sorted(_REGISTRY))}") from None
    return base.with_resolution(resolution)


def layouts() -> dict[str, Layout]:
    """A copy of the registry, name → :class:`Layout` (at :data:`DEFAULT_RESOLUTION`)."""
    return dict(_REGISTRY)


register_layout(Layout("pqp", (TextureSpec("p"), TextureSpec("q")),
                       (Term("p", "wo"), Term("q", "h"), Term("p", "wi"))))
register_layout(Layout("pq", (TextureSpec("p"), TextureSpec("q")),
                       (Term("p", "wi"), Term("q", "h"))))
# The isotropic layouts look p up by θ alone (wo_radial / wi_radial): p(w) of an isotropic material has no
# azimuth, and a map looked up at the direction's azimuth renders differently under another renderer's
# tangent (bilinear interpolation between ring-averaged texels depends on azimuth: Storm, which builds its
# own tangent, against the verifier FLIP 0.027 on cc_ibiza_sunset).
register_layout(Layout("pgp", (TextureSpec("p"), TextureSpec("g")),
                       (Term("p", "wo_radial"), Term("g", "theta_hd"), Term("p", "wi_radial"))))
# McCool's product plus a separately stored specular s(h); the log solve leaves
# s at zero and usdbrdf.factor.refine fits it jointly with the product.
register_layout(replace(get_layout("pqp").with_additive("s", "h"), name="pqp+s"))

# Sums of lobes (usdbrdf.factor.lobes fits them): a diffuse body d(θ_i, θ_o) plus factored lobes.
#: Texels per side of the diffuse body d(θ_i, θ_o) of the ``d+`` layouts.
DIFFUSE_RESOLUTION = 8
register_layout(replace(get_layout("pqp").with_additive("d", "theta_io", DIFFUSE_RESOLUTION, fixed=True),
                        name="d+pqp"))
register_layout(replace(get_layout("pgp").with_additive("d", "theta_io", DIFFUSE_RESOLUTION, fixed=True),
                        name="d+pgp"))
register_layout(Layout("d+pgep", (TextureSpec("p"), TextureSpec("g"), TextureSpec("e"),
                                  TextureSpec("d", DIFFUSE_RESOLUTION, fixed=True)),
                       (Term("p", "wo_radial"), Term("g", "theta_hd"), Term("e", "theta_h_abs_phi_d"),
                        Term("p", "wi_radial")),
                       (Term("d", "theta_io"),)))
register_layout(replace(get_layout("d+pgp").with_additive("g2", "theta_hd"), name="d+pgp+g"))

# The residual table lobe (usdbrdf.factor.table): a fitted layout plus M(θ_h, θ_d, |φ_d|), fixed size.
#: Layout name suffix → table projection of the residual table lobe.
TABLE_VARIANTS = {"+t": "rusinkiewicz_table", "+tw": "rusinkiewicz_table_w"}


def base_layout(layout):
    """``layout`` without its residual table lobe (the layout the factors are fitted as)."""
    table = set(layout.table_textures)
    suffix = next((s for s in sorted(TABLE_VARIANTS, key=len, reverse=True) if layout.name.endswith(s)), None)
    name = layout.name[: -len(suffix)] if suffix else layout.name + ":base"
    return replace(layout, name=name, textures=tuple(t for t in layout.textures if t.name not in table),
                   additive=tuple(t for t in layout.additive if t.texture not in table))


def with_table(layout: Layout, suffix: str = "+t") -> Layout:
    """``layout`` plus the residual table lobe of ``suffix`` (:data:`TABLE_VARIANTS`), named layout + suffix."""
    from .table import table_shape

    projection = TABLE_VARIANTS[suffix]
    return replace(layout.with_additive("t", projection, table_shape(projection).resolution, fixed=True),
                   name=layout.name + suffix)


for _name in ("d+pgep", "d+pgp", "pgp"):
    for _suffix in TABLE_VARIANTS:
        register_layout(with_table(get_layout(_name), _suffix))


# --- what the fit plan chooses among (usdbrdf.factor.plan) ------------------------------------------------
#: The layout name that fits :data:`AUTO_CANDIDATES` and keeps the best (the default of every command).
AUTO = "auto"
#: The layout name that resolves to :data:`RECOMMENDED` of the measurement's isotropy.
RECOMMENDED_NAME = "recommended"
#: Layout names that are not a layout but chosen per measurement by the fit plan.
CHOSEN_LAYOUTS = (AUTO, RECOMMENDED_NAME)
#: (layout, resolution) pairs ``auto`` fits, in the order ties go by: for isotropic data (``True``) sums of
#: lobes that see φ_d, two lobes, one lobe and the plain product; for anisotropic data the paper's product with
#: and without the diffuse body.
AUTO_CANDIDATES = {True: (("d+pgep", 32), ("d+pgp+g", 32), ("d+pgp", 32), ("pgp", 32)),
                   False: (("d+pqp", 32), ("pqp", 32))}
#: What ``recommended`` resolves to, by isotropy.
RECOMMENDED = {True: "pgp", False: "pqp"}


def check_layout_name(name) -> str:
    """``name`` when it is a registered layout or one of :data:`CHOSEN_LAYOUTS`; InputError naming them otherwise."""
    if not isinstance(name, str):
        raise InputError(f"expected a layout name, got {name!r}")
    if name not in CHOSEN_LAYOUTS:
        get_layout(name)
    return name


def layout_names_help() -> str:
    """The layout names every command's ``--layout`` help lists, from the registry."""
    return ", ".join([*CHOSEN_LAYOUTS, *_REGISTRY])

