"""The stiff suite: every generated hostile case behaves as written next to it in usdbrdf.bench.suites.

The bounds live here, apart from the code they judge: each is the largest allowed value of a held-out error
(:func:`usdbrdf.metrics.brdf_errors`) or of a result entry of :func:`run_stiff_case`, set from measured values
with a margin of roughly 1.5×; they say how well the method can do at the case's resolution.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from usdbrdf.bench.suites import STIFF_CASES, quantize_8bit, run_stiff_case, stiff_case
from usdbrdf.textures import DOME_TABLE_FORMAT, HALF_MAX, TextureError, read_factor_texture, write_factor_texture

#: case → metric → largest allowed value; ``read_back_max_rel_diff`` is 2e-3 (half precision) where not given
STIFF_BOUNDS: dict[str, dict[str, float]] = {
    "near_mirror": {"log_rmse": 3.5, "max_output_ratio": 1.5},
    "dynamic_range": {"log_rmse": 0.8, "read_back_max_rel_diff": 0.25},
    "black": {"log_rmse": 1e-12, "cos_nrmse": 1e-12},
    "zero_channel": {"log_rmse": 0.05, "cos_nrmse": 0.45},
    "merl_third_missing": {"log_rmse": 0.08},
    "nan_masked": {"log_rmse": 0.06, "cos_nrmse": 1.0},
    "negative_26pct": {"log_rmse": 0.25, "read_back_max_rel_diff": 0.02},
    "negative_26pct_floor": {"log_rmse": 0.003, "cos_nrmse": 0.5},
    "grazing_only": {"log_rmse": 0.1},
    "anisotropy_1_50": {"log_rmse": 0.3},
    "fewer_than_500": {"log_rmse": 0.05, "cos_nrmse": 0.45},
    "half_overflow": {"log_rmse": 1e-3},
    "quantize_8bit": {"half_log_rmse_increase": 1e-3},
}

_NONFINITE_TEXT = re.compile(r"(?<![A-Za-z_])(nan|inf|-inf)(?![A-Za-z_])", re.IGNORECASE)


def _files_free_of_nan(asset_dir):
    """Every texture read back is finite and the factor textures within half range (the dome table is float);
    no layer text holds a NaN/Inf literal."""
    from pathlib import Path

    files = list(Path(asset_dir).rglob("*"))
    assert any(f.suffix == ".exr" for f in files)
    for f in files:
        if f.suffix == ".exr":
            texels, meta = read_factor_texture(f)
            assert np.all(np.isfinite(texels)), f
            assert meta.get("format") == DOME_TABLE_FORMAT or np.abs(texels).max() <= HALF_MAX, f
        elif f.suffix == ".usda":
            assert not _NONFINITE_TEXT.search(f.read_text()), f


def test_every_fitted_case_has_bounds_and_no_bound_is_stale():
    assert set(STIFF_BOUNDS) == {c.name for c in STIFF_CASES if c.kind != "refuse"}


@pytest.mark.slow
@pytest.mark.parametrize("case", STIFF_CASES, ids=[c.name for c in STIFF_CASES])
def test_stiff_case(case, tmp_path):
    if case.kind == "refuse":
        with pytest.raises(case.error, match=re.escape(case.match)):
            case.build()
        return
    bounds = STIFF_BOUNDS[case.name]  # every case that fits has its bounds here
    r = run_stiff_case(case, tmp_path)
    assert r["outcome"] == "fitted"
    assert r["finite"], "non-finite texel, scale or output"
    assert r["files_finite"], "a written texture or the model read back holds NaN/Inf"
    _files_free_of_nan(r["asset_dir"])
    assert r["min_texel"] >= 0
    for key, bound in bounds.items():
        value = r["errors"][key] if key in r["errors"] else r[key]
        assert value <= bound, f"{case.name}: {key} = {value} > {bound}"
    # the asset evaluates as the fitted model did, to half precision, unless the case states a wider bound
    assert r["read_back_max_rel_diff"] <= bounds.get("read_back_max_rel_diff", 2e-3)


def test_black_material_is_exactly_zero(tmp_path):
    r = run_stiff_case(stiff_case("black"), tmp_path)
    assert r["dead_channels"] == ["R", "G", "B"]
    assert r["max_abs_output"] == 0.0


@pytest.mark.slow
def test_zero_channel_stays_zero(tmp_path):
    r = run_stiff_case(stiff_case("zero_channel"), tmp_path)
    assert r["dead_channels"] == ["G"]
    r_max, g_max, b_max = r["max_abs_output_per_channel"]
    assert g_max == 0.0 and r_max > 0 and b_max > 0


@pytest.mark.slow
def test_half_overflow_rescaled_never_clamped(tmp_path):
    case = stiff_case("half_overflow")
    r = run_stiff_case(case, tmp_path)
    # the model's values are ~1e9/π: far beyond half range, yet the asset reproduces them
    assert r["max_abs_output"] > 1e3 * HALF_MAX
    assert r["errors_read_back"]["log_rmse"] <= 1e-3
    assert r["read_back_max_rel_diff"] <= 2e-3
    # writing such texels unscaled is refused, not clamped
    big = np.full((4, 4, 3), 1e9 / math.pi)
    with pytest.raises(TextureError, match="half-float range"):
        write_factor_texture(tmp_path / "big.exr", big)


@pytest.mark.slow
def test_quantize_8bit_costs_more_than_half(tmp_path):
    r = run_stiff_case(stiff_case("quantize_8bit"), tmp_path)
    assert 0 <= abs(r["half_log_rmse_increase"]) <= 1e-3
    assert r["8bit_linear_log_rmse_increase"] > abs(r["half_log_rmse_increase"])


def test_quantize_8bit_levels():
    t = np.linspace(0.0, 2.0, 48).reshape(4, 4, 3)
    q = quantize_8bit(t)
    hi = t.reshape(-1, 3).max(axis=0)
    levels = q.reshape(-1, 3) / hi * 255.0
    assert np.allclose(levels, np.round(levels))
    assert np.max(np.abs(q - t)) <= hi.max() / 255.0 / 2 + 1e-12


# --- sparse goniometer cases (usdbrdf.bench.sparse) ---------------------------------------------------------

#: case → largest allowed factored FLIP against the dense truth (verify --truth, 128², the default scene).
#: 0.10 where the method reaches it; above, the measured value with a margin (benchmarks/bench_sparse.py prints
#: the table: from 1,440 in-plane samples a glossy paint with 10 % noise renders at 0.147 and a colour-shifting
#: lacquer at 0.154, each with the residual table fitted to its samples and closer to its truth than any
#: interpolant of the same samples; one incidence cannot show the others).
SPARSE_FLIP_BOUNDS = {"paper_plane8": 0.10, "felt_plane8": 0.10, "vch_plane8": 0.10, "cc_plane8": 0.18,
                      "vch_plane8_noise": 0.17, "paper_plane8_noise": 0.10, "ggx_range": 0.10, "felt_single": 0.27,
                      "paper_grazing": 0.10}


def test_every_sparse_case_with_a_truth_has_a_bound():
    from usdbrdf.bench.sparse import SPARSE_CASES

    assert set(SPARSE_FLIP_BOUNDS) == {c.name for c in SPARSE_CASES if c.dense_truth}


@pytest.mark.slow
@pytest.mark.parametrize("name", [c.name for c in __import__("usdbrdf.bench.sparse", fromlist=["x"]).SPARSE_CASES])
def test_sparse_case(name, tmp_path, shared_data):
    """Converted with defaults as a user would: written (never refused), valid, every texture scale within half
    range, the factored material closer than its fallback on the held-out samples (render-weighted) and,
    where a dense truth exists, in its render (FLIP) within the case's bound."""
    from usdbrdf.bench.sparse import run_sparse_case, sparse_case

    r = run_sparse_case(sparse_case(name), tmp_path, shared_data)
    assert r["outcome"] == "converted", r.get("error")
    assert r["valid"], "validate refuses what convert wrote"
    assert 2.0 ** -14 <= r["scale_min"] <= r["scale_max"] <= HALF_MAX
    held = r["held_out"]
    assert held["factored"]["render_rmse"] < held["fallback"]["render_rmse"]
    assert len(held["factored"]["per_channel"]) == r["channels"] and "seed 0" in held["samples"]
    _files_free_of_nan(tmp_path / name)
    if name in SPARSE_FLIP_BOUNDS:
        assert r["flip_factored"] <= SPARSE_FLIP_BOUNDS[name], r
        if name != "paper_plane8_noise":  # near-Lambertian paper under 10 % noise: the fallback renders closer
            assert r["flip_factored"] < r["flip_fallback"], r


