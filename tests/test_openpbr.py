"""The OpenPBR fallback: its BRDF (usdbrdf.openpbr) against MaterialX's own GLSL and against physics, its fit,
its USD network and the ``--fallbacks`` option."""

from __future__ import annotations

import math

import numpy as np
import pytest

import usdbrdf.usd as uu
from usdbrdf.factor import Factorization, get_layout
from usdbrdf.geometry import uniform_hemisphere
from usdbrdf.openpbr import OPENPBR_NODE_ID, OpenPbr, openpbr_response
from usdbrdf.samples import MeasuredBrdf

#: Materials that exercise every closure the module restates.
CASES = {
    "plastic": OpenPbr(base_color=(0.6, 0.2, 0.1), specular_roughness=0.25, specular_ior=1.5),
    "rough_diffuse": OpenPbr(base_color=(0.3, 0.5, 0.7), base_diffuse_roughness=0.8, specular_roughness=0.7),
    "metal": OpenPbr(base_color=(0.95, 0.7, 0.3), base_metalness=1.0, specular_color=(0.8, 0.9, 1.0),
                     specular_roughness=0.3),
    "coated": OpenPbr(base_color=(0.1, 0.3, 0.1), specular_roughness=0.5, coat_weight=0.8, coat_roughness=0.1),
    "fuzzy": OpenPbr(base_color=(0.2, 0.2, 0.6), fuzz_weight=0.9, fuzz_color=(0.9, 0.8, 0.7), fuzz_roughness=0.4),
}


def _albedo(material: OpenPbr, cos_o: float, n: int = 400_000) -> np.ndarray:
    """Directional albedo ∫ f cosθ_i dω_i at one view angle, by uniform hemisphere Monte Carlo."""
    wi = uniform_hemisphere(n, 7)
    wo = np.tile([math.sqrt(1.0 - cos_o * cos_o), 0.0, cos_o], (n, 1))
    return openpbr_response(wi, wo, material.arrays()).mean(axis=0) * 2.0 * math.pi


@pytest.mark.parametrize("cos_o", [1.0, 0.6, 0.3])
def test_white_materials_conserve_energy(cos_o):
    """OpenPBR's promise, which MaterialX's energy compensation keeps: a white metal and a white dielectric over
    a white Lambertian base reflect all the light (the analytic albedo fits leave a few per cent)."""
    white_metal = OpenPbr(base_color=(1, 1, 1), base_metalness=1.0, specular_roughness=0.5)
    white_plastic = OpenPbr(base_color=(1, 1, 1), specular_roughness=0.3)
    for material in (white_metal, white_plastic):
        np.testing.assert_allclose(_albedo(material, cos_o), 1.0, atol=0.03)


def test_a_smooth_metal_is_ggx_with_schlick_fresnel():
    """base_metalness 1 with a white F82 tint is GGX (height-correlated Smith) with Schlick's Fresnel, times the
    energy compensation 1 + F (1 − E)/E: close to 1 for a smooth lobe (up to 7 % at grazing view, where E
    falls; a little under 1 where MaterialX's analytic E fit exceeds 1): usdbrdf.analytic's independent GGX."""
    from usdbrdf.analytic import Microfacet

    f0 = (0.9, 0.6, 0.3)
    wi, wo = uniform_hemisphere(2000, 1), uniform_hemisphere(2000, 2)
    near = np.einsum("ij,ij->i", wi, wo) > -0.5
    wi, wo = wi[near], wo[near]
    ours = OpenPbr(base_color=f0, base_metalness=1.0, specular_roughness=0.15).evaluate(wi, wo)
    ggx = Microfacet(distribution="ggx", alpha_x=0.15 ** 2, masking="height-correlated", fresnel="schlick",
                     f0=f0, kd=(0.0, 0.0, 0.0))(wi, wo)[:, :3]
    bright = ggx > 1e-3 * ggx.max()
    ratio = ours[bright] / ggx[bright]
    assert ratio.min() > 0.995 and ratio.max() < 1.08 and np.median(ratio) < 1.01, (ratio.min(), ratio.max())


