"""Image-based light: the lat-long convention, the environment as a light, the Monte Carlo reference, Storm's maps
built by the verifier, the dome table, and the factored material under a DomeLight in both renderers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import usdbrdf.usd  # noqa: F401  (registers the schema before any stage is opened)
from conftest import RGL_FILES
from usdbrdf.dome import (
    Environment,
    DOME_TABLE_LOBES,
    DOME_TABLE_ROWS,
    dome_table_lobes,
    dome_table_shade,
    fit_dome_table,
    latlong_direction,
    latlong_uv,
    procedural_sky,
    write_environment,
)

REPO = Path(__file__).resolve().parents[1]
SKY = REPO / "examples" / "data" / "sky_sun.exr"


def _dense_integral(env: Environment, weight) -> np.ndarray:
    """∫ L(d) weight(d) dω by a fine midpoint rule over the sphere (independent of the sampling code)."""
    h, w = 512, 1024
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    d = latlong_direction(u[None, :], v[:, None])
    dw = (math.pi / h) * (2.0 * math.pi / w) * np.sin(math.pi * v)[:, None]
    return (env.texel_radiance(d) * (weight(d) * dw)[..., None]).sum(axis=(0, 1))


def test_latlong_is_storms_project_to_latlong():
    """ProjectToLatLong (hdSt surfaceHelpers.glslfx): +Y is v = 0, +Z is u = ½, +X u = ¼, −X u = ¾."""
    u, v = latlong_uv(np.array([[0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0]]))
    np.testing.assert_allclose(v, [0.0, 0.5, 0.5, 0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(u[1:4], [0.5, 0.25, 0.75], atol=1e-12)
    d = np.random.default_rng(0).normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(latlong_direction(*latlong_uv(d)), d, atol=1e-12)


def test_environment_sampling_is_a_density_and_integrates_the_image():
    env = procedural_sky(64, 32)
    rng = np.random.default_rng(1)
    d, pdf = env.sample(400_000, rng)
    np.testing.assert_allclose(env.pdf(d), pdf, rtol=1e-12)
    assert np.mean(1.0 / pdf) == pytest.approx(4.0 * math.pi, rel=0.01)
    truth = _dense_integral(env, lambda x: np.ones(x.shape[:-1]))
    np.testing.assert_allclose((env.texel_radiance(d) / pdf[:, None]).mean(axis=0), truth, rtol=0.01)


def test_procedural_sky_sun_gives_its_irradiance():
    """The sun disc alone (sky and ground set to black) has the irradiance it was made with, facing it."""
    el, az = math.radians(35.0), math.radians(40.0)
    sun = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    env = procedural_sky(512, 256, sun_irradiance=3.0, sky=(0, 0, 0), horizon=(0, 0, 0), ground=(0, 0, 0))
    e = _dense_integral(env, lambda d: np.maximum(d @ sun, 0.0))
    np.testing.assert_allclose(e / np.array([1.0, 0.93, 0.82]), 3.0, rtol=0.01)


def test_environment_read_refuses_bad_files(tmp_path):
    from usdbrdf.errors import InputError

    with pytest.raises(InputError, match="cannot open environment"):
        Environment.read(tmp_path / "missing.exr")
    (tmp_path / "junk.exr").write_bytes(b"not an image")
    with pytest.raises(InputError, match="junk.exr"):
        Environment.read(tmp_path / "junk.exr")
    with pytest.raises(InputError, match="not a regular file"):
        Environment.read(tmp_path)
    bad = procedural_sky(8, 4)
    bad.texels[0, 0] = -1.0
    with pytest.raises(InputError, match=">= 0"):
        Environment(bad.texels)
    path = write_environment(tmp_path / "sky.exr", procedural_sky(16, 8))
    np.testing.assert_allclose(Environment.read(path).texels, procedural_sky(16, 8).texels, rtol=2e-3, atol=1e-3)


def _flat_gbuffer(normal, count):
    from usdbrdf.verify.render import GBuffer

    n = np.asarray(normal, dtype=np.float64)
    t = np.cross([0.0, 0.0, 1.0], n) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    return GBuffer(np.zeros((1, count, 3)), np.broadcast_to(n, (1, count, 3)).copy(),
                   np.broadcast_to(t, (1, count, 3)).copy(), np.zeros((1, count), dtype=np.int64))


@pytest.mark.parametrize("alpha", [0.05, 0.5])
def test_reference_of_a_lambertian_is_its_albedo_times_the_irradiance(alpha):
    """ρ/π under the sky: ρ E(n)/π with E by dense quadrature; the estimate within 4 standard errors and 1 %."""
    from usdbrdf.verify.dome_reference import shade_dome
    from usdbrdf.verify.scene import DomeLight

    env = Environment.read(SKY)
    n = np.array([0.0, 0.6, 0.8])
    g = _flat_gbuffer(n, 200)
    dome = DomeLight((2.0, 2.0, 2.0), env, np.eye(3))
    rho = np.array([0.8, 0.5, 0.2])
    est = shade_dome(lambda wi, wo: np.broadcast_to(rho / math.pi, (len(wi), 3)), g, np.ones((1, 200), bool), dome,
                     5.0 * n, alpha, rounds=32, seed=3)
    truth = 2.0 * rho * _dense_integral(env, lambda d: np.maximum(d @ n, 0.0)) / math.pi
    mean = est.radiance.mean(axis=0)
    err = np.sqrt((est.stderr ** 2).mean(axis=0) / 200)
    assert np.all(np.abs(mean - truth) < 4 * err + 1e-12), (mean, truth, err)
    np.testing.assert_allclose(mean, truth, rtol=0.01)


def test_dome_table_of_a_lambertian_is_all_diffuse():
    """g = ρ cos θ_i / π is the diffuse kernel itself: T_d = ρ and every lobe's weight 0 at every θ_o."""
    rho = np.array([0.7, 0.4, 0.1])
    table = fit_dome_table(lambda wi, wo: np.broadcast_to(rho / math.pi, (len(wi), 3)), 3, bins=8, azimuths=1)
    assert table.shape == (DOME_TABLE_ROWS, 8, 3) and dome_table_lobes(table.shape[0]) == DOME_TABLE_LOBES
    np.testing.assert_allclose(table[0], np.broadcast_to(rho, (8, 3)), rtol=2e-3)
    np.testing.assert_allclose(table[1::2], 0.0, atol=2e-3)


