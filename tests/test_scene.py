"""Scene pipeline: only what renderable geometry uses is converted, cached, and overridden inside DIR only."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

import usdbrdf.usd as uu  # registers the schemas before any USD use
from usdbrdf.errors import InputError
from usdbrdf.pipeline import scene as sc

from pxr import Sdf, Usd, UsdGeom, UsdShade  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "examples" / "data" / "paper_white_rgb.bsdf"
FELT = REPO / "examples" / "data" / "acrylic_felt_green_rgb.bsdf"
FAST = dict(resolution=16, refine=False)


def _material(stage, path, measurement=None, placeholder=True, **kw):
    mat = UsdShade.Material.Define(stage, path)
    if measurement is not None:
        sc.mark_measured(mat, measurement, **kw)
    if placeholder:  # a placeholder network with the same shader name as ours
        ps = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
        ps.SetShaderId("UsdPreviewSurface")
        ps.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.5, 0.5, 0.5))
        ps.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(1.0)
        ps.CreateInput("clearcoat", Sdf.ValueTypeNames.Float).Set(1.0)
        mat.CreateSurfaceOutput().ConnectToSource(ps.ConnectableAPI(), "surface")
        mat.CreateSurfaceOutput("mdl").ConnectToSource(ps.ConnectableAPI(), "surface")
    return mat


def one_material_scene(path: Path, material_body: str) -> Path:
    """A scene at ``path``: Material /World/M with UsdBrdfMeasuredMaterialAPI and the attribute lines
    ``material_body``, bound to a sphere."""
    from pxr import Sdf, Usd, UsdShade

    layer = Sdf.Layer.CreateNew(str(path))
    layer.ImportFromString('#usda 1.0\n(\n defaultPrim = "World"\n)\ndef Xform "World" {\n'
                           ' def Material "M" (prepend apiSchemas = ["UsdBrdfMeasuredMaterialAPI"]) {\n'
                           f'{material_body}\n }}\n}}\n')
    layer.Save()
    stage = Usd.Stage.Open(str(path))
    _sphere(stage, "/World/Ball", UsdShade.Material(stage.GetPrimAtPath("/World/M")))
    stage.GetRootLayer().Save()
    return path


def _sphere(stage, path, material=None):
    sphere = UsdGeom.Sphere.Define(stage, path)
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(material)
    return sphere


def _three_material_scene(path: Path, measurement: str) -> Path:
    """Used (bound to a visible sphere), Unused (unbound, measurement missing on purpose), Hidden (invisible only)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    used = _material(stage, "/World/Looks/Used", measurement)
    _material(stage, "/World/Looks/Unused", "./no_such_file.bsdf")
    hidden = _material(stage, "/World/Looks/Hidden", measurement)
    _sphere(stage, "/World/Ball", used)
    _sphere(stage, "/World/Ghost", hidden).CreateVisibilityAttr().Set(UsdGeom.Tokens.invisible)
    stage.GetRootLayer().Save()
    return path


def _tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root`` (folders as 'dir')."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture
def paper(tmp_path) -> Path:
    dst = tmp_path / "data" / "paper.bsdf"
    dst.parent.mkdir(parents=True)
    shutil.copyfile(PAPER, dst)
    return dst


def test_measured_material_api_is_registered_with_its_properties():
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(sc.MEASURED_SCHEMA)
    assert definition is not None
    names = set(definition.GetPropertyNames())
    assert {"usdbrdf:measurement", "usdbrdf:measurement:resolution", "usdbrdf:measurement:layout"} <= names
    assert definition.GetSchemaAttributeSpec("usdbrdf:measurement").typeName == Sdf.ValueTypeNames.Asset
    stage = Usd.Stage.CreateInMemory()
    plain = UsdShade.Material.Define(stage, "/M")
    assert not plain.GetPrim().HasAPI(sc.MEASURED_SCHEMA)
    sc.mark_measured(plain, "../x.bsdf", resolution=16, layout="pq")
    assert plain.GetPrim().GetAttribute("usdbrdf:measurement:layout").Get() == "pq"


