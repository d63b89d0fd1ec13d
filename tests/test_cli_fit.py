"""`usdbrdf fit`: report keys, layouts, refinement, auto, the saved factorization, and the one plan it shares
with `convert`."""

import json

import numpy as np
import pytest

from usdbrdf.analytic import make_model
from usdbrdf.factor import Factorization
from usdbrdf.geometry import uniform_hemisphere
from usdbrdf.metrics import log_rmse

REPORT_KEYS = {"log_rmse", "cos_nrmse", "rel_rmse", "fit_seconds", "samples", "valid_samples", "layout", "resolution"}
QUICK = ("--no-refine", "--judge", "held-out")


@pytest.fixture(scope="module")
def ggx_file(tmp_path_factory):
    from usdbrdf.cli import main

    path = tmp_path_factory.mktemp("fit") / "ggx.npz"
    with pytest.raises(SystemExit) as exc:
        main(["synth", "ggx", "--param", "alpha=0.35", "--param", "kd=0.2", "--samples", "30000",
              "--scheme", "random", "-o", str(path)])
    assert exc.value.code in (0, None)
    return path


def test_fit_json_report_and_saved_factorization(run_cli, ggx_file, tmp_path):
    out = tmp_path / "f.npz"
    code, text, err = run_cli("fit", ggx_file, "-o", out, "--layout", "pqp", "--resolution", "16", *QUICK, "--json")
    assert code == 0, err
    report = json.loads(text)
    assert REPORT_KEYS <= set(report)
    assert report["layout"] == "pqp" and report["resolution"] == 16 and report["samples"] == 30000
    fac = Factorization.load(out)
    # the saved factorization reproduces the model it was fitted to (independent evaluation)
    model = make_model("ggx", alpha=0.35, kd=0.2)
    wi, wo = uniform_hemisphere(5000, 3), uniform_hemisphere(5000, 4)
    assert log_rmse(fac.evaluate(wi, wo), model(wi, wo), wi) < 0.1


@pytest.mark.slow
def test_refine_reports_before_and_after(run_cli, ggx_file, tmp_path):
    code, text, err = run_cli("fit", ggx_file, "-o", tmp_path / "r.npz", "--layout", "pqp+s", "--resolution", "16",
                              "--refine", "--loss", "cos", "--judge", "held-out", "--json")
    assert code == 0, err
    ref = json.loads(text)["refine"]
    assert ref["loss"] == "cos"
    # kept only where the held-out render error falls, and measured on the held-out samples either way
    after, before = ref["errors_after"]["render_rmse"], ref["errors_before"]["render_rmse"]
    assert ref["accepted"] == (after < before)


@pytest.mark.slow
def test_auto_stays_within_budget_and_lists_candidates(run_cli, ggx_file, tmp_path):
    code, text, err = run_cli("fit", ggx_file, "-o", tmp_path / "a.npz", "--layout", "auto", "--budget", "13000",
                              *QUICK, "--json")
    assert code == 0, err
    report = json.loads(text)
    assert report["texture_bytes"] <= 13000
    assert sum(c["selected"] for c in report["candidates"]) == 1
    assert all(c["texture_bytes"] <= 13000 for c in report["candidates"] if c["fitted"])
    # 13000 bytes hold the two-map candidates at 32² (d+pgp: 12,288 + 384 bytes) but not the three-map ones
    # (18,816); scattered samples try every candidate at 8² and 16² too
    fitted = {(c["layout"], c["resolution"]) for c in report["candidates"] if c["fitted"]}
    at32 = {layout for layout, r in fitted if r == 32}
    assert at32 == {"d+pgp", "pgp"} and ("d+pgep", 16) in fitted and ("d+pgep", 8) in fitted


def test_fit_bad_options(run_cli, ggx_file, tmp_path):
    assert run_cli("fit", ggx_file, "-o", tmp_path / "x.json")[0] == 2
    code, _, err = run_cli("fit", ggx_file, "-o", tmp_path / "x.npz", "--layout", "nope")
    assert code == 2 and "nope" in err
    code, _, err = run_cli("fit", ggx_file, "-o", tmp_path / "x.npz", "--layout", "pgp", "--resolution", "32",
                           "--budget", "1000")
    assert code == 2 and "--budget 1000: layout pgp at 32² takes 12288 texture bytes" in err, err


@pytest.mark.slow
def test_fit_and_convert_make_the_same_factorization_through_one_plan(run_cli, ggx_file, tmp_path):
    """`fit --layout X` and `convert --layout X` with the same settings: the same textures and scales (the asset
    stores them in half float, so the factorization's own half-float rounding is the tolerance)."""
    from usdbrdf.factor.lobes import as_stored
    from usdbrdf.usd import read_material_asset

    for layout in ("d+pgp", "pgp"):
        args = ("--layout", layout, "--resolution", "16", "--judge", "held-out")
        code, _, err = run_cli("fit", ggx_file, "-o", tmp_path / f"{layout}.npz", *args)
        assert code == 0, err
        code, _, err = run_cli("convert", ggx_file, "-o", tmp_path / layout, *args)
        assert code == 0, err
        fitted = as_stored(Factorization.load(tmp_path / f"{layout}.npz"))
        written = read_material_asset(next((tmp_path / layout).glob("*.usda")))
        assert written.layout.name == fitted.layout.name == layout
        assert set(written.textures) == set(fitted.textures)
        # compare the products texel by texel: each texture times its scale share is gauge-free
        wi, wo = uniform_hemisphere(4000, 5), uniform_hemisphere(4000, 6)
        a, b = fitted.evaluate(wi, wo), written.evaluate(wi, wo)
        np.testing.assert_allclose(b, a, rtol=2e-3, atol=1e-6 * float(np.abs(a).max()))
        assert fitted.settings["refine"] is True and written.settings.get("refine", True) is True
