"""The foundation commands end to end: info, sample, synth, and the bad-input contract."""

import json
import math

import numpy as np
import pytest

from conftest import RGL_FILES

from usdbrdf.formats import read_measurement


def test_info_json_on_real_rgl(run_cli, shared_data):
    code, out, _ = run_cli("info", shared_data / "rgl" / "paper_white_rgb.bsdf", "--json")
    assert code == 0
    facts = json.loads(out)
    assert facts["format"] == "rgl" and facts["samples"] == 8 * 32 * 32
    assert 0 < facts["valid_samples"] <= facts["samples"]
    assert facts["missing_samples"] == facts["samples"] - facts["valid_samples"]
    assert facts["channels"] == ["R", "G", "B"] and facts["isotropic"] is True
    # white paper reflects most of the light at normal incidence
    assert all(0.6 < a < 1.05 for a in facts["albedo_normal"])
    assert "Gauss-Legendre" in facts["albedo_method"]


@pytest.mark.parametrize("path", RGL_FILES, ids=lambda p: p.stem)
def test_info_human_readable_on_every_rgl_file(run_cli, path):
    code, _, err = run_cli("info", path)
    assert code == 0 and "albedo_normal" in err


def test_synth_merl_then_info_gives_lambert_albedo(run_cli, tmp_path):
    out = tmp_path / "lam.binary"
    code, _, err = run_cli("synth", "lambert", "--param", "albedo=0.25,0.5,0.75", "-o", out)
    assert code == 0, err
    code, text, _ = run_cli("info", out, "--json")
    facts = json.loads(text)
    assert facts["format"] == "merl" and facts["samples"] == 90 * 90 * 180
    # nearest-cell lookup of a constant is exact: albedo = rho
    assert np.allclose(facts["albedo_normal"], [0.25, 0.5, 0.75], rtol=1e-6)


def test_synth_scattered_and_sample_round_trip(run_cli, tmp_path):
    data = tmp_path / "ggx.npz"
    code, _, err = run_cli("synth", "ggx", "--param", "alpha=0.4", "--samples", "4000", "--scheme", "random", "-o", data)
    assert code == 0, err
    brdf = read_measurement(data)
    assert brdf.count == 4000
    pairs = tmp_path / "pairs.csv"
    wi, wo = brdf.wi[:50], brdf.wo[:50]
    header = "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z\n"
    pairs.write_text(header + "\n".join(",".join(repr(float(x)) for x in np.r_[a, b]) for a, b in zip(wi, wo)) + "\n")
    out = tmp_path / "values.csv"
    code, _, err = run_cli("sample", data, "--at", pairs, "-o", out)
    assert code == 0, err
    back = read_measurement(out)
    # at the sample points themselves the interpolation is exact (no kernel predicts these dense samples 5 %
    # better than IDW, which is kept)
    assert np.allclose(back.values, np.maximum(brdf.values[:50], 0), rtol=1e-9)


def test_sample_uses_the_format_evaluator(run_cli, tmp_path, shared_data):
    src = shared_data / "rgl" / "acrylic_felt_green_rgb.bsdf"
    t = math.radians(30)
    pairs = tmp_path / "pairs.csv"
    pairs.write_text(
        "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z\n"
        f"{math.sin(t)},0,{math.cos(t)},{-math.sin(t)},0,{math.cos(t)}\n"
        f"{math.sin(t)},0,{math.cos(t)},0,{math.sin(t)},{math.cos(t)}\n"
    )
    out = tmp_path / "v.csv"
    assert run_cli("sample", src, "--at", pairs, "-o", out)[0] == 0
    got = read_measurement(out).values
    brdf = read_measurement(src)
    wi, wo = read_measurement(out).wi, read_measurement(out).wo
    assert np.allclose(got, brdf.evaluate(wi, wo))
    assert np.all(got > 0)


@pytest.mark.parametrize("content", [b"", b"\x01\x02\x03", b"\x5a\x00\x00\x00" * 3 + b"\x00" * 40])
def test_bad_input_is_one_line_exit_2(run_cli, tmp_path, content):
    bad = tmp_path / "broken.binary"
    bad.write_bytes(content)
    code, out, err = run_cli("info", bad)
    assert code == 2
    assert "Traceback" not in err and str(bad) in err.replace("\n", "")


def test_missing_file_and_unknown_model(run_cli, tmp_path):
    code, _, err = run_cli("info", tmp_path / "nope.bsdf")
    assert code == 2 and "no such file" in err
    code, _, err = run_cli("synth", "gxx", "-o", tmp_path / "a.csv")
    assert code == 2 and "ggx" in err
    code, _, err = run_cli("synth", "ggx", "--param", "alpha", "-o", tmp_path / "a.csv")
    assert code == 2 and "KEY=VALUE" in err