def test_dome_table_keeps_the_albedo_of_a_glossy_brdf():
    """T_d + Σ T_k is the directional albedo of the BRDF (a constant dome is exact), here a GGX with Fresnel
    whose albedo comes from an independent quadrature; its narrowest lobe is narrow (r well below 1), each
    lobe's (r, β) is the same in every bin, and no two lobes are the same."""
    from usdbrdf.analytic import make_model

    model = make_model("ggx", alpha_x=0.15, f0=0.9)
    table = fit_dome_table(model, 3, bins=8, azimuths=1)
    from usdbrdf.geometry import fibonacci_hemisphere

    wi = fibonacci_hemisphere(400_000)
    for k, theta in enumerate((np.arange(8) + 0.5) / 8 * math.pi / 2):
        if k in (0, 7):
            continue
        wo = np.broadcast_to([math.sin(theta), 0.0, math.cos(theta)], wi.shape)
        albedo = float(np.mean(np.asarray(model(wi, wo))[:, 0] * wi[:, 2]) * 2 * math.pi)
        assert table[0, k, 0] + table[1::2, k, 0].sum() == pytest.approx(albedo, rel=0.03)
    params = table[2::2]  # (K, bins, 3): (r, β, 0)
    assert np.all(params == params[:, :1]) and params[:, 0, 0].min() < 0.5
    assert len({(float(r), float(b)) for r, b, _ in params[:, 0]}) == DOME_TABLE_LOBES


def test_a_sharp_lobe_of_the_dome_table_takes_no_negative_weight():
    """A near-mirror GGX (α = 0.01, Storm's roughness 0.1) is drawn with lobes sharper than 0.2; none takes a
    negative weight in any bin or channel (one would draw a hole in the middle of a small bright light's highlight)."""
    from usdbrdf.analytic import make_model

    table = fit_dome_table(make_model("ggx", alpha_x=0.01, f0=0.9), 3, bins=8, azimuths=1)
    params = table[2::2, 0]  # (K, 3): (r, β, 0)
    sharp = params[:, 0] < 0.2
    assert sharp.any(), params
    assert np.all(table[1::2][sharp] >= 0.0)


