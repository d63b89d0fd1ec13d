"""`usdbrdf convert` end to end on a real RGL measurement and an analytic one."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

import usdbrdf.usd as uu  # registers the plugin before any schema use
from pxr import Sdf, Usd, UsdShade, UsdUtils

from usdbrdf import read
from usdbrdf.convert import asset_name_for, convert_measurement
from usdbrdf.factor.plan import recommended_layout
from usdbrdf.geometry import uniform_hemisphere


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def rgl_asset(tmp_path_factory, shared_data):
    src = shared_data / "rgl" / "acrylic_felt_green_rgb.bsdf"
    out = tmp_path_factory.mktemp("conv") / "felt"
    report = convert_measurement(src, out, layout="d+pgp", resolution=16, refine=False, usdz=True, lods=[8])
    return src, out, report


@pytest.mark.slow
def test_real_rgl_asset_validates_and_depends_on_exactly_its_textures(rgl_asset):
    src, out, report = rgl_asset
    layer = out / report.asset["layer"]
    assert report.fit.layout == "d+pgp"  # a sum of lobes: the additive diffuse body is authored too
    assert uu.validate_asset(layer).errors == []
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(layer)))
    written = sorted(str((out / t).resolve()) for t in report.asset["textures"])
    assert sorted(str(Path(a).resolve()) for a in assets) == written and not unresolved
    # every texture of both resolutions is on disk, nothing else but the output marker
    assert set(_tree(out)) == {report.asset["layer"], *report.asset["textures"], ".usdbrdf-output"}


@pytest.mark.slow
def test_surface_sources_and_read_back_agree_with_measurement_fit(rgl_asset):
    src, out, report = rgl_asset
    stage = Usd.Stage.Open(str(out / report.asset["layer"]))
    material = UsdShade.Material(stage.GetPrimAtPath(report.asset["material"]))
    assert material.ComputeSurfaceSource("usdbrdf")[0].GetIdAttr().Get() == "UsdBrdfFactoredSurface"
    assert material.ComputeSurfaceSource()[0].GetIdAttr().Get() == "UsdPreviewSurface"
    fac = uu.read_material_asset(out / report.asset["layer"])
    # the same fit in memory (fit_material is deterministic): the asset holds it to half-float precision
    from usdbrdf.factor.lobes import fit_material

    brdf = read(src)
    mem = fit_material(brdf, "d+pgp", 16, refine=False)
    m = brdf.valid
    a, b = fac.evaluate(brdf.wi[m], brdf.wo[m]), mem.evaluate(brdf.wi[m], brdf.wo[m])
    big = b > 1e-3 * b.max()
    assert np.max(np.abs(a[big] / b[big] - 1)) < 4e-3


@pytest.mark.slow
def test_usdz_resolves_its_textures(rgl_asset):
    _, out, report = rgl_asset
    usdz = Path(report.usdz)
    assert usdz.is_file() and uu.validate_asset(usdz).errors == []
    fac = uu.read_material_asset(usdz)
    assert set(fac.textures) == {"p", "g", "d"}


@pytest.mark.slow
def test_analytic_asset_is_deterministic_and_matches_the_model(tmp_path, run_cli):
    src = tmp_path / "ggx.npz"
    assert run_cli("synth", "ggx", "--param", "alpha=0.4", "--param", "kd=0.3",
                   "--samples", "20000", "--scheme", "random", "-o", src)[0] == 0
    a = convert_measurement(src, tmp_path / "a", resolution=16, refine=False)
    b = convert_measurement(src, tmp_path / "b", resolution=16, refine=False)
    assert _tree(tmp_path / "a") == _tree(tmp_path / "b")  # byte-identical
    # the NPZ records that the GGX model is isotropic: the isotropic layout, with or without the residual table
    # fitted to the scattered samples
    assert a.fit.layout in ("pgp", "pgp+t")
    fac = uu.read_material_asset(tmp_path / "a" / a.asset["layer"])
    from usdbrdf.analytic import make_model

    model = make_model("ggx", alpha=0.4, kd=0.3)
    wi, wo = uniform_hemisphere(4000, 1), uniform_hemisphere(4000, 2)
    from usdbrdf.metrics import log_rmse

    assert log_rmse(fac.evaluate(wi, wo), model(wi, wo), wi) < 0.1


@pytest.mark.slow
def test_cli_convert_json_report_and_bad_input(tmp_path, run_cli, shared_data):
    code, out, err = run_cli("convert", shared_data / "rgl" / "paper_white_rgb.bsdf", "-o", tmp_path / "pw",
                             "--resolution", "8", "--no-refine", "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["asset"]["resolution"] == 8 and report["preview"]["model"] == "preview"  # as Storm shades it
    # the keys the README's command reference documents
    assert set(report) == {"asset", "fit", "preview", "openpbr", "fallbacks", "color_space", "seconds"}  # no usdz
    assert report["fallbacks"] == ["preview", "openpbr"] and report["openpbr"]["render_rmse"] > 0
    assert {"source", "layout", "resolution", "samples", "valid_samples", "log_rmse", "cos_nrmse", "rel_rmse",
            "render_rmse", "fit_seconds", "wall_seconds", "iterations", "converged", "texture_bytes",
            "holdout_errors", "fit_samples", "judge", "selected_by", "candidates", "smoothness"} == set(report["fit"])
    assert report["fit"]["smoothness"] == pytest.approx(1e-8)  # dense data (an evaluator of its own): the default
    assert {"model", "inputs", "alpha", "log_rmse", "cos_nrmse", "rel_rmse"} <= set(report["preview"])
    assert "output" not in report["fit"]  # `usdbrdf fit` only
    bad = tmp_path / "bad.bsdf"
    bad.write_bytes(b"tensor_file\0garbage")
    code, _, err = run_cli("convert", bad, "-o", tmp_path / "x")
    assert code == 2 and "bad.bsdf" in err and not (tmp_path / "x").exists()
    code, _, err = run_cli("convert", shared_data / "rgl" / "paper_white_rgb.bsdf", "-o", tmp_path / "y", "--lods", "a,b")
    assert code == 2 and "--lods" in err


def test_asset_name_and_recommended_layout():
    assert asset_name_for("/x/3-blue.binary") == "m_3_blue"
    assert asset_name_for("paper white.bsdf") == "paper_white"
    from usdbrdf.factor.plan import DENSE_SAMPLES, recommended_resolution
    from usdbrdf.samples import MeasuredBrdf

    def measurement(n_valid, n, isotropic=True):
        wi = np.tile([[0.0, 0.0, 1.0]], (n, 1))
        valid = np.arange(n) < n_valid
        return MeasuredBrdf(wi=wi, wo=wi.copy(), values=np.ones((n, 3)), weights=np.ones(n), valid=valid,
                            isotropic=isotropic)

    assert recommended_layout(measurement(10, 10)) == "pgp"
    assert recommended_layout(measurement(10, 10, isotropic=False)) == "pqp"
    # dense (>= DENSE_SAMPLES valid samples, not samples) gets 64², sparse 32²
    assert recommended_resolution(measurement(DENSE_SAMPLES, DENSE_SAMPLES)) == 64
    assert recommended_resolution(measurement(DENSE_SAMPLES - 1, DENSE_SAMPLES + 5)) == 32


@pytest.mark.slow
def test_acescg_working_space_is_authored(tmp_path, shared_data):
    rep = convert_measurement(shared_data / "rgl" / "paper_white_rgb.bsdf", tmp_path / "aces",
                              resolution=8, refine=False, color_space="acescg")
    stage = Usd.Stage.Open(str(tmp_path / "aces" / rep.asset["layer"]))
    mat = stage.GetPrimAtPath(rep.asset["material"])
    assert mat.GetAttribute("usdbrdf:scaleColorSpace").Get() == "acescg"


@pytest.mark.slow
def test_a_goniometer_csv_is_chosen_on_held_out_samples_and_written_from_all_of_them(tmp_path, run_cli):
    """Scattered data: the report's held-out errors are the choice's (fitted on 80 %, which never saw the
    other 20 %), the asset's fit is the same settings fitted on every row of the file (``fit.refit``), and that
    refit predicts the held-out rows, which it saw, at least as well."""
    from dataclasses import replace

    from usdbrdf.analytic import Microfacet, as_measurement
    from usdbrdf.bench.sparse import PLANE8, gonio_pairs
    from usdbrdf.formats import write_measurement

    wi, wo = gonio_pairs(PLANE8, 180, seed=0)
    sparse = replace(as_measurement(Microfacet(alpha_x=0.25, f0=(0.7, 0.5, 0.3), kd=(0.1, 0.1, 0.15)), wi, wo),
                     evaluator=None)
    csv = write_measurement(sparse, tmp_path / "gonio.csv")
    code, out, err = run_cli("convert", csv, "-o", tmp_path / "g", "--resolution", "8", "--no-refine", "--json")
    assert code == 0, err
    fit = json.loads(out)["fit"]
    refit = fit["refit"]
    assert set(refit) == {"samples", "kept", "held_out", "choice_held_out_render_rmse",
                          "refit_render_rmse_on_those_samples"}
    assert refit["kept"] and refit["samples"] == len(wi) and f"all {len(wi)}" in fit["fit_samples"]
    assert fit["held_out"]["factored"]["render_rmse"] == pytest.approx(refit["choice_held_out_render_rmse"])
    assert fit["held_out"]["factored"]["samples"] == round(0.2 * len(wi)) and "seed 0" in refit["held_out"]
    assert refit["refit_render_rmse_on_those_samples"] <= refit["choice_held_out_render_rmse"]
