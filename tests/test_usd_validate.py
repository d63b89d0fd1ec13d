"""`usdbrdf validate`: usd-core's validators plus usdbrdf:FactoredMaterialChecker, and the CLI's exit codes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import usdbrdf.usd as uu
from usdbrdf.errors import InputError
from usdbrdf.factor import Factorization, get_layout

GOOD_PLAIN = '#usda 1.0\n(\n    defaultPrim = "A"\n    metersPerUnit = 1\n    upAxis = "Y"\n)\n\ndef Xform "A" (\n    kind = "component"\n)\n{\n}\n'


@pytest.fixture(scope="module")
def good_asset(tmp_path_factory):
    rng = np.random.default_rng(0)
    fac = Factorization(
        get_layout("pq", 8),
        {"p": np.exp(rng.normal(0, 0.2, (8, 8, 3))), "q": np.exp(rng.normal(0, 1.0, (8, 8, 3)))},
        np.array([0.1, 0.2, 0.3]),
    )
    out = tmp_path_factory.mktemp("v") / "Good"
    uu.write_material_asset(fac, out, "Good", preview={"diffuseColor": (0.3, 0.3, 0.3)})
    return out / "Good.usda"


def _broken_copy(tmp_path, good_asset, old: str, new: str):
    folder = tmp_path / "Broken"
    shutil.copytree(good_asset.parent, folder)
    layer = folder / good_asset.name
    text = layer.read_text()
    assert old in text
    layer.write_text(text.replace(old, new))
    return layer


def _names(report, severity="error"):
    return {(i.validator, i.name) for i in report.issues if i.severity == severity}


def test_good_asset_has_no_errors_and_our_validator_is_registered(good_asset):
    from pxr import UsdValidation

    report = uu.validate_asset(good_asset)
    assert report.ok and report.errors == []
    assert UsdValidation.ValidationRegistry().HasValidator("usdbrdf:FactoredMaterialChecker")


def test_missing_layer_metadata_is_reported_by_usd_core(tmp_path):
    path = tmp_path / "bare.usda"
    path.write_text('#usda 1.0\ndef Xform "A"\n{\n}\n')
    report = uu.validate_asset(path)
    assert ("usdValidation:StageMetadataChecker", "MissingDefaultPrim") in _names(report)
    assert ("usdGeomValidators:StageMetadataChecker", "MissingUpAxisMetadata") in _names(report)
    assert not report.ok


@pytest.mark.parametrize(
    "old, new, error",
    [
        ('token inputs:sourceColorSpace = "raw"', 'token inputs:sourceColorSpace = "sRGB"', "TextureNotRaw"),
        ('token inputs:wrapS = "clamp"', 'token inputs:wrapS = "repeat"', "TextureNotClamped"),
        ("./textures/Good_q_r8.exr", "./textures/missing.exr", "UnresolvedTextureFile"),
        ("int inputs:term1Projection = 2", "int inputs:term1Projection = 99", "BadProjection"),
        ("int inputs:termCount = 2", "int inputs:termCount = 7", "BadTermCount"),
        ('uniform token usdbrdf:layout = "pq"', 'uniform token usdbrdf:layout = ""', "MissingLayout"),
    ],
)
def test_our_validator_finds_broken_factored_materials(tmp_path, good_asset, old, new, error):
    report = uu.validate_asset(_broken_copy(tmp_path, good_asset, old, new))
    assert ("usdbrdf:FactoredMaterialChecker", error) in _names(report)


def test_usd_core_checks_our_node_against_its_registered_definition(tmp_path, good_asset):
    layer = _broken_copy(tmp_path, good_asset, "int inputs:termCount = 2", "float inputs:termCount = 2")
    report = uu.validate_asset(layer)
    assert ("usdShadeValidators:ShaderSdrCompliance", "MismatchedPropertyType") in _names(report)
    assert ("usdbrdf:FactoredMaterialChecker", "BadInputType") in _names(report)


def test_an_unregistered_layout_name_is_a_warning(tmp_path, good_asset):
    """Readers take the terms from the node, so a layout this version does not register (a typo, or a layout of
    one's own written through the library) draws and reads; validate says so without failing the asset."""
    layer = _broken_copy(tmp_path, good_asset, 'uniform token usdbrdf:layout = "pq"', 'uniform token usdbrdf:layout = "pqq"')
    report = uu.validate_asset(layer)
    assert ("usdbrdf:FactoredMaterialChecker", "UnknownLayout") in _names(report, "warning")
    assert report.ok
    uu.read_material_asset(layer)


def test_a_factored_node_without_the_api_schema_is_a_warning(tmp_path, good_asset):
    layer = _broken_copy(tmp_path, good_asset, 'prepend apiSchemas = ["UsdBrdfFactoredMaterialAPI"]', "")
    report = uu.validate_asset(layer)
    assert ("usdbrdf:FactoredMaterialChecker", "MissingFactoredMaterialAPI") in _names(report, "warning")


def test_unreadable_input_is_an_input_error(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("this is not usd\n")
    with pytest.raises(InputError, match="not a readable USD layer"):
        uu.validate_asset(bad)
    with pytest.raises(InputError, match="no such file"):
        uu.validate_asset(tmp_path / "missing.usda")


# --- CLI ---------------------------------------------------------------------------------------


def test_cli_exit_0_for_a_valid_asset(run_cli, good_asset):
    code, out, err = run_cli("validate", good_asset)
    assert code == 0, err
    assert "0 error(s)" in err


def test_cli_exit_1_and_lists_errors(run_cli, tmp_path, good_asset):
    layer = _broken_copy(tmp_path, good_asset, 'token inputs:wrapT = "clamp"', 'token inputs:wrapT = "mirror"')
    code, out, err = run_cli("validate", layer)
    assert code == 1
    assert "TextureNotClamped" in err and "2 error(s)" in err  # both textures


def test_cli_json_report(run_cli, tmp_path):
    path = tmp_path / "plain.usda"
    path.write_text(GOOD_PLAIN)
    code, out, err = run_cli("validate", path, "--json")
    report = json.loads(out)
    assert code == 0 and report["ok"] is True and report["errors"] == 0


@pytest.mark.parametrize("content", [None, "garbage\n"])
def test_cli_exit_2_for_unreadable_input(run_cli, tmp_path, content):
    path = tmp_path / "x.usda"
    if content is not None:
        path.write_text(content)
    code, out, err = run_cli("validate", path)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "usdbrdf: error:" in err


def test_an_asset_folder_validates_through_its_one_layer(good_asset, tmp_path):
    assert uu.validate_asset(good_asset.parent).path == str(good_asset)
    (tmp_path / "a.usda").write_text(GOOD_PLAIN)
    (tmp_path / "b.usda").write_text(GOOD_PLAIN)
    with pytest.raises(InputError, match="exactly one"):
        uu.validate_asset(tmp_path)


def _damage(kind: str, path, tmp_path):
    """Replace one factor texture with what a broken copy, a bad sync or a wrong link leaves."""
    import OpenImageIO as oiio

    path.unlink()
    if kind == "truncated":
        good = next((p for p in path.parent.glob("*.exr")), None)
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 3])
    elif kind == "random":
        path.write_bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "folder":
        path.mkdir()
    elif kind in ("nan", "non-square", "negative"):
        shape = (8, 4, 3) if kind == "non-square" else (8, 8, 3)
        texels = np.ones(shape, np.float32)
        texels[0, 0, 0] = np.nan if kind == "nan" else (-1.0 if kind == "negative" else 1.0)
        buf = oiio.ImageBuf(oiio.ImageSpec(shape[1], shape[0], 3, oiio.FLOAT))
        buf.set_pixels(oiio.ROI(), texels)
        assert buf.write(str(path))
    elif kind == "system file":
        path.symlink_to("/etc/hostname" if __import__("os").path.exists("/etc/hostname") else "/etc/passwd")


@pytest.mark.parametrize("kind", ["truncated", "random", "empty", "folder", "nan", "non-square", "negative",
                                  "system file"])
def test_validate_opens_every_texture_and_names_a_broken_one(tmp_path, good_asset, kind):
    folder = tmp_path / "Damaged"
    shutil.copytree(good_asset.parent, folder)
    textures = sorted((folder / "textures").glob("*.exr"))
    assert len(textures) >= 2
    _damage(kind, textures[-1], tmp_path)
    report = uu.validate_asset(folder / good_asset.name)
    bad = [i for i in report.errors if i.name == "BadTextureFile"]
    assert len(bad) == 1 and textures[-1].name in bad[0].message, [i.as_dict() for i in report.issues]