@pytest.mark.slow
def test_three_measured_materials_convert_exactly_the_rendered_one(tmp_path, paper):
    scene = _three_material_scene(tmp_path / "scene" / "shot.usda", "../data/paper.bsdf")
    before = scene.read_bytes()
    report = sc.convert_scene(scene, tmp_path / "out", **FAST)

    rows = {m["path"]: m for m in report.materials}
    assert (report.converted, report.reused, report.skipped, report.failed) == (1, 0, 2, 0)
    assert rows["/World/Looks/Used"]["status"] == "converted"
    assert rows["/World/Looks/Used"]["bound_prims"] == ["/World/Ball"]
    assert rows["/World/Looks/Unused"]["status"] == "skipped"
    assert rows["/World/Looks/Unused"]["reason"].startswith("unbound")
    assert rows["/World/Looks/Hidden"]["reason"] == "bound only to invisible prims"
    assert rows["/World/Looks/Hidden"]["bound_to"] == [{"prim": "/World/Ghost", "status": "invisible"}]
    assert json.loads((tmp_path / "out" / "report.json").read_text())["converted"] == 1
    assert scene.read_bytes() == before  # the scene itself is never touched

    out_layer = Sdf.Layer.FindOrOpen(str(tmp_path / "out" / "shot.usda"))
    assert list(out_layer.subLayerPaths) == ["../scene/shot.usda"]
    assert out_layer.defaultPrim == "World" and out_layer.pseudoRoot.GetInfo("upAxis") == "Z"
    assert out_layer.GetPrimAtPath("/World/Looks/Used").specifier == Sdf.SpecifierOver
    assert out_layer.GetPrimAtPath("/World/Looks/Hidden") is None
    assert len(list((tmp_path / "out" / "materials").iterdir())) == 1
    textures = list((tmp_path / "out" / "materials").rglob("*.exr"))
    # the lobes at the resolution asked for; a sum of lobes adds its fixed 8×8 diffuse body d
    assert textures and all(t.name.endswith(("_r16.exr", "_d_r8.exr", "_dome.exr")) for t in textures)

    stage = Usd.Stage.Open(out_layer)
    mat = UsdShade.Material(stage.GetPrimAtPath("/World/Looks/Used"))
    assert mat.GetPrim().HasAPI(uu.SCHEMA_NAME) and mat.GetPrim().HasAPI(sc.MEASURED_SCHEMA)
    node = mat.ComputeSurfaceSource(uu.RENDER_CONTEXT)[0]
    assert UsdShade.Shader(node.GetPrim()).GetShaderId() == uu.NODE_ID
    storm = UsdShade.Shader(mat.ComputeSurfaceSource("glslfx")[0].GetPrim())  # Storm's twin, the glslfx inline
    assert storm.GetPrim().GetName() == "FactoredSurfaceStorm" and "-- glslfx" in storm.GetSourceCode("glslfx")
    # The placeholder's opinions on our PreviewSurface are overridden or blocked; its mdl output is cut.
    preview = UsdShade.Shader(mat.ComputeSurfaceSource()[0].GetPrim())
    fitted = rows["/World/Looks/Used"]
    asset = Usd.Stage.Open(str(tmp_path / "out" / fitted["asset"]))
    asset_preview = asset.GetPrimAtPath(f"{asset.GetDefaultPrim().GetPath()}/Looks/{asset.GetDefaultPrim().GetName()}/PreviewSurface")
    for name in ("diffuseColor", "roughness", "metallic", "specularColor"):
        ours = asset_preview.GetAttribute(f"inputs:{name}")
        assert preview.GetInput(name).Get() == (ours.Get() if ours else None), name
    assert preview.GetInput("clearcoat").Get() is None  # only the placeholder had it: blocked
    assert not mat.GetSurfaceOutput("mdl").GetAttr().GetConnections()
    # Textures resolve inside DIR.
    tex = UsdShade.Shader(node.GetPrim()).GetInput("tex0").GetConnectedSources()[0][0].source.GetPrim()
    file_value = mat.GetInput("file_" + mat.GetPrim().GetAttribute("usdbrdf:textureNames").Get()[0]).Get()
    assert tex and Path(file_value.resolvedPath).is_relative_to(tmp_path / "out")
    # The recorded source path (relative to the material folder) leads back to the measurement.
    src = mat.GetPrim().GetAttribute("usdbrdf:source:path").Get()
    assert (tmp_path / "out" / Path(fitted["asset"]).parent / src).resolve() == paper.resolve()


