"""No silent wrong result: degenerate and out-of-range data, blown-up fits, and what the writer refuses.

Every output the tool writes must be one its own readers accept; everything else is one line and exit 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import usdbrdf.usd as uu
from usdbrdf.errors import InputError
from usdbrdf.factor import Factorization, get_layout
from usdbrdf.samples import MAX_VALUE, MeasuredBrdf
from usdbrdf.textures import SCALE_MAX

R = 8
PAPER = Path(__file__).resolve().parents[1] / "examples" / "data" / "paper_white_rgb.bsdf"


def _csv(path, values: np.ndarray, seed: int = 0):
    """A scattered CSV of len(values) random direction pairs with those RGB values."""
    rng = np.random.default_rng(seed)

    def dirs(n):
        v = rng.normal(size=(n, 3))
        v[:, 2] = np.abs(v[:, 2]) + 0.05
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    wi, wo = dirs(len(values)), dirs(len(values))
    rows = ["wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b"]
    rows += [",".join(repr(float(x)) for x in (*a, *b, *c)) for a, b, c in zip(wi, wo, values)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def _pqp(scale) -> Factorization:
    rng = np.random.default_rng(1)
    return Factorization(get_layout("pqp", R), {"p": np.exp(rng.normal(0, 0.3, (R, R, 3))),
                                                "q": np.exp(rng.normal(0, 0.3, (R, R, 3)))}, np.asarray(scale, float))


def test_a_value_beyond_any_brdf_is_refused_naming_the_bound():
    wi = wo = np.tile([[0.0, 0.0, 1.0]], (3, 1))
    values = np.array([[0.1, 0.1, 0.1], [2.0 * MAX_VALUE, 0.1, 0.1], [0.2, 0.2, 0.2]])
    with pytest.raises(InputError, match=r"1 samples exceed 1e\+12 /sr \(largest 2e\+12\)"):
        MeasuredBrdf(wi, wo, values, np.ones(3), np.ones(3, bool))
    ok = MeasuredBrdf(wi, wo, values / 1e4, np.ones(3), np.ones(3, bool))  # 2e8 /sr: data in other units, kept
    assert ok.values[1, 0] == pytest.approx(2e8)


def test_denormal_values_read_as_zero():
    wi = wo = np.tile([[0.0, 0.0, 1.0]], (2, 1))
    brdf = MeasuredBrdf(wi, wo, np.array([[1e-310, 1e-35, 0.5], [1e-29, 0.0, -1e-40]]), np.ones(2), np.ones(2, bool))
    assert brdf.values.tolist() == [[0.0, 0.0, 0.5], [1e-29, 0.0, 0.0]]


@pytest.mark.parametrize("scale", [[0.3, 1.0e14, 7.4e9], [5.2e61, 1.0e37, 7.8e67], [0.3, 2.0 * SCALE_MAX, 0.3]])
def test_the_writer_refuses_a_diverged_scale_and_writes_nothing(tmp_path, scale):
    """The two blown-up fits of the sparse paint and lacquer reports, and a scale just past half-float range."""
    out = tmp_path / "asset"
    with pytest.raises(InputError, match=r"^Blown: the scale .*(the fit diverged|finite).*not written$"):
        uu.write_material_asset(_pqp(scale), out, "Blown", dome_table=np.zeros((3, 32, 3)))
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_validate_and_the_reader_refuse_a_diverged_scale(tmp_path):
    """An asset edited (or written by an older tool) to a diverged scale: validate reports BadScale, verify's reader
    refuses it with one line; at the bound itself both accept it."""
    from pxr import Usd, Vt

    from usdbrdf.usd.validate import validate_asset

    out = tmp_path / "asset"
    uu.write_material_asset(_pqp([0.3, 0.3, 0.3]), out, "Edited", dome_table=np.zeros((3, 32, 3)))
    layer = out / "Edited.usda"
    for value, ok in ((SCALE_MAX, True), (1.0e14, False)):
        stage = Usd.Stage.Open(str(layer))
        stage.GetPrimAtPath("/Edited/Looks/Edited").GetAttribute("usdbrdf:scale").Set(Vt.FloatArray([0.3, value, 0.3]))
        stage.GetRootLayer().Save()
        report = validate_asset(layer)
        assert any(i.name == "BadScale" for i in report.errors) is not ok
        if ok:
            uu.read_material_asset(layer)
        else:
            with pytest.raises(InputError, match="usdbrdf:scale .*the fit diverged"):
                uu.read_material_asset(layer)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["zero", "negative", "denormal"])
def test_black_data_converts_to_a_black_asset_that_validates_and_verifies(tmp_path, run_cli, kind):
    """All-zero, negative-only (noise around zero) and denormal data: the black asset they imply. Its fallback is
    black too (roughness within UsdPreviewSurface's [0, 1]) and verify scores both against the black reference."""
    import json

    n = 400
    values = {"zero": np.zeros((n, 3)), "negative": -np.random.default_rng(2).random((n, 3)),
              "denormal": np.full((n, 3), 1e-310)}[kind]
    src = _csv(tmp_path / f"{kind}.csv", values)
    code, _, err = run_cli("convert", src, "-o", tmp_path / "a", "--layout", "pqp", "--resolution", "8", "--no-refine",
                           "--judge", "held-out")
    assert code == 0, err
    code, _, err = run_cli("validate", tmp_path / "a")
    assert code == 0, err
    text = (tmp_path / "a" / f"{kind}.usda").read_text(encoding="utf-8")
    assert "usdbrdf:scale = [0, 0, 0]" in text
    roughness = float(text.split("inputs:roughness = ")[1].split()[0])
    assert 0.0 <= roughness <= 1.0
    code, _, err = run_cli("verify", tmp_path / "a", "--size", "48", "-o", tmp_path / "v")
    assert code == 0, err
    report = json.loads((tmp_path / "v" / "report.json").read_text(encoding="utf-8"))
    assert report["flip_factored"] == 0.0 and report["flip_fallback"] < 0.02


def test_huge_values_are_one_line_and_exit_2(tmp_path, run_cli):
    src = _csv(tmp_path / "huge.csv", np.full((50, 3), 1e300))
    code, out, err = run_cli("convert", src, "-o", tmp_path / "a")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "huge.csv" in err and "exceed 1e+12 /sr" in err and not (tmp_path / "a").exists()


# --- outputs never replace what the tool did not write -------------------------------------------------------


def test_file_outputs_replace_only_their_own_files_and_never_an_input(tmp_path, run_cli, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run_cli("synth", "lambert", "-o", "m.csv", "--samples", "300")[0] == 0
    assert run_cli("synth", "lambert", "-o", "m.csv", "--samples", "300")[0] == 0  # its own file: replaced
    (tmp_path / "user.csv").write_text("mine\n", encoding="utf-8")
    (tmp_path / "user.binary").write_bytes(b"\0" * 12)
    (tmp_path / "p.csv").write_bytes((tmp_path / "m.csv").read_bytes())
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    cases = [
        (("synth", "lambert", "-o", "user.csv", "--samples", "10"), "user.csv: an existing file that usdbrdf did not write"),
        (("synth", "lambert", "-o", "user.binary"), "user.binary: an existing file that usdbrdf did not write"),
        (("sample", "m.csv", "--at", "p.csv", "-o", "p.csv"), "p.csv: is the input p.csv"),
        (("sample", "m.csv", "--at", "p.csv", "-o", "m.csv"), "m.csv: is the input m.csv"),
    ]
    for args, message in cases:
        code, _, err = run_cli(*args)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (args, err)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert run_cli("fit", "m.csv", "-o", "m.npz", "--layout", "pqp", "--resolution", "8", "--no-refine",
                   "--judge", "held-out")[0] == 0
    code, _, err = run_cli("fit", "m.npz", "-o", "m.npz")
    assert code == 2 and "m.npz: is the input m.npz" in err


@pytest.mark.slow
def test_usdz_replaces_its_own_package_but_not_a_users(tmp_path, run_cli, monkeypatch):
    from pxr import Usd

    monkeypatch.chdir(tmp_path)
    assert run_cli("synth", "lambert", "-o", "m.csv", "--samples", "400")[0] == 0
    args = ("--usdz", "--layout", "pqp", "--resolution", "8", "--no-refine", "--judge", "held-out")
    assert run_cli("convert", "m.csv", "-o", "pw", *args)[0] == 0
    assert run_cli("convert", "m.csv", "-o", "pw", *args)[0] == 0  # the tool's own package: replaced
    assert Usd.Stage.Open(str(tmp_path / "pw.usdz")).GetDefaultPrim().GetName() == "m"
    (tmp_path / "mine.usdz").write_bytes(b"not ours")
    code, _, err = run_cli("convert", "m.csv", "-o", "mine", *args)
    assert code == 2 and "mine.usdz: an existing file that usdbrdf did not write" in err
    assert (tmp_path / "mine.usdz").read_bytes() == b"not ours" and not (tmp_path / "mine").exists()


def test_outputs_that_cannot_be_made_are_refused_before_any_work(tmp_path, run_cli, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run_cli("synth", "lambert", "-o", "m.csv", "--samples", "50")[0] == 0
    long_name = "a" * 245
    code, _, err = run_cli("convert", "m.csv", "-o", long_name)
    assert code == 2 and "choose a shorter name" in err
    code, _, err = run_cli("convert", "m.csv", "-o", "m.csv/x")
    assert code == 2 and "is a file, not a folder" in err
    odd = tmp_path / "bad\udcffname.csv"  # a file name that is not UTF-8 (surrogate escape of the byte 0xff)
    odd.write_bytes((tmp_path / "m.csv").read_bytes())
    code, _, err = run_cli("convert", odd, "-o", "x")
    assert code == 2 and "name is not valid UTF-8" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != odd.name) == ["m.csv"]


def test_batch_names_are_unique_across_all_inputs():
    """The report's collision: a/pw.bsdf and b/pw.bsdf beside pw_2.csv gave two inputs named pw_2."""
    from usdbrdf.pipeline.batch import BatchInput, _unique_names

    items = [BatchInput(Path(p)) for p in ("a/pw.bsdf", "b/pw.bsdf", "pw_2.csv", "PW.csv", "c/pw.bsdf")]
    names = _unique_names(items)
    assert names == ["pw", "pw_3", "pw_2", "PW_4", "pw_5"]
    assert len({n.lower() for n in names}) == len(names)


# --- every option checked before any work, one line and exit 2 -----------------------------------------------


@pytest.mark.parametrize("args, message", [
    (("synth", "lambert", "-o", "s.csv", "--seed", "-1"), "'--seed'"),
    (("synth", "lambert", "-o", "s.csv", "--samples", "200000000"), "'--samples'"),
    (("fit", "m.csv", "-o", "f.npz", "--budget", "0"), "--budget: expected a positive number of bytes, got 0"),
    (("fit", "m.csv", "-o", "f.npz", "--loss", "l2"), "--loss: expected one of"),
    (("fit", "m.csv", "-o", "f.npz", "--loss", "cos", "--no-refine"), "leave out --no-refine"),
    (("fit", "m.csv", "-o", "f.npz", "--backend", "gpu"), "--backend: expected one of auto, jax, scipy"),
    (("convert", "m.csv", "-o", "c", "--layout", "bogus"), "--layout: unknown layout 'bogus'"),
    (("convert", "m.csv", "-o", "c", "--usd-format", "usdz"), "--usd-format: expected one of usda, usdc"),
    (("convert", "m.csv", "-o", "c", "--color-space", "srgb"), "--color-space: expected one of"),
    (("convert", "m.csv", "-o", "c", "--smoothness", "nan"), "--smoothness: expected a number in (0, 1e+06]"),
    (("batch", "m.csv", "-o", "b", "--layout", "bogus"), "--layout: unknown layout 'bogus'"),
    (("batch", "m.csv", "-o", "b", "--scheduler", "bogus"), "--scheduler: expected a Dask scheduler address"),
    (("batch", "m.csv", "-o", "b", "--cache-dir", "m.csv"), "--cache-dir is not a folder"),
    (("bench", "--suite", "abc-merl", "--out", "o", "--layouts", "bogus"), "--layouts: unknown layout 'bogus'"),
    (("bench", "--suite", "abc-merl", "--out", "o", "--resolutions", "0"), "--resolutions: expected integers"),
    (("bench", "--suite", "abc-merl", "--out", "o", "--materials", "-1"), "--materials: expected a count >= 1"),
    (("bench", "m.csv", "--out", "o", "--materials", "3"), "--materials: applies to --suite abc-merl only"),
])
def test_a_bad_option_is_one_line_exit_2_and_nothing_is_written(tmp_path, run_cli, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    _csv(tmp_path / "m.csv", np.full((40, 3), 0.2))
    before = sorted(p.name for p in tmp_path.iterdir())
    code, _, err = run_cli(*args)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_scene_checks_its_scheduler_and_cache_before_opening_the_scene(tmp_path):
    from usdbrdf.pipeline.scene import convert_scene

    (tmp_path / "cache").write_text("a file\n", encoding="utf-8")
    with pytest.raises(InputError, match="--scheduler: expected a Dask scheduler address"):
        convert_scene(tmp_path / "missing.usda", tmp_path / "o", scheduler="bogus")
    with pytest.raises(InputError, match="--cache-dir is not a folder"):
        convert_scene(tmp_path / "missing.usda", tmp_path / "o", cache_dir=tmp_path / "cache")
    assert not (tmp_path / "o").exists()


# --- validate sees what would render wrong -------------------------------------------------------------------


@pytest.fixture
def good_asset(tmp_path):
    out = tmp_path / "asset"
    uu.write_material_asset(_pqp([0.3, 0.3, 0.3]), out, "Good", dome_table=np.zeros((3, 32, 3)),
                            preview={"diffuseColor": (0.2, 0.2, 0.2), "roughness": 0.4})
    return out


def _errors(path) -> set[str]:
    from usdbrdf.usd.validate import validate_asset

    return {i.name for i in validate_asset(path).errors}


def test_a_written_asset_validates_clean(good_asset):
    assert _errors(good_asset) == set()


@pytest.mark.parametrize("breakage, error", [
    ("no outputs:surface", "MissingFallback"),
    ("outputs:surface to a missing prim", "MissingFallback"),
    ("a PNG named .exr", "BadTextureFile"),
    ("a 16² texture where the 8² one belongs", "WrongTextureResolution"),
])
def test_validate_refuses_the_broken_assets_it_passed(good_asset, breakage, error):
    """The four assets that validated with 0 errors (and that verify then drew wrong)."""
    import OpenImageIO as oiio
    from pxr import Sdf, Usd

    layer = good_asset / "Good.usda"
    material = "/Good/Looks/Good"
    if breakage.startswith("no outputs") or breakage.startswith("outputs:surface"):
        stage = Usd.Stage.Open(str(layer))
        out = stage.GetPrimAtPath(material).GetAttribute("outputs:surface")
        out.ClearConnections()
        if breakage.startswith("outputs:surface"):
            out.AddConnection(Sdf.Path(f"{material}/Nowhere.outputs:surface"))
        stage.GetRootLayer().Save()
    else:
        tex = sorted((good_asset / "textures").glob("Good_q_r8.exr"))[0]
        side = 16 if "16" in breakage else 8
        pixels = np.full((side, side, 3), 0.5, dtype=np.float32)
        if "PNG" in breakage:
            out = oiio.ImageOutput.create("png")
            out.open(str(tex), oiio.ImageSpec(side, side, 3, "uint8"))
        else:
            out = oiio.ImageOutput.create(str(tex))
            out.open(str(tex), oiio.ImageSpec(side, side, 3, "half"))
        out.write_image(pixels)
        out.close()
    assert error in _errors(good_asset)


def test_validate_reports_an_unreadable_layer_behind_an_unselected_variant(tmp_path, run_cli):
    """Issue reproducer: a validator opening every layer the stage reaches raised pxr.Tf.ErrorException."""
    (tmp_path / "bad.usda").write_text("this is not usd\n", encoding="utf-8")
    (tmp_path / "s.usda").write_text('''#usda 1.0
(
    defaultPrim = "World"
    upAxis = "Y"
)

def Xform "World" (
    variants = {
        string look = "a"
    }
    prepend variantSets = "look"
)
{
    variantSet "look" = {
        "a" {
            def Sphere "S"
            {
            }
        }
        "b" {
            def "R" (
                prepend references = @./bad.usda@
            )
            {
            }
        }
    }
}
''', encoding="utf-8")
    code, out, err = run_cli("validate", tmp_path / "s.usda")
    assert code == 1 and "Traceback" not in err + out
    assert "UnreadableLayer" in err + out and "bad.usda> is not a valid usda layer" in err + out


# --- leniency: what a reader accepts is what the format says -------------------------------------------------


def test_a_huge_but_finite_direction_normalises_instead_of_collapsing(tmp_path):
    from usdbrdf.formats.scattered import read_scattered_csv

    p = tmp_path / "a.csv"
    p.write_text("wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b\n1e308,0,1e308,0,3e200,4e200,0.1,0.1,0.1\n", encoding="utf-8")
    brdf = read_scattered_csv(p)
    assert np.allclose(brdf.wi, [[2 ** -0.5, 0.0, 2 ** -0.5]]) and np.allclose(brdf.wo, [[0.0, 0.6, 0.8]])


def test_npz_isotropic_must_be_a_boolean(tmp_path):
    from usdbrdf.errors import BrdfFormatError
    from usdbrdf.formats.scattered import read_scattered_npz

    arrays = dict(wi=np.array([[0, 0, 1.0]]), wo=np.array([[0, 0, 1.0]]), f=np.array([[0.1, 0.1, 0.1]]))
    np.savez(tmp_path / "yes.npz", **arrays, isotropic=np.array(True))
    assert read_scattered_npz(tmp_path / "yes.npz").isotropic is True
    np.savez(tmp_path / "maybe.npz", **arrays, isotropic=np.array("maybe"))
    with pytest.raises(BrdfFormatError, match=r"maybe.npz \(isotropic\): array 'isotropic' must hold a boolean"):
        read_scattered_npz(tmp_path / "maybe.npz")


@pytest.mark.parametrize("authored", ['custom string usdbrdf:measurement:resolution = "32"',
                                      "custom float usdbrdf:measurement:resolution = 32.5"])
def test_a_scene_resolution_of_the_wrong_type_is_one_failed_row(tmp_path, authored):
    import shutil

    from test_scene import one_material_scene
    from usdbrdf.pipeline import scene as sc

    shutil.copyfile(PAPER, tmp_path / "paper.bsdf")
    path = one_material_scene(tmp_path / "s.usda", f"  asset usdbrdf:measurement = @./paper.bsdf@\n  {authored}")
    report = sc.convert_scene(path, tmp_path / "out", resolution=8, refine=False)
    row = report.materials[0]
    assert report.failed == 1 and row["status"] == "failed" and "must be an int in [2, 1024]" in row["reason"]


def test_a_layer_that_cannot_be_saved_is_one_line_naming_it(tmp_path):
    """What a full disk gave: 30 lines of USD diagnostics and a pxr.Tf.ErrorException."""
    from pxr import Sdf

    from usdbrdf.usd.material import save_layer

    layer = Sdf.Layer.CreateNew(str(tmp_path / "x.usda"))
    layer.comment = "changed, so Save writes"
    (tmp_path / "x.usda").unlink()
    (tmp_path / "x.usda" / "sub").mkdir(parents=True)  # the rename of USD's temporary onto it fails
    with pytest.raises(InputError, match=r"x.usda: could not be written \(") as info:
        save_layer(layer)
    assert "\n" not in str(info.value)


def test_a_fit_that_diverges_where_the_data_is_silent_is_refused():
    """A factor texel no sample touches blown up to 1e8 (as the sparse paint's fit did): the model reaches far
    past the measurement's largest value, and convert refuses it; the same model without the blown texel passes."""
    from usdbrdf.convert import check_fit_range

    wi = np.tile([[0.0, 0.0, 1.0]], (20, 1))
    wo = np.tile([[0.0, 0.0, 1.0]], (20, 1))
    brdf = MeasuredBrdf(wi, wo, np.full((20, 3), 0.1), np.ones(20), np.ones(20, bool))
    p, q = np.ones((R, R, 3)), np.ones((R, R, 3))
    calm = Factorization(get_layout("pqp", R), {"p": p, "q": q}, np.full(3, 0.1))
    check_fit_range(calm, brdf, "m.csv")
    q = q.copy()
    q[0, 0] = 1e8  # a corner of the half-vector map, grazing h: no sample of this data is there
    wild = Factorization(get_layout("pqp", R), {"p": p, "q": q}, np.full(3, 0.1))
    with pytest.raises(InputError, match=r"^m.csv: the fit diverged where the data is silent: it reaches .* the "
                                         r"measurement at most 0.1 /sr"):
        check_fit_range(wild, brdf, "m.csv")


@pytest.mark.parametrize("command", ["scene", "verify"])
def test_a_composition_cycle_is_refused_not_composed_in_part(tmp_path, run_cli, command):
    """A sublayer cycle exited 0 with USD's composition warnings: the scene converted or verified was not the
    scene written."""
    (tmp_path / "a.usda").write_text('#usda 1.0\n(\n    subLayers = [@./b.usda@]\n)\ndef Sphere "S" {}\n',
                                     encoding="utf-8")
    (tmp_path / "b.usda").write_text('#usda 1.0\n(\n    subLayers = [@./a.usda@]\n)\n', encoding="utf-8")
    args = (command, tmp_path / "a.usda", "-o", tmp_path / "out") + (("--size", "32") if command == "verify" else ())
    code, _, err = run_cli(*args)
    last = err.strip().splitlines()[-1]
    assert code == 2 and last.startswith("usdbrdf: error: ") and "composition cycle: Sublayer hierarchy" in last
    assert not (tmp_path / "out").exists()


def test_error_lines_show_numpy_scalars_as_numbers(tmp_path, run_cli, monkeypatch):
    """np.float64(-1.0) leaked into messages (numpy 2's repr of a scalar)."""
    import usdbrdf

    def boom(*args, **kwargs):
        raise InputError(f"value: expected >= 0, got {np.float64(-1.0)!r} of {np.int64(3)!r}")

    monkeypatch.setattr(usdbrdf, "read", boom)
    code, _, err = run_cli("info", tmp_path / "x.csv")
    assert code == 2 and "got -1.0 of 3" in err and "np." not in err


def test_a_factored_fit_worse_than_its_own_fallback_is_refused():
    """The mission's floor: an asset whose factored look renders worse (probe FLIP of the default scene) than its own
    UsdPreviewSurface fallback is not written. On GGX data the fitted fallback is near exact; a flat factorization
    at the data's mean albedo is far worse and refused, the fallback's own model ties with itself and passes."""
    from types import SimpleNamespace

    from usdbrdf.analytic import Microfacet, as_measurement, sample_pairs
    from usdbrdf.convert import check_not_worse_than_fallback
    from usdbrdf.ggx_fit import fit_ggx
    from usdbrdf.verify.probe import probe_judge

    model = Microfacet(distribution="ggx", alpha_x=0.3, kd=(0.2, 0.2, 0.2))
    brdf = as_measurement(model, *sample_pairs(4000, seed=3))
    preview = fit_ggx(brdf, model="preview")
    judge = probe_judge(brdf)
    flat = Factorization(get_layout("pqp", R), {"p": np.ones((R, R, 3)), "q": np.ones((R, R, 3))},
                         np.full(3, 0.25 / np.pi))
    with pytest.raises(InputError, match=r"^m.csv: the factored fit is worse than its own UsdPreviewSurface fallback "
                                         r"\(probe FLIP 0\.\d+ against 0\.0\d+\)"):
        check_not_worse_than_fallback(flat, preview, judge, "m.csv")
    same = SimpleNamespace(evaluate=preview.evaluate, diagnostics={})
    check_not_worse_than_fallback(same, preview, judge, "m.csv")
    assert same.diagnostics["judge_fallback"] < 0.1


def test_validate_with_a_baseline_shows_only_what_the_output_added(tmp_path, run_cli):
    """A scene output sublayers the studio's scene, so validate reported every problem of the input too (49, 12
    and 39 errors on the report's scenes). With --baseline SCENE only the new ones remain."""
    import json

    (tmp_path / "scene.usda").write_text('#usda 1.0\n(\n    upAxis = "Y"\n)\n'
                                         'def Xform "Old" ( prepend references = @./missing_a.usda@ ) {}\n',
                                         encoding="utf-8")
    (tmp_path / "out.usda").write_text('#usda 1.0\n(\n    subLayers = [@./scene.usda@]\n    upAxis = "Y"\n)\n'
                                       'def Xform "New" ( prepend references = @./missing_b.usda@ ) {}\n',
                                       encoding="utf-8")
    code, out, _ = run_cli("validate", tmp_path / "out.usda", "--json")
    every = json.loads(out)
    assert code == 1 and any("missing_a" in i["message"] for i in every["issues"])
    code, out, _ = run_cli("validate", tmp_path / "out.usda", "--baseline", tmp_path / "scene.usda", "--json")
    added = json.loads(out)
    assert code == 1 and added["baseline_findings_left_out"] >= 1
    assert all("missing_a" not in i["message"] for i in added["issues"])
    assert any("missing_b" in i["message"] for i in added["issues"])
    assert added["errors"] < every["errors"]


def test_keep_fallback_is_a_checked_setting_everywhere(tmp_path):
    """--keep-fallback is one more setting: a boolean in ConvertSettings (its flag named when it is not), a
    manifest key batch reads as refine is read, and part of what identifies a cached conversion."""
    from usdbrdf.pipeline.batch import parse_setting
    from usdbrdf.pipeline.cache import cache_key
    from usdbrdf.settings import ConvertSettings

    assert ConvertSettings().keep_fallback is False
    with pytest.raises(InputError, match=r"^--keep-fallback: expected true or false, got 'yes'"):
        ConvertSettings(keep_fallback="yes")  # type: ignore[arg-type]
    assert parse_setting("keep_fallback", "yes", "m.txt:1") is True
    assert parse_setting("keep_fallback", "0", "m.txt:1") is False
    with pytest.raises(InputError, match=r"^m.txt:1: keep_fallback must be true or false, got 'maybe'"):
        parse_setting("keep_fallback", "maybe", "m.txt:1")
    sha = "0" * 64
    assert cache_key(sha, ConvertSettings(keep_fallback=True)) != cache_key(sha, ConvertSettings())


def test_a_fallback_only_asset_is_said_so_when_verified(tmp_path):
    """An asset written with its fallbacks only (no factored node) validates, and verify says why there is nothing
    factored to check, naming the material and the refusal."""
    import usdbrdf.usd as uu
    from usdbrdf.verify import verify

    written = uu.write_fallback_asset(tmp_path / "kept", "kept", "the factorization was refused: a test",
                                      preview={"diffuseColor": (0.5, 0.4, 0.3), "roughness": 0.4})
    assert written["fallback_only"] == "the factorization was refused: a test" and written["textures"] == []
    assert not uu.validate_asset(tmp_path / "kept" / "kept.usda").errors
    with pytest.raises(InputError, match=r"/kept/Looks/kept keeps its fallbacks only \(the factorization was "
                                         r"refused: a test\)"):
        verify(tmp_path / "kept", tmp_path / "v", size=32, frames=0)
    with pytest.raises(InputError, match="needs a UsdPreviewSurface or an OpenPBR network"):
        uu.write_fallback_asset(tmp_path / "none", "none", "why")
    assert not (tmp_path / "none").exists()
