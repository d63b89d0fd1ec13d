"""The moderngl verifier end to end: assets from analytic measurements, closed-form pixels, scenes, exit codes."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

import usdbrdf.usd  # noqa: F401  (registers the plugin before any schema use)
from usdbrdf.errors import InputError

SIZE = 128
TABLE = (16, 16, 32)


@pytest.fixture(scope="module")
def gl_ok(gl):
    """A headless OpenGL context can be made here (else skip); the verifier makes its own."""


def _write_npz(path, wi, wo, f):
    np.savez(path, wi=wi, wo=wo, f=f)
    return path


def _convert(src, out):
    from usdbrdf.convert import convert_measurement

    report = convert_measurement(src, out, resolution=32, refine=False)
    return out / report.asset["layer"]


@pytest.fixture(scope="module")
def ggx_asset(tmp_path_factory, gl_ok):
    """GGX α = 0.3 as 60k scattered samples (no evaluator: the reference interpolates them), converted."""
    from usdbrdf.analytic import as_measurement, make_model, sample_pairs
    from usdbrdf.formats import write_measurement

    d = tmp_path_factory.mktemp("ggx")
    wi, wo = sample_pairs(60_000, "uniform", seed=1)
    write_measurement(as_measurement(make_model("ggx", alpha=0.3), wi, wo, source_name="ggx"), d / "ggx.npz")
    return _convert(d / "ggx.npz", d / "asset")


@pytest.fixture(scope="module")
def lambert_asset(tmp_path_factory, gl_ok):
    """A grey-green Lambertian (albedo (0.6, 0.5, 0.4)) as scattered samples, converted."""
    from usdbrdf.geometry import uniform_hemisphere

    d = tmp_path_factory.mktemp("lambert")
    n = 20_000
    wi, wo = uniform_hemisphere(n, 3), uniform_hemisphere(n, 4)
    f = np.tile(np.array([0.6, 0.5, 0.4]) / math.pi, (n, 1))
    return _convert(_write_npz(d / "lambert.npz", wi, wo, f), d / "asset")


@pytest.fixture(scope="module")
def ggx_report(ggx_asset, tmp_path_factory):
    from usdbrdf.verify import verify

    out = tmp_path_factory.mktemp("ggx_out")
    return verify(ggx_asset, out, size=SIZE, frames=2, table_shape=TABLE), out


@pytest.mark.slow
def test_ggx_asset_end_to_end(ggx_report, ggx_asset):
    report, out = ggx_report
    assert report.default_scene and report.passed
    (m,) = report.materials
    assert m.factored and m.pixels > 0.3 * SIZE * SIZE
    # the GPU draws exactly what Factorization.evaluate computes from the same G-buffer
    assert report.gpu_cpu_max_rel_diff <= 1e-3
    assert report.fallback_gpu_cpu_max_rel_diff <= 1e-3  # the GLSL fallback restates usdbrdf.preview_surface
    # the node's generic GLSL (uniform loops) computes the image of the specialised shader the asset ships
    assert report.generic_max_rel_diff <= 1e-5
    # a 32² pqp fit of a GGX lobe: visibly close to the measurement, and no worse than a coarse table
    assert report.flip_factored < 0.2
    assert report.psnr_factored > 25.0
    # the fitted UsdPreviewSurface of a GGX measurement, as Storm shades it (usdbrdf.preview_surface: its
    # separable G, diffuse × (1 − F) and 0.001 in D differ from height-correlated GGX; 0.22 measured)
    assert report.flip_fallback < 0.3
    # the factors are smaller than a coarse table; a residual table fitted to the scattered samples, where auto
    # kept one, adds its fixed size
    import usdbrdf.usd as uu
    from usdbrdf.factor.layouts import base_layout
    from usdbrdf.factor.model import layout_texture_bytes

    fac = uu.read_material_asset(ggx_asset)
    factors = layout_texture_bytes(base_layout(fac.layout), fac.num_channels, "float")
    assert 0 < factors < report.tabulated_bytes
    assert report.texture_bytes == fac.texture_bytes("float") >= factors
    assert report.tabulated_bytes == 16 * 16 * 32 * 3 * 4
    t = report.timing
    assert t["factored_ms"] > 0 and t["fallback_ms"] > 0 and t["tabulated_ms"] > 0 and "factored_unrolled_ms" not in t
    assert m.source["sha256"] and "IDW" in m.source["evaluator"]


@pytest.mark.slow
def test_outputs_written(ggx_report):
    import OpenImageIO as oiio

    report, out = ggx_report
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["flip_factored"] == pytest.approx(report.flip_factored)
    for name in ("reference", "factored", "fallback", "tabulated"):
        assert (out / f"{name}.png").stat().st_size > 0
        buf = oiio.ImageBuf(str(out / f"{name}.exr"))
        assert (buf.spec().width, buf.spec().height, buf.spec().nchannels) == (SIZE, SIZE, 3)
    for name in ("flip_factored", "flip_fallback", "flip_tabulated", "contact_sheet"):
        assert (out / f"{name}.png").stat().st_size > 0
    # the sphere's lit top is at the top of the image (rows are written top first)
    ref = oiio.ImageBuf(str(out / "reference.exr")).get_pixels(oiio.FLOAT)
    assert ref[SIZE // 8:SIZE // 4].mean() > ref[-SIZE // 4:-SIZE // 8].mean()


#: report.json's keys as the README's command reference documents them (typed reports keep the JSON).
REPORT_KEYS = {"scene", "default_scene", "size", "image_size", "flip_mode", "max_flip", "passed", "flip_factored",
               "flip_fallback", "flip_tabulated", "psnr_factored", "psnr_fallback", "psnr_tabulated",
               "flip_openpbr", "psnr_openpbr", "gpu_cpu_max_rel_diff", "fallback_gpu_cpu_max_rel_diff", "gpu_cpu_rel_floor", "generic_max_rel_diff",
               "texture_bytes", "tabulated_bytes", "timing", "materials", "lights", "camera", "triangles",
               "coverage", "notes", "exposure", "outputs", "seconds"}
MATERIAL_KEYS = {"path", "factored", "preview", "layout", "resolution", "texture_bytes", "texture_bytes_half",
                 "source", "table", "pixels", "flip_factored", "psnr_factored", "flip_fallback", "psnr_fallback",
                 "flip_tabulated", "psnr_tabulated", "gpu_cpu_max_rel_diff", "fallback_gpu_cpu_max_rel_diff",
                 "generic_max_rel_diff", "passed", "openpbr", "flip_openpbr", "psnr_openpbr",
                 "openpbr_gpu_cpu_max_rel_diff"}


@pytest.mark.slow
def test_report_json_keeps_its_keys(ggx_report):
    report, out = ggx_report
    on_disk = json.loads((out / "report.json").read_text())
    assert set(on_disk) == REPORT_KEYS  # no storm keys without --storm
    (m,) = on_disk["materials"]
    assert set(m) == MATERIAL_KEYS
    assert m["flip_factored"] == pytest.approx(report.materials[0].flip["factored"])
    assert on_disk["passed"] is True and on_disk["outputs"]["report"] == "report.json"


@pytest.mark.slow
def test_lambert_centre_pixel_has_the_closed_form(lambert_asset, tmp_path):
    """Unit sphere, camera on +Z, one point light: the centre pixel sees n = +Z, L = ρ/π · cos · I/r²."""
    import OpenImageIO as oiio

    from usdbrdf.verify import Light, verify

    light = Light(intensity=(20.0, 20.0, 20.0), position=(1.0, 2.0, 3.0))
    size = 129  # odd: the centre pixel lies on the optical axis, at the mesh vertex (0, 0, 1)
    report = verify(lambert_asset, tmp_path, size=size, lights=[light], frames=0, table_shape=None)
    p = np.array([0.0, 0.0, 1.0])
    d = np.array(light.position) - p
    r2 = d @ d
    expected = np.array([0.6, 0.5, 0.4]) / math.pi * (d[2] / math.sqrt(r2)) * 20.0 / r2
    c = size // 2
    images = {k: oiio.ImageBuf(str(tmp_path / f"{k}.exr")).get_pixels(oiio.FLOAT)[c, c] for k in ("reference", "factored", "fallback")}
    np.testing.assert_allclose(images["reference"], expected, rtol=1e-4)
    np.testing.assert_allclose(images["factored"], expected, rtol=5e-3)
    assert report.gpu_cpu_max_rel_diff <= 1e-3
    assert "tabulated" not in report.outputs and report.timing["frames"] == 0


def test_scene_with_meshes_lights_camera_and_bindings(ggx_asset, tmp_path):
    """A scene that references the asset: a transformed Mesh (direct binding) and a Sphere (collection binding)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    from usdbrdf.verify import load_scene, verify

    path = tmp_path / "scene.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    asset = stage.DefinePrim("/World/Asset")
    asset.GetReferences().AddReference(str(ggx_asset))
    mat = UsdShade.Material.Get(stage, "/World/Asset/Looks/ggx")
    assert mat
    plane = UsdGeom.Mesh.Define(stage, "/World/Plane")
    plane.CreatePointsAttr([(-2, 0, -2), (2, 0, -2), (2, 0, 2), (-2, 0, 2)])
    plane.CreateFaceVertexCountsAttr([4])
    plane.CreateFaceVertexIndicesAttr([0, 3, 2, 1])  # counter-clockwise seen from +Y
    UsdGeom.XformCommonAPI(plane).SetTranslate(Gf.Vec3d(0, -1, 0))
    UsdShade.MaterialBindingAPI.Apply(plane.GetPrim()).Bind(mat)
    wall = UsdGeom.Mesh.Define(stage, "/World/Wall")  # unbound: drawn with UsdPreviewSurface defaults
    wall.CreatePointsAttr([(-4, -1, -3), (4, -1, -3), (4, 4, -3), (-4, 4, -3)])
    wall.CreateFaceVertexCountsAttr([4])
    wall.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(0.8)
    UsdGeom.XformCommonAPI(ball).SetTranslate(Gf.Vec3d(0.5, 0.0, 0.0))
    binding = UsdShade.MaterialBindingAPI.Apply(world.GetPrim())
    coll = Usd.CollectionAPI.Apply(world.GetPrim(), "balls")
    coll.CreateIncludesRel().AddTarget(ball.GetPath())
    binding.Bind(coll, mat, "balls")
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    UsdGeom.XformCommonAPI(cam).SetTranslate(Gf.Vec3d(0, 1.5, 7))
    UsdGeom.XformCommonAPI(cam).SetRotate(Gf.Vec3f(-12, 0, 0))
    key = UsdLux.SphereLight.Define(stage, "/World/Key")
    key.CreateIntensityAttr(10.0)
    key.CreateExposureAttr(1.0)
    key.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    key.CreateNormalizeAttr(True)  # I = intensity · 2^exposure · color
    UsdGeom.XformCommonAPI(key).SetTranslate(Gf.Vec3d(2, 3, 3))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(0.5)
    UsdGeom.XformCommonAPI(sun).SetRotate(Gf.Vec3f(-90, 0, 0))  # −Z turned to −Y: light falls straight down
    stage.GetRootLayer().Save()

    scene = load_scene(path)
    assert not scene.default and scene.camera.name == "/World/Cam"
    assert [m.material for m in scene.meshes] == ["/World/Asset/Looks/ggx", None, "/World/Asset/Looks/ggx"]
    assert scene.meshes[0].triangle_count == 2
    np.testing.assert_allclose(scene.meshes[0].positions[:, 1], -1.0)
    np.testing.assert_allclose(scene.meshes[0].normals, np.tile([0.0, 1.0, 0.0], (6, 1)), atol=1e-12)
    ball_pts = scene.meshes[2].positions
    np.testing.assert_allclose(np.linalg.norm(ball_pts - [0.5, 0, 0], axis=1), 0.8, rtol=1e-12)
    t = scene.meshes[2].tangents
    assert np.allclose(np.einsum("ij,ij->i", t, scene.meshes[2].normals), 0.0, atol=1e-12)
    point = next(l for l in scene.lights if l.is_point)
    np.testing.assert_allclose(point.intensity, [20.0, 10.0, 5.0])
    np.testing.assert_allclose(point.position, [2, 3, 3])
    distant = next(l for l in scene.lights if not l.is_point)
    np.testing.assert_allclose(distant.direction, [0, -1, 0], atol=1e-9)
    # not normalized: E = intensity × the solid angle of the sun's disc (UsdLux's default angle 0.53°)
    np.testing.assert_allclose(distant.intensity, 0.5 * 2 * math.pi * (1 - math.cos(math.radians(0.53) / 2)), rtol=1e-6)

    report = verify(path, None, size=96, frames=0, table_shape=None)
    m, unbound = report.materials
    assert m.factored and m.pixels > 1000
    assert not unbound.factored and unbound.pixels > 1000
    assert report.gpu_cpu_max_rel_diff <= 1e-3
    assert report.flip_factored < 0.3