def test_dome_table_rows_and_shading_by_lobe_count():
    """A table of K lobes has 1 + 2K rows; the reader's count, and dome_table_shade's split, follow the rows
    (a one-lobe table, as assets wrote before, included); other row counts are no table."""
    assert [dome_table_lobes(r) for r in (1, 2, 3, 4, 5, 13, 17, 18, 19)] == [0, 0, 1, 0, 2, 6, 8, 0, 0]
    for lobes in (1, DOME_TABLE_LOBES):
        table = np.zeros((1 + 2 * lobes, 4, 3))
        table[0] = 0.5
        for k in range(lobes):
            table[1 + 2 * k] = 0.1 * (k + 1)
            table[2 + 2 * k] = (0.2 + 0.1 * k, 0.5, 0.0)
        td, t, r, beta = dome_table_shade(table, np.array([1.0, 0.5]))
        assert td.shape == (2, 3) and t.shape == (lobes, 2, 3) and r.shape == (lobes, 2)
        np.testing.assert_allclose(t[:, 0, 0], 0.1 * (np.arange(lobes) + 1))
        np.testing.assert_allclose(r[:, 1], 0.2 + 0.1 * np.arange(lobes))
        np.testing.assert_allclose(beta, 0.5)
    with pytest.raises(ValueError):
        dome_table_shade(np.zeros((4, 4, 3)), np.array([1.0]))


def _storm_irradiance_factor() -> float:
    """Storm's irradiance of a constant dome of radiance 1: π Σ cos θ sin θ / count over its grid, whose loops step
    θ and φ in float32 (``theta += deltaTheta`` while theta < π/2) and so count one θ step more than 64."""
    def steps(limit, delta):
        x, out = np.float32(0.0), []
        while x < np.float32(limit):
            out.append(float(x))
            x = np.float32(x + np.float32(delta))
        return np.array(out)

    theta = steps(0.5 * 3.1415926536, (0.5 * 3.1415926536) / 64.0)
    return math.pi * float(np.sum(np.cos(theta) * np.sin(theta))) / len(theta)


def test_storm_maps_of_a_constant_dome(gl):
    """Storm's maps of a constant environment L: irradiance ÷ π = L times the sum Storm's grid takes (π Σ cos θ
    sin θ / count, its float loops counting one θ step more than 64: 1.6 % low, as in Storm), every prefiltered
    mip = L, and the
    split-sum table at n · v = 1 and low roughness sums to 1 (A + B, the GGX albedo with F0 = 1)."""
    from usdbrdf.verify.dome_gl import build_dome_maps, map_size, prefilter_levels

    env = Environment.constant((0.5, 1.0, 2.0))
    maps = build_dome_maps(gl, Environment(np.broadcast_to(env.texels[:1, :1], (32, 64, 3)).copy()))
    try:
        assert map_size(64, 32) == (64, 32) and map_size(1024, 512) == (512, 256) and map_size(300, 290) == (152, 152)
        assert prefilter_levels(64, 32) == maps.levels == 6
        irr = np.frombuffer(maps.irradiance.read(), dtype="f2").reshape(-1, 4)[:, :3].astype(np.float64)
        riemann = _storm_irradiance_factor()
        np.testing.assert_allclose(irr, np.broadcast_to(riemann * np.array([0.5, 1.0, 2.0]), irr.shape), rtol=2e-3)
        for m in range(maps.levels):
            pre = np.frombuffer(maps.prefilter.read(level=m), dtype="f2").reshape(-1, 4)[:, :3].astype(np.float64)
            np.testing.assert_allclose(pre, np.broadcast_to([0.5, 1.0, 2.0], pre.shape), rtol=2e-3)
        w, h = maps.brdf.size
        lut = np.frombuffer(maps.brdf.read(), dtype="f2").reshape(h, w, 4).astype(np.float64)
        assert lut[1, -1, 0] + lut[1, -1, 1] == pytest.approx(1.0, abs=0.02)
    finally:
        maps.release()


