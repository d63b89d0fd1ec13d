"""The ABC model (Löw et al. 2012) and its published fits to the 100 MERL materials (``usdbrdf/data``)."""

from __future__ import annotations

import csv
import difflib
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import ClassVar

import numpy as np

from ..errors import InputError
from ..geometry import half_vector
from ._params import _INV_PI, RGB, _channel_array, _cos_theta_d, _float, _rgb, _set
from .fresnel import fresnel_dielectric
from .models import AnalyticModel


# --- ABC (Löw et al. 2012) ------------------------------------------------------------------


@dataclass(frozen=True)
class ABC(AnalyticModel):
    """ABC microfacet BRDF of Löw, Kronander, Ynnerman & Unger 2012 ("BRDF models for
    accurate and efficient rendering of glossy surfaces", ACM TOG 31(1)), in the form
    its published MERL fits use:

        f = kd/π + F(cosθd; ior) · S(1 − h·n) · G / (π cosθi cosθo),
        S(x) = A / (1 + B x)^C,

    where h = normalize(wi + wo), cosθd = wi·h, F the exact unpolarised
    dielectric Fresnel term (:func:`fresnel_dielectric`) and G the V-cavity
    geometry term of Cook & Torrance 1982,
    G = min(1, 2 (n·h)(n·wo)/(wo·h), 2 (n·h)(n·wi)/(wi·h)).
    S is not a normalised distribution; A carries the scale. The 1/π in
    the specular term is the normalisation the published MERL fits were made
    with (the table of the supplemental material; J. Dupuy's dj_brdf and the
    bbm library's "LowMicrofacetFit" evaluate the fits the same way).

    This is the paper's microfacet variant, S on 1 − cosθh; its
    smooth-surface model (S on the squared projected half vector, no
    geometry term) is a different function and the fits do not apply to it.

    Parameters:
        A: specular scale per channel (≥ 0; 1/sr after the 1/π).
        B: lobe sharpness (≥ 0, dimensionless).
        C: fall-off exponent (dimensionless).
        kd: diffuse albedo, RGB (≥ 0).
        ior: relative index of refraction of the Fresnel term (> 0).
        material: a label, e.g. the MERL name the parameters were fitted to.
    """

    A: RGB
    B: float
    C: float
    kd: RGB = (0.0, 0.0, 0.0)
    ior: float = 1.5
    material: str = ""
    _name: ClassVar[str] = "abc"

    def __post_init__(self):
        _set(self, "A", _rgb(self.A, "abc A"))
        _set(self, "B", _float(self.B, "abc B", nonnegative=True))
        _set(self, "C", _float(self.C, "abc C"))
        _set(self, "kd", _rgb(self.kd, "abc kd"))
        _set(self, "ior", _float(self.ior, "abc ior", positive=True))
        _set(self, "material", str(self.material))

    def _eval(self, wi, wo):
        h = half_vector(wi, wo)
        hz = h[:, 2]
        cd = _cos_theta_d(wi, wo)
        s = np.power(1.0 + self.B * np.maximum(1.0 - hz, 0.0), -self.C)
        g = np.minimum(1.0, 2.0 * hz * np.minimum(wi[:, 2], wo[:, 2]) / cd)
        spec = s * g / (math.pi * wi[:, 2] * wo[:, 2])
        spec *= fresnel_dielectric(cd, self.ior)
        return spec[:, None] * _channel_array(self.A) + _channel_array(self.kd) * _INV_PI


_ABC_TABLE = "merl_abc_fits_low2012.csv"


@lru_cache(maxsize=1)
def _abc_fits() -> dict[str, ABC]:
    """The packaged table of ABC fits, name → model, in file order."""
    text = resources.files("usdbrdf").joinpath("data", _ABC_TABLE).read_text(encoding="utf-8")
    out: dict[str, ABC] = {}
    for row in csv.DictReader(text.splitlines()):
        name = row["name"].strip()
        out[name] = ABC(
            A=(float(row["A_r"]), float(row["A_g"]), float(row["A_b"])),
            B=float(row["B"]),
            C=float(row["C"]),
            kd=(float(row["kD_r"]), float(row["kD_g"]), float(row["kD_b"])),
            ior=float(row["ior"]),
            material=name,
        )
    return out


def abc_material_names() -> list[str]:
    """Names of the 100 MERL materials with published ABC fits, in table order."""
    return list(_abc_fits())


def abc_material(name: str) -> ABC:
    """The published ABC fit of a MERL material (e.g. "chrome", "gold-metallic-paint").

    Case-insensitive; a trailing ".binary" is ignored. Raises InputError with
    the closest names for an unknown one.
    """
    fits = _abc_fits()
    key = str(name).strip().lower()
    if key.endswith(".binary"):
        key = key[: -len(".binary")]
    if key in fits:
        return fits[key]
    close = difflib.get_close_matches(key, list(fits), n=5, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise InputError(f"no ABC fit for MERL material {name!r}{hint} ({len(fits)} names: see abc_material_names())")