def test_changed_measurement_is_refused(ggx_asset, tmp_path):
    from pxr import Usd

    from usdbrdf.verify import verify

    copy = tmp_path / "asset"
    shutil.copytree(ggx_asset.parent, copy)
    fake = tmp_path / "other.npz"
    from usdbrdf.geometry import uniform_hemisphere

    _write_npz(fake, uniform_hemisphere(100, 1), uniform_hemisphere(100, 2), np.full((100, 3), 0.1))
    with pytest.raises(InputError, match="sha256"):
        verify(copy / ggx_asset.name, None, size=32, frames=0, table_shape=None, source=fake)
    stage = Usd.Stage.Open(str(copy / ggx_asset.name))
    prim = next(p for p in stage.Traverse() if p.GetAttribute("usdbrdf:source:path"))
    prim.GetAttribute("usdbrdf:source:path").Set(str(tmp_path / "missing.npz"))
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="not found"):
        verify(copy / ggx_asset.name, None, size=32, frames=0, table_shape=None)


def test_parse_lights():
    from usdbrdf.verify import parse_lights

    assert parse_lights("stage") is None
    assert len(parse_lights("default")) == 3
    lights = parse_lights("1,2,3,10; distant:0,-2,0,1,2,3")
    assert lights[0].position == (1.0, 2.0, 3.0) and lights[0].intensity == (10.0,) * 3
    assert lights[1].direction == (0.0, -1.0, 0.0) and lights[1].intensity == (1.0, 2.0, 3.0)
    for bad in ("1,2", "a,b,c,d", "1,2,3,-1", "distant:0,0,0,1"):
        with pytest.raises(InputError):
            parse_lights(bad)