def test_stage_dome_light_as_storm_reads_it(tmp_path):
    """intensity · 2^exposure · color (normalize ignored), the inverse of the prim's rotation, the texture resolved
    relative to the layer, and a DomeLight without a texture lit as a constant (with a note)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from usdbrdf.verify.scene import _stage_lights

    write_environment(tmp_path / "env.exr", procedural_sky(16, 8))
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.CreateTextureFileAttr("./env.exr")
    dome.CreateIntensityAttr(2.0)
    dome.CreateExposureAttr(1.0)
    dome.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    dome.CreateNormalizeAttr(True)
    dome.AddRotateYOp().Set(90.0)
    bare = UsdLux.DomeLight.Define(stage, "/Bare")
    stage.GetRootLayer().Save()
    notes = []
    lights, read = _stage_lights(stage, UsdGeom.XformCache(), Usd.TimeCode.Default(), notes)
    assert lights == [] and read is not None
    np.testing.assert_allclose(read.radiance, [4.0, 2.0, 1.0])
    # a 90° turn about +Y takes the dome's +Z to world +X: world +X is the dome's +Z
    np.testing.assert_allclose(read.to_dome @ np.array([1.0, 0.0, 0.0]), [0.0, 0.0, 1.0], atol=1e-9)
    assert Path(read.texture).name == "env.exr" and read.environment.shape == (8, 16)
    assert any("/Bare" in n for n in notes)
    assert bare  # a second dome is named, not drawn
    stage2 = Usd.Stage.CreateInMemory()
    UsdLux.DomeLight.Define(stage2, "/Only")
    notes = []
    _, only = _stage_lights(stage2, UsdGeom.XformCache(), Usd.TimeCode.Default(), notes)
    assert only is not None and only.texture is None and "constant" in notes[0]


def _write_lambert_asset(tmp_path, rho):
    import usdbrdf.usd as uu
    from usdbrdf.factor import Factorization, get_layout

    r = 8
    fac = Factorization(get_layout("pgp", r), {"p": np.ones((r, r, 3)), "g": np.ones((r, r, 3))}, rho / math.pi)
    preview = {"diffuseColor": tuple(rho), "specularColor": (0.0, 0.0, 0.0), "useSpecularWorkflow": 1,
               "roughness": 1.0}
    uu.write_material_asset(fac, tmp_path / "lam", "lam", preview=preview)
    return tmp_path / "lam" / "lam.usda"


@pytest.mark.slow
def test_factored_and_fallback_under_a_constant_dome_are_the_albedo(tmp_path, gl):
    """A Lambertian ρ/π under a constant dome L reflects ρ L at every pixel (closed form; × Storm's irradiance sum,
    whose 1.6 % both renderers share), in the factored pass (its dome table) and in the UsdPreviewSurface pass (no
    specular: d (1 − F0) = ρ)."""
    import usdbrdf.usd as uu
    from usdbrdf.verify.passes import PASSES
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.scene import DomeLight, load_scene

    rho = np.array([0.8, 0.5, 0.2])
    layer = _write_lambert_asset(tmp_path, rho)
    env = Environment(np.full((32, 64, 3), 1.5))
    scene = load_scene(layer, dome=DomeLight((1.0, 1.0, 1.0), env, np.eye(3)))
    assert scene.lights == [] and scene.dome is not None
    mpath = scene.materials[0]
    fac = uu.read_material_asset(layer)
    mats = {mpath: MaterialGpu(fac, PreviewGgx.from_inputs({"diffuseColor": tuple(rho), "specularColor": (0, 0, 0),
                                                           "useSpecularWorkflow": 1, "roughness": 1.0}), None,
                               uu.read_dome_table(layer))}
    renderer = Renderer(scene, mats, 64, ctx=gl)
    try:
        gbuf = renderer.gbuffer()
        inner = gbuf.covered & (gbuf.normal[..., 2] > 0.3)  # facing the camera: θ_o below ~72°
        expected = 1.5 * rho * _storm_irradiance_factor()
        assert "factored" in PASSES and "preview" in PASSES
        img = renderer.render("factored")
        np.testing.assert_allclose(np.median(img[inner], axis=0), expected, rtol=0.005)
        assert np.percentile(np.abs(img[inner] / expected - 1.0), 99) < 0.01
        # UsdPreviewSurface adds Storm's split-sum bias B L even with F0 = 0 (F90 = 1 is built into its table)
        img = renderer.render("preview")
        assert np.all(img[inner] >= 0.995 * expected)
        np.testing.assert_allclose(np.median(img[inner], axis=0), expected, rtol=0.05)
    finally:
        renderer.release()


@pytest.mark.slow
@pytest.mark.parametrize("lobes", [1, DOME_TABLE_LOBES])
def test_factored_pass_reads_every_lobe_of_a_signed_table(tmp_path, gl, lobes):
    """Under a constant dome L every prefiltered lookup is L and the irradiance L × Storm's sum, so a hand-made table
    draws (T_d × sum + Σ_k T_k) L wherever it is read, whatever the lobes' (r, β): the shader reads all 1 + 2K rows,
    a lobe's weight may be negative, and the sum is clamped at 0 (a one-lobe table, as older assets carry, too)."""
    import usdbrdf.usd as uu
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.scene import DomeLight, load_scene

    layer = _write_lambert_asset(tmp_path, np.array([0.5, 0.5, 0.5]))
    env = Environment(np.full((32, 64, 3), 1.5))
    scene = load_scene(layer, dome=DomeLight((1.0, 1.0, 1.0), env, np.eye(3)))
    td = np.array([0.30, 0.20, 0.05])
    weights = [np.array([0.40, 0.10, -0.30]), np.array([-0.15, 0.05, 0.02]), np.array([0.05, 0.05, 0.01])][:lobes]
    table = np.zeros((1 + 2 * lobes, 6, 3))
    table[0] = td
    for k, w in enumerate(weights):
        table[1 + 2 * k] = w
        table[2 + 2 * k] = (0.15 + 0.25 * k, [1.0, 0.5, 0.0][k], 0.0)
    mpath = scene.materials[0]
    fac = uu.read_material_asset(layer)
    renderer = Renderer(scene, {mpath: MaterialGpu(fac, PreviewGgx.from_inputs({}), None, table)}, 48, ctx=gl)
    try:
        gbuf = renderer.gbuffer()
        inner = gbuf.covered & (gbuf.normal[..., 2] > 0.3)
        img = renderer.render("factored")
    finally:
        renderer.release()
    expected = np.maximum(1.5 * (td * _storm_irradiance_factor() + np.sum(weights, axis=0)), 0.0)
    np.testing.assert_allclose(np.median(img[inner], axis=0), expected, rtol=0.005, atol=1e-4)
    assert np.percentile(np.abs(img[inner] - expected), 99) < 0.01 * expected.max()