@pytest.mark.slow
def test_numpy_and_jax_evaluate_alike():
    """The fit differentiates the function the asset is judged with: one definition, two array modules."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    wi, wo = uniform_hemisphere(200, 3), uniform_hemisphere(200, 4)
    for material in CASES.values():
        a = openpbr_response(wi, wo, material.arrays())
        b = np.asarray(openpbr_response(jnp.asarray(wi), jnp.asarray(wo), material.arrays(jnp)))
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-14)


def _asset(tmp_path, name: str, openpbr: OpenPbr) -> object:
    r = 8
    fac = Factorization(get_layout("pgp", r), {"p": np.ones((r, r, 3)), "g": np.ones((r, r, 3))},
                        np.array([0.5, 0.4, 0.3]) / np.pi)
    uu.write_material_asset(fac, tmp_path / name, name, openpbr=openpbr.inputs())
    wi, wo = uniform_hemisphere(3000, 1), uniform_hemisphere(3000, 2)
    np.savez(tmp_path / f"{name}.npz", wi=wi, wo=wo, f=fac.evaluate(wi, wo))
    return tmp_path / name / f"{name}.usda"


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_materialx_glsl_draws_what_usdbrdf_openpbr_evaluates(case, tmp_path):
    """The contract: the verifier's OpenPBR pass runs the GLSL MaterialX's own generator writes for
    open_pbr_surface; the CPU twin shades the same pixels with usdbrdf.openpbr. They agree to float rounding on
    every closure (diffuse, dielectric, metal, coat, fuzz), so what the fit minimises is what MaterialX draws."""
    from usdbrdf.verify import verify

    layer = _asset(tmp_path, case, CASES[case])
    report = verify(layer, None, size=96, frames=0, table_shape=None, source=tmp_path / f"{case}.npz")
    entry = report.materials[0]
    print(case, entry.openpbr_gpu_cpu_max_rel_diff)
    assert entry.openpbr_gpu_cpu_max_rel_diff < 1e-3
    assert report.flip["openpbr"] is not None


@pytest.mark.slow
def test_the_fit_recovers_a_known_openpbr_material():
    """Samples of a known OpenPBR material, fitted back: its look (render-weighted error ≈ 0) and the parameters
    that set it (roughness, colour, metalness)."""
    from usdbrdf.openpbr_fit import fit_openpbr

    truth = OpenPbr(base_color=(0.5, 0.25, 0.1), specular_roughness=0.35, specular_ior=1.6)
    wi, wo = uniform_hemisphere(6000, 11), uniform_hemisphere(6000, 12)
    brdf = MeasuredBrdf(wi=wi, wo=wo, values=truth.evaluate(wi, wo), weights=np.ones(len(wi)),
                        valid=np.ones(len(wi), dtype=bool))
    fit = fit_openpbr(brdf)
    p = fit.params
    print(p, fit.errors)
    assert fit.errors["render_rmse"] < 0.01
    assert abs(p.specular_roughness - 0.35) < 0.03
    np.testing.assert_allclose(p.base_color, truth.base_color, atol=0.03)
    assert p.base_metalness < 0.1


def test_an_asset_carries_the_openpbr_network_and_validate_checks_it(tmp_path):
    """outputs:mtlx:surface → an ND_open_pbr_surface_surfaceshader Shader with the fitted inputs, readable back;
    validate passes it, and names an input the MaterialX definition does not have or types differently."""
    from pxr import Sdf, Usd, UsdShade

    from usdbrdf.usd.mtlx import read_openpbr
    from usdbrdf.usd.validate import validate_asset

    material = CASES["coated"]
    layer = _asset(tmp_path, "coated", material)
    stage = Usd.Stage.Open(str(layer))
    mat = UsdShade.Material(stage.GetPrimAtPath("/coated/Looks/coated"))
    source = mat.ComputeSurfaceSource("mtlx")[0]
    assert UsdShade.Shader(source.GetPrim()).GetShaderId() == OPENPBR_NODE_ID
    back = read_openpbr(mat)
    assert back is not None
    for name, value in material.inputs().items():
        if hasattr(back, name):
            np.testing.assert_allclose(getattr(back, name), value, rtol=1e-6)
    assert validate_asset(layer).ok

    shader = source.GetPrim()
    shader.CreateAttribute("inputs:coat_weight_typo", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.GetAttribute("inputs:specular_ior").Clear()
    shader.RemoveProperty("inputs:specular_ior")
    shader.CreateAttribute("inputs:specular_ior", Sdf.ValueTypeNames.Color3f).Set((1.5, 1.5, 1.5))
    stage.GetRootLayer().Save()
    report = validate_asset(layer)
    names = sorted(i.name for i in report.errors)
    assert names == ["OpenPbrInputType", "OpenPbrUnknownInput"], [i.message for i in report.errors]


@pytest.mark.slow
def test_fallbacks_option_leaves_out_what_a_pipeline_does_not_want(tmp_path, run_cli):
    """--fallbacks preview: no mtlx surface; --fallbacks openpbr: no universal surface; a wrong name: exit 2
    with one line, nothing written."""
    from pxr import Usd, UsdShade

    src = tmp_path / "lam.npz"
    wi, wo = uniform_hemisphere(3000, 1), uniform_hemisphere(3000, 2)
    np.savez(src, wi=wi, wo=wo, f=np.full((3000, 3), 0.5 / np.pi))
    code, _, err = run_cli("convert", src, "-o", tmp_path / "bad", "--fallbacks", "preview,mdl")
    assert code == 2 and "--fallbacks" in err and "mdl" in err and not (tmp_path / "bad").exists()
    for choice, has_preview, has_mtlx in (("preview", True, False), ("openpbr", False, True)):
        out = tmp_path / choice
        code, _, err = run_cli("convert", src, "-o", out, "--fallbacks", choice, "--layout", "pgp",
                               "--resolution", "8", "--no-refine", "--json")
        assert code == 0, err
        stage = Usd.Stage.Open(str(out / "lam.usda"))
        mat = UsdShade.Material(stage.GetPrimAtPath("/lam/Looks/lam"))
        prim = mat.GetPrim()
        assert prim.GetAttribute("outputs:surface").HasAuthoredConnections() == has_preview
        assert prim.HasAttribute("outputs:mtlx:surface") == has_mtlx
        assert stage.GetPrimAtPath("/lam/Looks/lam/PreviewSurface").IsValid() == has_preview


def test_fallbacks_setting_is_checked_and_ordered():
    from usdbrdf.errors import InputError
    from usdbrdf.settings import convert_settings, parse_fallbacks

    assert convert_settings().fallbacks == ("preview", "openpbr")
    assert convert_settings(fallbacks=("openpbr", "preview")).fallbacks == ("preview", "openpbr")
    assert parse_fallbacks("openpbr") == ("openpbr",)
    for bad in ("", "none"):
        with pytest.raises(InputError, match="--fallbacks"):
            parse_fallbacks(bad)
    for bad in ((), ("preview", "preview")):
        with pytest.raises(InputError, match="--fallbacks"):
            convert_settings(fallbacks=bad)