def test_exit_codes(ggx_asset, tmp_path, run_cli):
    common = ["--size", "32", "--frames", "0", "--table", "none"]
    code, _, err = run_cli("verify", ggx_asset, *common, "--max-flip", "1.0", "--flip-mode", "ldr", "-o", tmp_path / "a")
    assert code == 0, err
    assert json.loads((tmp_path / "a" / "report.json").read_text())["flip_mode"] == "LDR"
    code, _, err = run_cli("verify", ggx_asset, *common, "--flip-mode", "xyz")
    assert code == 2
    code, out, err = run_cli("verify", ggx_asset, *common, "--max-flip", "0.0", "--json")
    assert code == 1
    assert json.loads(out)["passed"] is False
    code, _, err = run_cli("verify", tmp_path / "missing.usda", *common)
    assert code == 2 and "no such file" in err and "Traceback" not in err
    garbage = tmp_path / "garbage.usda"
    garbage.write_bytes(b"\x00not usd at all\xff" * 10)
    code, _, err = run_cli("verify", garbage, *common)
    assert code == 2 and "Traceback" not in err
    code, _, err = run_cli("verify", ggx_asset, *common, "--lights", "1,2")
    assert code == 2


def test_storm_stage_reads_back_as_the_verifiers_scene(ggx_asset, tmp_path):
    """What --storm hands Storm: the verifier's own triangles, camera and lights, as a stage that the verifier
    reads back to the same scene (lights by the UsdLux interpretation Storm shares, tests/test_storm.py)."""
    from usdbrdf.verify.scene import Light, load_scene
    from usdbrdf.verify.storm import write_storm_stage

    lights = [Light(intensity=(20.0, 10.0, 5.0), position=(2.0, 3.0, 3.0)),
              Light(intensity=(0.5, 0.5, 0.5), direction=(0.3, -0.9, -0.2))]
    for neither_or_both in ({}, {"position": (0.0, 0.0, 1.0), "direction": (0.0, 0.0, -1.0)}):
        with pytest.raises(InputError, match="key: give a position .* or a direction .*, exactly one"):
            Light(intensity=(1.0, 1.0, 1.0), name="key", **neither_or_both)
    scene = load_scene(ggx_asset, lights=lights)
    back = load_scene(write_storm_stage(scene, tmp_path / "storm" / "scene.usda"))
    assert not back.default and len(back.meshes) == 1
    np.testing.assert_allclose(back.meshes[0].positions, scene.meshes[0].positions, atol=1e-6)
    np.testing.assert_allclose(back.meshes[0].normals, scene.meshes[0].normals, atol=1e-6)
    assert back.stage.GetPrimAtPath(back.meshes[0].material).HasAPI(usdbrdf.usd.SCHEMA_NAME)
    np.testing.assert_allclose(back.camera.view, scene.camera.view, atol=1e-9)
    np.testing.assert_allclose(back.camera.projection, scene.camera.projection, rtol=1e-5, atol=1e-9)
    point, distant = sorted(back.lights, key=lambda l: not l.is_point)
    np.testing.assert_allclose(point.intensity, lights[0].intensity, rtol=1e-6)
    np.testing.assert_allclose(point.position, lights[0].position, atol=1e-9)
    np.testing.assert_allclose(distant.intensity, lights[1].intensity, rtol=1e-6)
    d = np.asarray(lights[1].direction) / np.linalg.norm(lights[1].direction)
    np.testing.assert_allclose(distant.direction, d, atol=1e-9)