def _verify_dome(asset, out, size=128, rounds=32, storm=False):
    from usdbrdf.verify import verify
    from usdbrdf.verify.scene import dome_from_file

    return verify(asset, out_dir=out, size=size, frames=0, dome=dome_from_file(SKY), dome_rounds=rounds,
                  storm=storm)


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """The four RGL materials converted with defaults (once for the module)."""
    from usdbrdf.convert import convert_measurement

    if not RGL_FILES:
        pytest.skip("no RGL data")
    root = tmp_path_factory.mktemp("rgl")
    out = {}
    for path in RGL_FILES:
        report = convert_measurement(path, root / path.stem)
        out[path.stem] = Path(report.asset["asset"])
    return out


@pytest.mark.slow
def test_factored_under_the_sky_beats_its_fallback_on_every_rgl_material(converted, tmp_path):
    """Lit only by the bundled sky dome, the factored look is closer to the measurement than UsdPreviewSurface on
    each of the four real materials, never black, and the reference's noise is below both errors; the glossy and
    colour-shifting paints within bounds that the six-lobe dome table meets (measured here 0.060 / 0.140 / 0.143 /
    0.167) and the earlier one-lobe table did not (vch_golden_yellow 0.181, cc_ibiza_sunset 0.212)."""
    bounds = {"paper_white_rgb": 0.07, "acrylic_felt_green_rgb": 0.155, "vch_golden_yellow_rgb": 0.16,
              "cc_ibiza_sunset_rgb": 0.19}
    for name, asset in converted.items():
        report = _verify_dome(asset, tmp_path / name)
        d = report.dome
        assert d is not None and d["reference"]["samples_per_pixel"] == 96
        assert report.flip_factored < report.flip_fallback, name
        assert report.flip_factored <= bounds[name], (name, report.flip_factored)
        assert d["flip_factored"] == pytest.approx(report.flip_factored)  # the dome alone lights the stage
        assert d["reference"]["noise_flip"] < report.flip_factored, name
        img = np.asarray(__import__("usdbrdf.verify.report", fromlist=["read_exr"]).read_exr(
            tmp_path / name / "factored.exr"))
        assert img.mean() > 0.05  # not black
        data = json.loads((tmp_path / name / "report.json").read_text())
        assert data["dome"]["texture"].endswith("sky_sun.exr") and "flip_factored" in data