@pytest.mark.slow
def test_second_run_is_served_from_the_cache_and_byte_identical(tmp_path, paper, monkeypatch):
    import usdbrdf.factor

    scene = _three_material_scene(tmp_path / "scene" / "shot.usda", "../data/paper.bsdf")
    out = tmp_path / "out"
    first = sc.convert_scene(scene, out, **FAST)
    assert first.converted == 1
    snapshot = {k: v for k, v in _tree(out).items() if k != "report.json" and not k.startswith(".cache")}

    calls = []
    real = usdbrdf.factor.factorize
    monkeypatch.setattr(usdbrdf.factor, "factorize", lambda *a, **k: calls.append(1) or real(*a, **k))
    second = sc.convert_scene(scene, out, **FAST)
    assert calls == []
    used = next(m for m in second.materials if m["path"] == "/World/Looks/Used")
    assert (second.converted, second.reused) == (0, 1)
    assert used["status"] == "reused" and used["reason"].startswith("cache hit")
    assert second.layer_sha256 == first.layer_sha256
    assert {k: v for k, v in _tree(out).items() if k != "report.json" and not k.startswith(".cache")} == snapshot


@pytest.mark.slow
def test_asset_paths_resolve_against_their_layer_and_nothing_is_written_outside_dir(tmp_path, run_cli):
    project = tmp_path / "project"
    (project / "data").mkdir(parents=True)
    shutil.copyfile(FELT, project / "data" / "felt.bsdf")
    # The measured material is authored in a Looks layer in another folder, referenced by the shot.
    looks_path = project / "assets" / "looks" / "looks.usda"
    looks_path.parent.mkdir(parents=True)
    looks = Usd.Stage.CreateNew(str(looks_path))
    _material(looks, "/Looks/Felt", "../../data/felt.bsdf", resolution=8)
    looks.SetDefaultPrim(looks.GetPrimAtPath("/Looks"))
    looks.GetRootLayer().Save()
    shot_path = project / "shots" / "a" / "shot.usda"
    shot_path.parent.mkdir(parents=True)
    shot = Usd.Stage.CreateNew(str(shot_path))
    world = UsdGeom.Xform.Define(shot, "/World")
    shot.SetDefaultPrim(world.GetPrim())
    looks_prim = shot.DefinePrim("/World/Looks")
    looks_prim.GetReferences().AddReference("../../assets/looks/looks.usda")
    felt = UsdShade.Material(shot.GetPrimAtPath("/World/Looks/Felt"))
    _sphere(shot, "/World/Ball", felt)
    shot.GetRootLayer().Save()

    out = tmp_path / "out"
    before = _tree(tmp_path)
    code, stdout, stderr = run_cli("scene", shot_path, "-o", out, "--no-refine", "--json")
    assert code == 0, stderr
    report = json.loads(stdout)
    assert set(report) == {"usdbrdf", "scene", "output_dir", "layer", "cache_dir", "settings", "converted", "reused",
                           "skipped", "failed", "fallback", "texture_bytes", "materials", "removed_material_folders",
                           "layer_sha256", "seconds"}  # the keys the README documents (no verify without --verify)
    row = report["materials"][0]
    assert row["status"] == "converted" and row["resolution"] == 8  # pinned by the material
    assert row["measurement"]["authored"] == "../../data/felt.bsdf"
    assert Path(row["measurement"]["resolved"]) == project / "data" / "felt.bsdf"
    after = _tree(tmp_path)
    changed = {k for k in after if before.get(k) != after[k]} | (before.keys() - after.keys())
    assert changed and all(Path(tmp_path / k).is_relative_to(out) for k in changed), sorted(changed)
    assert list(Sdf.Layer.FindOrOpen(str(out / "shot.usda")).subLayerPaths) == ["../project/shots/a/shot.usda"]