@pytest.mark.slow
def test_a_spectral_sparse_run_converts(tmp_path, shared_data):
    """The reported files are spectral (31 bands, 400–700 nm): the sparse paper run written with s400 … s700
    columns (each sample's green value as a flat spectrum) converts to RGB (colour-science) as the RGB run
    does, judged on its held-out samples."""
    from usdbrdf.bench.sparse import build_sparse, sparse_case
    from usdbrdf.convert import convert_measurement

    sparse, _ = build_sparse(sparse_case("paper_plane8"), shared_data)
    bands = np.arange(400, 701, 10)
    header = ",".join(["wi_x", "wi_y", "wi_z", "wo_x", "wo_y", "wo_z"] + [f"s{b}" for b in bands])
    rows = np.concatenate([sparse.wi, sparse.wo, np.repeat(sparse.values[:, 1:2], len(bands), axis=1)], axis=1)
    path = tmp_path / "spectral.csv"
    path.write_text(header + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in rows) + "\n")
    report = convert_measurement(path, tmp_path / "asset")
    held = report.fit.held_out
    assert held is not None and held["factored"]["render_rmse"] < held["fallback"]["render_rmse"]
    assert len(held["factored"]["per_channel"]) == 3
    # a flat spectrum is grey: the three channels of the fit agree
    fac = __import__("usdbrdf.usd", fromlist=["x"]).read_material_asset(tmp_path / "asset" / report.asset["layer"])
    from usdbrdf.geometry import uniform_hemisphere

    v = fac.evaluate(uniform_hemisphere(500, 1), uniform_hemisphere(500, 2))
    assert np.allclose(v[:, 0], v[:, 2], rtol=0.05, atol=1e-4)