@pytest.mark.slow
def test_storm_shades_the_factored_node_under_the_dome_as_the_verifier_does(converted, tmp_path):
    """verify --storm with the sky: Storm's own maps and the asset's dome table give the moderngl image (FLIP
    ≤ 0.03), for the factored node and for UsdPreviewSurface; the factored node is not black in Storm."""
    from usdbrdf.errors import InputError
    from usdbrdf.verify.storm import storm_python

    try:
        storm_python()
    except InputError as exc:
        pytest.skip(str(exc))
    report = _verify_dome(converted["paper_white_rgb"], tmp_path / "pw", size=128, rounds=16, storm=True)
    st = report.storm
    assert st is not None
    assert st.flip_factored_vs_moderngl <= 0.03
    assert st.flip_fallback_vs_moderngl <= 0.03
    assert st.flip_factored < st.flip_fallback


@pytest.mark.slow
def test_the_dome_reference_agrees_with_mitsuba_rendering_the_file(tmp_path, gl):
    """Issue bound: the verifier's dome reference of white paper against an independent renderer's image of the same
    file under the same sky, Mitsuba 3's ``measured`` BSDF and ``envmap`` emitter, on the same triangles and camera:
    HDR-FLIP <= 0.03 at 128² (measured 0.027, Mitsuba 3.9.1; each renderer's own noise 0.005-0.01 here). Read with
    the light on the file's incidence grid instead (RglBrdf.eval rather than .viewed), the same pair differs by
    0.068 on the measurement's non-reciprocity, so the test also holds the convention."""
    pytest.importorskip("mitsuba")
    import usdbrdf.usd as uu
    from conftest import SHARED_DATA
    from usdbrdf.formats import read_measurement
    from usdbrdf.verify import compare
    from usdbrdf.verify.dome_reference import shade_dome
    from usdbrdf.verify.independent import render_mitsuba, write_obj
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.report import exposure_for
    from usdbrdf.verify.scene import dome_from_file, load_scene

    paper = SHARED_DATA / "rgl" / "paper_white_rgb.bsdf"
    if not paper.is_file():
        pytest.skip(f"no {paper}")
    size = 128
    layer = _write_lambert_asset(tmp_path, np.array([0.8, 0.8, 0.8]))  # only its sphere and camera are used
    dome = dome_from_file(SKY)
    scene = load_scene(layer, dome=dome)
    fac = uu.read_material_asset(layer)
    preview = PreviewGgx.from_inputs({"diffuseColor": (0.8, 0.8, 0.8), "roughness": 1.0})
    renderer = Renderer(scene, {scene.materials[0]: MaterialGpu(fac, preview, None, uu.read_dome_table(layer))},
                        size, ctx=gl)
    try:
        gbuf = renderer.gbuffer()
    finally:
        renderer.release()
    mask = gbuf.covered
    brdf = read_measurement(paper)
    ours = np.zeros((size, size, 3))
    ours[mask] = shade_dome(brdf.evaluate, gbuf, mask, dome, scene.camera.eye, 0.3, 256, 1).radiance
    theirs = render_mitsuba(paper, write_obj(scene.meshes[0], tmp_path / "ball.obj"), scene.camera, size, 256, SKY)
    both = mask & (theirs.sum(-1) > 0)
    exposure = exposure_for(ours, both)
    _, agreement = compare.flip(ours, theirs, both, "HDR", exposure)
    assert agreement <= 0.03, agreement
    ratio = theirs[both].mean(axis=0) / ours[both].mean(axis=0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.01)