def test_scan_follows_collection_inherited_subset_and_instance_bindings(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    m = {n: _material(stage, f"/W/Looks/{n}", "./x.bsdf", placeholder=False)
         for n in ("Coll", "Inherited", "Subset", "Guide", "Inactive", "Proxy", "Overridden", "Instanced")}
    geo = UsdGeom.Xform.Define(stage, "/W/Geo")
    # Collection binding on an ancestor.
    coll = Usd.CollectionAPI.Apply(geo.GetPrim(), "things")
    _sphere(stage, "/W/Geo/A")
    coll.CreateIncludesRel().AddTarget("/W/Geo/A")
    UsdShade.MaterialBindingAPI.Apply(geo.GetPrim()).Bind(coll, m["Coll"])
    # Inherited from an Xform; a child's own binding overrides it for that child only.
    grp = UsdGeom.Xform.Define(stage, "/W/Grp")
    UsdShade.MaterialBindingAPI.Apply(grp.GetPrim()).Bind(m["Inherited"])
    _sphere(stage, "/W/Grp/B")
    # Overridden: bound on a parent, but the only child binds something else more strongly.
    par = UsdGeom.Xform.Define(stage, "/W/Par")
    UsdShade.MaterialBindingAPI.Apply(par.GetPrim()).Bind(m["Overridden"])
    _sphere(stage, "/W/Par/C", m["Coll"])
    # A material-bind GeomSubset of a mesh.
    mesh = UsdGeom.Mesh.Define(stage, "/W/Mesh")
    subset = UsdGeom.Subset.Define(stage, "/W/Mesh/Faces")
    subset.CreateElementTypeAttr().Set("face")
    subset.CreateFamilyNameAttr().Set("materialBind")
    subset.CreateIndicesAttr().Set([0])
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(m["Subset"])
    assert mesh
    # Guide, proxy and inactive (the inactive one below an inactive parent).
    _sphere(stage, "/W/G", m["Guide"]).CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    _sphere(stage, "/W/P", m["Proxy"]).CreatePurposeAttr().Set(UsdGeom.Tokens.proxy)
    UsdGeom.Xform.Define(stage, "/W/Off")
    _sphere(stage, "/W/Off/D", m["Inactive"])
    stage.GetPrimAtPath("/W/Off").SetActive(False)
    # An instance whose prototype binds a material.
    proto = UsdGeom.Xform.Define(stage, "/Protos/P")
    _sphere(stage, "/Protos/P/S", m["Instanced"])
    inst = stage.DefinePrim("/W/Inst")
    inst.GetReferences().AddInternalReference("/Protos/P")
    inst.SetInstanceable(True)
    stage.GetPrimAtPath("/Protos").SetSpecifier(Sdf.SpecifierClass)
    assert proto

    uses = sc.scan_scene(stage)
    assert uses["/W/Looks/Coll"].renderable == ["/W/Geo/A", "/W/Par/C"]
    assert uses["/W/Looks/Inherited"].renderable == ["/W/Grp/B"]
    assert uses["/W/Looks/Subset"].renderable == ["/W/Mesh/Faces"]
    assert uses["/W/Looks/Instanced"].renderable == ["/W/Inst/S"]
    assert uses["/W/Looks/Guide"].skip_reason() == "bound only to guide prims"
    assert uses["/W/Looks/Proxy"].skip_reason() == "bound only to proxy prims"
    assert uses["/W/Looks/Inactive"].skip_reason() == "bound only to inactive prims"
    assert uses["/W/Looks/Inactive"].uses == [("/W/Off/D", "inactive")]
    assert uses["/W/Looks/Overridden"].skip_reason().startswith("unbound")


def test_time_varying_visibility_counts_as_visible():
    stage = Usd.Stage.CreateInMemory()
    mat = _material(stage, "/W/Looks/M", "./x.bsdf", placeholder=False)
    s = _sphere(stage, "/W/S", mat)
    vis = s.CreateVisibilityAttr()
    vis.Set(UsdGeom.Tokens.invisible)
    vis.Set(UsdGeom.Tokens.invisible, 1.0)
    vis.Set(UsdGeom.Tokens.inherited, 10.0)
    assert sc.scan_scene(stage)["/W/Looks/M"].renderable == ["/W/S"]


def test_budget_takes_the_largest_power_of_two_that_fits():
    per = sc.texture_bytes_for("pqp", 32)
    assert per == 2 * 32 * 32 * 3 * 2  # pqp has two textures (p, q), RGB half
    assert sc.allocate_budget(["pqp", "pqp"], 0, 2 * per) == (32, 2 * per)
    assert sc.allocate_budget(["pqp", "pqp"], 0, 2 * per - 1)[0] == 16
    assert sc.allocate_budget(["pqp"], per, 2 * per)[0] == 32  # a pinned material's bytes count first
    with pytest.raises(InputError, match="too small"):
        sc.allocate_budget(["pqp"], 0, 10)


@pytest.mark.slow
def test_budget_mode_and_failures_through_the_cli(tmp_path, paper, run_cli):
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    ok = _material(stage, "/W/Looks/Ok", "./data/paper.bsdf", placeholder=False)
    missing = _material(stage, "/W/Looks/Missing", "./data/gone.bsdf", placeholder=False)
    _sphere(stage, "/W/A", ok)
    _sphere(stage, "/W/B", missing)
    stage.GetRootLayer().Save()
    budget = sc.texture_bytes_for("auto", 8)  # the default layout: its largest candidate at 8² (d+pgep)
    assert budget == (3 * 8 * 8 + 8 * 8) * 3 * 2
    code, stdout, stderr = run_cli("scene", tmp_path / "s.usda", "-o", tmp_path / "out", "--budget", str(budget),
                                   "--no-refine", "--json")
    assert code == 1  # one needed material failed
    report = json.loads(stdout)
    rows = {m["path"]: m for m in report["materials"]}
    assert rows["/W/Looks/Ok"]["status"] == "converted" and rows["/W/Looks/Ok"]["resolution"] == 8
    assert report["settings"]["allocation"]["resolution"] == 8
    assert rows["/W/Looks/Missing"]["status"] == "failed"
    assert "gone.bsdf" in rows["/W/Looks/Missing"]["reason"] and "not found" in rows["/W/Looks/Missing"]["reason"]
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "out" / "s.usda")).GetPrimAtPath("/W/Looks/Missing") is None
    code, _, stderr = run_cli("scene", tmp_path / "s.usda", "-o", tmp_path / "out", "--budget", "1M", "--resolution", "8")
    assert code == 2 and "not both" in stderr