def test_storm_without_its_environment_is_one_line_and_writes_nothing(ggx_asset, tmp_path, run_cli, monkeypatch):
    monkeypatch.setenv("USDBRDF_STORM_PYTHON", str(tmp_path / "no-such-python"))
    out = tmp_path / "v"
    code, _, err = run_cli("verify", ggx_asset, "--size", "32", "--frames", "0", "--storm", "-o", out)
    assert code == 2 and "USDBRDF_STORM_PYTHON" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    monkeypatch.delenv("USDBRDF_STORM_PYTHON")
    code, _, err = run_cli("verify", ggx_asset, "--size", "32", "--frames", "0", "--storm")
    assert code == 2 and "--out" in err and "Traceback" not in err


def test_no_opengl_context_is_a_clear_input_error(monkeypatch):
    import moderngl

    from usdbrdf.verify import gl

    def fail(*args, **kwargs):
        raise RuntimeError("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(InputError, match="no OpenGL 3.3 context.*libegl1"):
        gl.create_context()


def test_mesh_tangents_follow_the_uv_parameterisation(tmp_path):
    """A quad in the XZ plane whose u runs along −Z: the generated tangent is dP/du = −Z, orthogonal to n = +Y."""
    from pxr import Sdf, Usd, UsdGeom

    from usdbrdf.verify import load_scene

    path = tmp_path / "quad.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Quad")
    mesh.CreatePointsAttr([(0, 0, 0), (0, 0, -1), (1, 0, -1), (1, 0, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])  # u along −Z, v along +X
    stage.GetRootLayer().Save()
    (quad,) = load_scene(path).meshes
    np.testing.assert_allclose(quad.normals, np.tile([0.0, 1.0, 0.0], (6, 1)), atol=1e-12)
    np.testing.assert_allclose(quad.tangents, np.tile([0.0, 0.0, -1.0], (6, 1)), atol=1e-12)


@pytest.mark.parametrize("kind, attrs, area", [
    ("Cube", {"size": 2.0}, 24.0),
    ("Plane", {"width": 2.0, "length": 3.0}, 6.0),
    ("Cylinder", {"radius": 1.0, "height": 2.0}, 6.0 * math.pi),                    # 2πrh + 2πr²
    ("Cone", {"radius": 1.0, "height": 2.0}, math.pi * (1.0 + math.sqrt(5.0))),   # πr√(r²+h²) + πr²
    ("Capsule", {"radius": 0.5, "height": 1.0}, 2.0 * math.pi),                   # 2πrh + 4πr²
])
def test_gprims_are_drawn_with_their_closed_form_area_and_outward_normals(kind, attrs, area):
    from pxr import Sdf, Usd, UsdGeom

    from usdbrdf.verify.scene import gprim_triangles

    stage = Usd.Stage.CreateInMemory()
    prim = getattr(UsdGeom, kind).Define(stage, "/G").GetPrim()
    for name, value in attrs.items():
        prim.GetAttribute(name).Set(value)
    p, n, t = gprim_triangles(prim, Usd.TimeCode.Default())
    tri = p.reshape(-1, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert 0.5 * np.linalg.norm(cross, axis=1).sum() == pytest.approx(area, rel=2e-3)  # 96-gon: 1 − 7e-4
    # counter-clockwise seen from outside: each triangle's geometric normal agrees with its vertex normals
    assert np.all(np.einsum("ij,ij->i", cross, n.reshape(-1, 3, 3).mean(axis=1)) > 0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    assert np.allclose(np.einsum("ij,ij->i", n, t), 0.0, atol=1e-9)  # tangents lie in the surface
    if kind in ("Cylinder", "Capsule"):  # an axis turns the shape: the height runs along it
        prim.GetAttribute("axis").Set("X")
        px, _, _ = gprim_triangles(prim, Usd.TimeCode.Default())
        assert np.ptp(px[:, 0]) == pytest.approx(np.ptp(p[:, 2])) and np.ptp(px[:, 1]) == pytest.approx(np.ptp(p[:, 0]))


def test_example_scene_draws_its_ground():
    from pathlib import Path

    from usdbrdf.verify.scene import load_scene

    scene = load_scene(Path(__file__).resolve().parents[1] / "examples" / "scene" / "scene.usda")
    assert not any("not drawn" in note and "Ground" in note for note in scene.notes), scene.notes
    assert any(m.name.endswith("Ground") for m in scene.meshes)


def test_a_pass_that_cannot_draw_a_material_draws_it_with_its_fallback(tmp_path, gl_ok):
    """A plain material (no factorization, no table): the factored, generic and tabulated passes draw it as
    the preview pass does, pixel for pixel; the registry refuses an unknown fallback and a second name."""
    from pxr import Usd, UsdShade

    from usdbrdf.verify.passes import PASSES, RenderPass, register_pass
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.scene import default_scene

    stage = Usd.Stage.CreateInMemory()
    UsdShade.Material.Define(stage, "/m")
    scene = default_scene(stage, tmp_path / "m.usda", "/m")
    plain = MaterialGpu(None, PreviewGgx.from_inputs({"diffuseColor": (0.5, 0.3, 0.2), "roughness": 0.4}), None)
    renderer = Renderer(scene, {p: plain for p in scene.materials}, 64)
    try:
        # factored is compiled per material (its layout's code), so a plain material has none; a pass that draws
        # no material of the scene itself (generic, tabulated, openpbr) is not compiled at all
        assert {key[0] for key in renderer.programs} == {"gbuffer", "preview"}
        preview = renderer.render("preview")
        assert preview.max() > 0.01  # the sphere is lit
        for name in ("factored", "generic", "tabulated"):
            assert np.array_equal(renderer.render(name), preview)
    finally:
        renderer.release()
        renderer.ctx.release()
    assert PASSES["factored"].per_material and PASSES["preview"].applies([plain])
    assert not PASSES["factored"].applies([plain]) and not PASSES["tabulated"].applies([plain])
    with pytest.raises(ValueError, match="unknown fallback"):
        register_pass(RenderPass("x", compile=None, can_draw=None, bind=None, fallback="nope", image=None))
    with pytest.raises(ValueError, match="already registered"):
        register_pass(PASSES["preview"])


@pytest.mark.slow
def test_light_counts_time_every_pass_and_leave_the_images_alone(ggx_asset, tmp_path):
    from usdbrdf.verify import verify

    plain = verify(ggx_asset, tmp_path / "a", size=32, frames=1, table_shape=None)
    timed = verify(ggx_asset, tmp_path / "b", size=32, frames=1, table_shape=None, light_counts=(1, 4))
    assert "by_lights" not in plain.timing
    rows = timed.timing["by_lights"]
    assert list(rows) == ["1", "4"]
    for row in rows.values():
        assert set(row) == {"factored_ms", "fallback_ms", "openpbr_ms", "tabulated_ms"}
        assert row["tabulated_ms"] is None and all(row[k] > 0 for k in ("factored_ms", "fallback_ms", "openpbr_ms"))
    assert timed.flip_factored == plain.flip_factored  # drawn with the scene's own lights
    with pytest.raises(InputError, match="light counts"):
        verify(ggx_asset, None, size=32, frames=1, table_shape=None, light_counts=(17,))


def test_a_stage_camera_keeps_its_aperture_aspect(tmp_path):
    """The verifier's image has the camera's aspect (not a forced square), and its projection does not
    stretch: a cube facing the camera on the view axis covers as many pixels across as up."""
    from pxr import Gf, Usd, UsdGeom

    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.scene import load_scene

    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    UsdGeom.Cube.Define(stage, "/World/Ball")
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 20.0))  # the ball spans 5.7° of the 13.7° vertical view
    cam.CreateHorizontalApertureAttr(24.0)
    cam.CreateVerticalApertureAttr(12.0)
    stage.GetRootLayer().Save()
    scene = load_scene(tmp_path / "s.usda")
    assert scene.camera.aspect == pytest.approx(2.0) and scene.camera.image_size(101) == (101, 50)
    renderer = Renderer(scene, {m.material: MaterialGpu(None, PreviewGgx.from_inputs({}), None)
                                for m in scene.meshes}, 160)
    try:
        covered = renderer.gbuffer().covered
    finally:
        renderer.release()
        renderer.ctx.release()
    assert covered.shape == (80, 160)
    cols, rows = np.flatnonzero(covered.any(axis=0)), np.flatnonzero(covered.any(axis=1))
    width, height = cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1
    assert abs(width - height) <= 1 and 10 < height < 80


# --- the scene as the studio wrote it: subsets, instance proxies, point instancers ------------------------------


def _scene_text(body: str) -> str:
    return ('#usda 1.0\n(\n    defaultPrim = "World"\n    upAxis = "Y"\n)\n'
            'def Xform "World" {\n'
            '  def Material "A" {}\n  def Material "B" {}\n' + body + '\n}\n')


_QUAD_PAIR = '''
  def Mesh "Lid" (prepend apiSchemas = ["MaterialBindingAPI"]) {
    int[] faceVertexCounts = [4, 4]
    int[] faceVertexIndices = [0, 1, 2, 3, 4, 5, 6, 7]
    point3f[] points = [(0,0,0), (1,0,0), (1,1,0), (0,1,0), (2,0,0), (3,0,0), (3,1,0), (2,1,0)]
    rel material:binding = </World/A>
    def GeomSubset "top" (prepend apiSchemas = ["MaterialBindingAPI"]) {
      uniform token elementType = "face"
      uniform token familyName = "materialBind"
      int[] indices = [1]
      rel material:binding = </World/B>
    }
  }
'''


def test_a_materialbind_subset_draws_its_faces_in_its_own_material(tmp_path):
    """The teapot's lid: its GeomSubset's material was missing from the report, the lid drawn in the body's."""
    from usdbrdf.verify.scene import load_scene

    (tmp_path / "s.usda").write_text(_scene_text(_QUAD_PAIR), encoding="utf-8")
    scene = load_scene(tmp_path / "s.usda")
    by_material = {m.material: m for m in scene.meshes}
    assert set(by_material) == {"/World/A", "/World/B"}
    assert by_material["/World/A"].triangle_count == 2 and by_material["/World/B"].triangle_count == 2
    assert by_material["/World/A"].positions[:, 0].max() <= 1.0  # face 0 spans x in [0, 1]
    assert by_material["/World/B"].positions[:, 0].min() >= 2.0  # face 1, the subset's, spans x in [2, 3]


def test_instance_proxies_and_point_instancers_are_drawn_where_storm_draws_them(tmp_path):
    """Two instanceable bishops were absent, and each pawn instancer drawn once at its prototype's own place."""
    from usdbrdf.verify.scene import load_scene

    (tmp_path / "proto.usda").write_text('#usda 1.0\n(\n    defaultPrim = "P"\n)\n'
                                         'def Xform "P" {\n def Sphere "Ball" {\n  double radius = 0.5\n }\n}\n',
                                         encoding="utf-8")
    body = '''
  def Xform "Bishop1" (
    prepend references = @./proto.usda@
    instanceable = true
    prepend apiSchemas = ["MaterialBindingAPI"]
  ) {
    double3 xformOp:translate = (0, 0, -5)
    uniform token[] xformOpOrder = ["xformOp:translate"]
    rel material:binding = </World/A>
  }
  def Xform "Bishop2" (
    prepend references = @./proto.usda@
    instanceable = true
    prepend apiSchemas = ["MaterialBindingAPI"]
  ) {
    double3 xformOp:translate = (0, 0, 5)
    uniform token[] xformOpOrder = ["xformOp:translate"]
    rel material:binding = </World/A>
  }
  def PointInstancer "Pawns" (prepend apiSchemas = ["MaterialBindingAPI"]) {
    point3f[] positions = [(-2, 0, 0), (2, 0, 0), (4, 0, 0)]
    int[] protoIndices = [0, 0, 0]
    rel prototypes = </World/Pawns/Protos/Pawn>
    rel material:binding = </World/B>
    def Scope "Protos" {
      def Sphere "Pawn" {
        double radius = 0.25
      }
    }
  }
'''
    (tmp_path / "s.usda").write_text(_scene_text(body), encoding="utf-8")
    scene = load_scene(tmp_path / "s.usda")
    centres = sorted((round(float(c), 3) for m in scene.meshes for c in [m.positions.mean(axis=0)[0]]))
    bishops = [m for m in scene.meshes if m.material == "/World/A"]
    pawns = [m for m in scene.meshes if m.material == "/World/B"]
    assert len(bishops) == 2 and sorted(round(float(m.positions.mean(axis=0)[2]), 3) for m in bishops) == [-5.0, 5.0]
    assert len(pawns) == 3 and sorted(round(float(m.positions.mean(axis=0)[0]), 3) for m in pawns) == [-2.0, 2.0, 4.0]
    for m in pawns:  # the prototype's radius (every vertex of its cage on the sphere), at each instance's place
        centre = np.array([m.positions[:, 0].min() + m.positions[:, 0].max(), 0.0, 0.0]) / 2.0
        np.testing.assert_allclose(np.linalg.norm(m.positions - centre, axis=1), 0.25, atol=1e-6)
    assert len(centres) == 5


def test_a_full_purpose_binding_is_said_not_silently_skipped(tmp_path):
    """material:binding:full was converted and never verified, with notes: [] in every report."""
    from usdbrdf.verify.scene import load_scene

    body = '''
  def Sphere "Ball" (prepend apiSchemas = ["MaterialBindingAPI"]) {
    rel material:binding = </World/A>
    rel material:binding:full = </World/B>
  }
'''
    (tmp_path / "s.usda").write_text(_scene_text(body), encoding="utf-8")
    scene = load_scene(tmp_path / "s.usda")
    assert [m.material for m in scene.meshes] == ["/World/A"]
    assert any("bound for purpose full to /World/B" in n and "/World/A" in n for n in scene.notes)


def test_a_registered_pass_reaches_images_timings_and_the_report_without_touching_run(ggx_asset, tmp_path):
    """A new pass is one register_pass: a throwaway pass drawing the UsdPreviewSurface program on factored
    materials appears as an image, a FLIP map, a timing and report keys named after it — and, being the
    fallback's program, scores exactly what the fallback scores."""
    from usdbrdf.verify import gl as vgl
    from usdbrdf.verify import verify
    from usdbrdf.verify.passes import PASSES, RenderPass, register_pass, unregister_pass

    preview = PASSES["preview"]
    register_pass(RenderPass("throwaway", compile=lambda ctx, mat: vgl.program(ctx, "preview"),
                             can_draw=lambda mat: mat is not None and mat.factorization is not None,
                             bind=preview.bind, fallback="preview", image="throwaway", label="throwaway pass"))
    try:
        report = verify(ggx_asset, tmp_path / "v", size=48, frames=1, table_shape=None)
    finally:
        unregister_pass("throwaway")
    assert "throwaway" not in PASSES
    on_disk = json.loads((tmp_path / "v" / "report.json").read_text())
    assert on_disk["flip_throwaway"] == pytest.approx(on_disk["flip_fallback"], abs=1e-12)
    assert on_disk["psnr_throwaway"] == pytest.approx(on_disk["psnr_fallback"], abs=1e-9)
    assert report.flip_throwaway == on_disk["flip_throwaway"] and report.flip_factored == on_disk["flip_factored"]
    assert on_disk["timing"]["throwaway_ms"] > 0
    (material,) = [m for m in on_disk["materials"] if m["factored"]]
    assert material["flip_throwaway"] == pytest.approx(material["flip_fallback"], abs=1e-12)
    for name in ("throwaway.exr", "throwaway.png", "flip_throwaway.png"):
        assert (tmp_path / "v" / name).is_file(), name
    assert on_disk["outputs"]["throwaway"]["flip_png"] == "flip_throwaway.png"
    # the key set without the pass is today's (the JSON keys that exist stay as they are)
    plain = verify(ggx_asset, None, size=48, frames=0, table_shape=None).to_dict()
    assert {k for k in plain if k.startswith(("flip_", "psnr_")) and k != "flip_mode"} == {
        "flip_factored", "flip_fallback", "flip_tabulated", "psnr_factored", "psnr_fallback", "psnr_tabulated",
        "flip_openpbr", "psnr_openpbr"}
    assert plain["flip_tabulated"] is None and plain["flip_factored"] == pytest.approx(report.flip_factored)


def test_a_textured_preview_surface_input_is_said_not_drawn_silently(tmp_path):
    """A plain material whose UsdPreviewSurface diffuseColor comes from a UsdUVTexture is drawn at the input's
    default by the verifier: its notes name the material, the input and the texture node."""
    from pathlib import Path

    from pxr import Sdf, Usd, UsdShade

    from usdbrdf.verify.run import VerifyOptions, load

    scenes = Path(__file__).resolve().parent / "data" / "scenes"
    layer = Sdf.Layer.CreateNew(str(tmp_path / "textured.usda"))
    layer.subLayerPaths.append(str(scenes / "subsets.usda"))
    stage = Usd.Stage.Open(layer)
    tex = UsdShade.Shader.Define(stage, "/World/Looks/Blue/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./wood.png")
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    UsdShade.Shader(stage.GetPrimAtPath("/World/Looks/Blue/S")).CreateInput(
        "diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    layer.Save()
    loaded = load(tmp_path / "textured.usda", VerifyOptions(size=32, table_shape=None))
    said = [n for n in loaded.scene.notes if n.startswith("/World/Looks/Blue:")]
    assert len(said) == 1 and "diffuseColor <- /World/Looks/Blue/Tex" in said[0], loaded.scene.notes
    assert not any("Measured:" in n for n in loaded.scene.notes)