def test_verify_unavailable_is_a_clear_input_error(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "usdbrdf.verify", None)
    scene = _three_material_scene(tmp_path / "s.usda", "./x.bsdf")
    with pytest.raises(InputError, match="verification is unavailable"):
        sc.convert_scene(scene, tmp_path / "out", verify=True, **FAST)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_an_interrupted_run_leaves_dir_as_it_was(tmp_path, paper, monkeypatch):
    scene = _three_material_scene(tmp_path / "scene" / "shot.usda", "../data/paper.bsdf")
    out = tmp_path / "out"
    sc.convert_scene(scene, out, **FAST)
    before = {k: v for k, v in _tree(out).items() if not k.startswith(".cache")}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sc, "_fix_collisions", interrupted)
    with pytest.raises(KeyboardInterrupt):
        sc.convert_scene(scene, out, resolution=8, refine=False)  # a new conversion, then the layer write stops
    assert {k: v for k, v in _tree(out).items() if not k.startswith(".cache")} == before


@pytest.mark.slow
def test_a_material_without_a_resolution_gets_what_convert_gives_its_file(tmp_path):
    """Neither the material, nor the call, nor a budget names a resolution: the scene converts the file as
    `convert` would (a sparse RGL file: 32², not a scene default of its own)."""
    from usdbrdf import read

    assert read(FELT).valid_count < 100_000  # sparse: convert's rule gives 32² (64² from 100,000 samples)
    shutil.copyfile(FELT, tmp_path / "felt.bsdf")
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    UsdGeom.Xform.Define(stage, "/W")
    stage.SetDefaultPrim(stage.GetPrimAtPath("/W"))
    felt = _material(stage, "/W/Felt", "felt.bsdf", layout="pgp")
    _sphere(stage, "/W/Ball", felt)
    stage.GetRootLayer().Save()
    report = sc.convert_scene(tmp_path / "s.usda", tmp_path / "out", refine=False)
    (row,) = report.materials
    assert row["status"] == "converted" and row["layout"] == "pgp" and row["resolution"] == 32


@pytest.mark.slow
def test_keep_fallback_overrides_a_refused_material_with_its_fallbacks_only(tmp_path, shared_data, run_cli):
    """The ALTA tape at 16² without refinement, at the dense data's λ (1e-8): its factorization diverges where the
    data is silent, so convert refuses it (exit 2, nothing written); with --keep-fallback convert writes an asset
    with the fitted UsdPreviewSurface and OpenPBR only, saying why, and a scene overrides that material with it
    (status ``fallback``), its measured sibling converted as usual. With the defaults (the sparse λ tried too)
    the same tape converts, its factored held-out error below the fallback's."""
    tape = shared_data / "alta" / "retro-gray-tape.dat"
    code, stdout, _ = run_cli("convert", tape, "-o", tmp_path / "default", "--resolution", "16", "--no-refine",
                              "--budget", "4992", "--json")
    assert code == 0
    fit = json.loads(stdout)["fit"]
    assert fit["smoothness"] == pytest.approx(1e-3)
    assert fit["held_out"]["factored"]["render_rmse"] < fit["held_out"]["fallback"]["render_rmse"]
    args = ("--resolution", "16", "--no-refine", "--budget", "4992", "--smoothness", "1e-8", "--json")
    code, _, stderr = run_cli("convert", tape, "-o", tmp_path / "refused", *args)
    assert code == 2 and "diverged where the data is silent" in stderr and not (tmp_path / "refused").exists()
    code, stdout, _ = run_cli("convert", tape, "-o", tmp_path / "kept", *args, "--keep-fallback")
    assert code == 0
    report = json.loads(stdout)
    assert report["fallback_only"].startswith("the factorization was refused: the fit diverged")
    assert report["asset"]["textures"] == [] and report["asset"]["texture_bytes"] == 0
    assert not (tmp_path / "kept" / "textures").exists()
    stage = Usd.Stage.Open(str(tmp_path / "kept" / "retro_gray_tape.usda"))
    mat = UsdShade.Material(stage.GetPrimAtPath(report["asset"]["material"]))
    assert not mat.GetPrim().HasAPI(uu.SCHEMA_NAME)
    assert mat.GetPrim().GetAttribute("usdbrdf:fallbackOnly").Get() is True
    surface = mat.ComputeSurfaceSource()[0]
    assert UsdShade.Shader(surface.GetPrim()).GetShaderId() == "UsdPreviewSurface"
    roughness = UsdShade.Shader(surface.GetPrim()).GetInput("roughness").Get()
    assert roughness == pytest.approx(report["preview"]["inputs"]["roughness"], rel=1e-6)
    assert mat.ComputeSurfaceSource("mtlx")[0].GetPrim().GetName() == "OpenPBRSurface"
    recorded = mat.GetPrim().GetAttribute("usdbrdf:source:path").Get()
    assert (tmp_path / "kept" / recorded).resolve() == tape.resolve()
    code, _, _ = run_cli("validate", tmp_path / "kept")
    assert code == 0

    # the scene: the tape and the bundled paper, both measured
    shutil.copy(tape, tmp_path / "tape.dat")
    shutil.copy(PAPER, tmp_path / "paper.bsdf")
    scene = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    _sphere(scene, "/W/A", _material(scene, "/W/Looks/Tape", "./tape.dat"))
    _sphere(scene, "/W/B", _material(scene, "/W/Looks/Paper", "./paper.bsdf"))
    scene.GetRootLayer().Save()
    code, stdout, _ = run_cli("scene", tmp_path / "s.usda", "-o", tmp_path / "out", "--resolution", "16",
                              "--no-refine", "--smoothness", "1e-8", "--json")
    assert code == 1 and {m["path"]: m["status"] for m in json.loads(stdout)["materials"]}["/W/Looks/Tape"] == "failed"
    code, stdout, _ = run_cli("scene", tmp_path / "s.usda", "-o", tmp_path / "out2", "--resolution", "16",
                              "--no-refine", "--keep-fallback", "--smoothness", "1e-8", "--json")
    assert code == 0
    report = json.loads(stdout)
    rows = {m["path"]: m for m in report["materials"]}
    assert rows["/W/Looks/Tape"]["status"] == "fallback" and "diverged" in rows["/W/Looks/Tape"]["reason"]
    assert rows["/W/Looks/Paper"]["status"] == "converted"
    assert report["fallback"] == 1 and report["failed"] == 0 and report["settings"]["keep_fallback"] is True
    out = Usd.Stage.Open(str(tmp_path / "out2" / "s.usda"))
    tape_mat = UsdShade.Material(out.GetPrimAtPath("/W/Looks/Tape"))
    assert not tape_mat.GetPrim().HasAPI(uu.SCHEMA_NAME)
    assert tape_mat.GetPrim().GetAttribute("usdbrdf:fallbackOnly").Get() is True
    # what Storm binds: the fitted UsdPreviewSurface, not the scene's placeholder (metallic 1)
    shader = UsdShade.Shader(tape_mat.ComputeSurfaceSource()[0].GetPrim())
    assert shader.GetInput("metallic").Get() == pytest.approx(0.0)
    assert not tape_mat.GetSurfaceOutput("mdl").HasConnectedSource()  # the placeholder's mdl surface is blocked
    assert out.GetPrimAtPath("/W/Looks/Paper").HasAPI(uu.SCHEMA_NAME)
