"""`usdbrdf bench`: outputs of a tiny run, the Pareto front, resume after an interruption."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from usdbrdf.analytic import Lambert, Microfacet, as_measurement, sample_pairs
from usdbrdf.bench import runner
from usdbrdf.bench.report import pareto_front
from usdbrdf.bench.suites import BenchMaterial
from usdbrdf.formats import write_measurement


def _tiny_files(tmp_path):
    paths = []
    models = {"ggx": Microfacet(distribution="ggx", alpha_x=0.3, kd=(0.2, 0.2, 0.2)), "lambert": Lambert()}
    for k, (name, model) in enumerate(models.items()):
        wi, wo = sample_pairs(600, seed=k)
        p = tmp_path / f"{name}.npz"
        write_measurement(as_measurement(model, wi, wo), p)
        paths.append(p)
    return paths


@pytest.mark.slow
def test_bench_command_writes_every_output(tmp_path, run_cli):
    files = _tiny_files(tmp_path)
    out = tmp_path / "bench"
    code, stdout, stderr = run_cli("bench", *files, "--out", out, "--resolutions", "8,16",
                                   "--methods", "homomorphic,analytic", "--verify-size", "0", "--json")
    assert code == 0, stderr
    doc = json.loads(stdout)
    # 2 materials × (homomorphic at 2 resolutions + one analytic fit)
    assert doc["rows_run"] == 6 and doc["rows_skipped"] == 0
    for name in ("results.jsonl", "results.csv", "results.json", "report.md", "error_vs_fit_time.png",
                 "error_vs_texture_bytes.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6
    assert {r["material"] for r in rows} == {"ggx", "lambert"}
    homo = [r for r in rows if r["method"] == "homomorphic"]
    assert sorted(int(r["resolution"]) for r in homo) == [8, 8, 16, 16]
    for r in homo:
        # pqp: two R×R RGB maps of half floats
        assert int(r["texture_bytes"]) == 2 * int(r["resolution"]) ** 2 * 3 * 2
        assert float(r["test_log_rmse"]) >= 0 and float(r["train_log_rmse"]) >= 0
        assert r["status"] == "ok"
    # a Lambert material is exactly a product: every method fits it closely
    lam = [r for r in rows if r["material"] == "lambert"]
    assert all(float(r["test_log_rmse"]) < 1e-3 for r in lam)
    md = (out / "report.md").read_text()
    assert "| suite | method | layout | res | n |" in md  # the summary table's header
    for r in homo:  # and every row in the table of all rows
        assert md.count(f"| {r['material']} | homomorphic | pqp | {r['resolution']} |") == 1
    summary = json.loads((out / "results.json").read_text())
    assert len(summary["rows"]) == 6 and summary["machine"]["cpu_count"] >= 1


@pytest.mark.slow
def test_verified_rows_carry_their_write_and_verify_seconds(tmp_path, run_cli, gl):
    import time

    # the Lambertian file: pqp at 8² on 600 GGX samples diverges where the data is silent (scale 3.5e5), an
    # asset the writer refuses (a row with status "error")
    files = _tiny_files(tmp_path)[1:]
    out = tmp_path / "bench"
    t0 = time.perf_counter()
    code, _, stderr = run_cli("bench", *files, "--out", out, "--resolutions", "8", "--methods", "homomorphic",
                              "--verify-size", "32", "--frames", "1")
    wall = time.perf_counter() - t0
    assert code == 0, stderr
    with open(out / "results.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert row["status"] == "ok" and float(row["flip"]) >= 0
    # a verify of a 32² image and the asset write: each positive, both inside the command's own wall time
    assert 0 < float(row["verify_seconds"]) and 0 < json.loads((out / "results.jsonl").read_text())["write_seconds"]
    assert float(row["verify_seconds"]) + float(row["fit_seconds_cold"]) < wall
    assert row["convert_seconds"] == ""  # only auto rows run what convert runs


def test_pareto_front_hand_made():
    pts = [(1, 5), (2, 3), (3, 4), (4, 1), (2, 3), (5, 5), (float("nan"), 0.5), (4, 2)]
    # (3,4) is beaten by (2,3); (5,5) by everything left of it; (4,2) by (4,1); NaN is never on the front;
    # the duplicate (2,3) points do not dominate each other.
    assert pareto_front(pts) == [0, 1, 3, 4]
    assert pareto_front([]) == []
    assert pareto_front([(1.0, 1.0)]) == [0]
    assert pareto_front([(1, 2), (2, 1)]) == [0, 1]


def _materials(n=2, count=400):
    out = []
    for k in range(n):
        model = Microfacet(distribution="ggx", alpha_x=0.2 + 0.1 * k, kd=(0.1, 0.1, 0.1))
        train = as_measurement(model, *sample_pairs(count, seed=k))
        test = as_measurement(model, *sample_pairs(200, seed=50 + k))
        out.append(BenchMaterial(f"m{k}", "test", train, test))
    return out


def test_resume_skips_done_rows(tmp_path, monkeypatch):
    calls = []
    real = runner.factorize

    def counting(*args, **kwargs):
        calls.append(kwargs.get("resolution"))
        if stop["at"] is not None and len(calls) == stop["at"]:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    stop = {"at": None}
    monkeypatch.setattr(runner, "factorize", counting)
    mats = _materials()
    kw = dict(resolutions=(8, 16), methods=("homomorphic",), verify_size=0, backend="scipy")

    # Interrupted during the 4th fit. Fits: m0@8 cold + warm (2), m0@16 cold + warm (2) → the 4th fit is
    # m0@16's warm repeat, so exactly one row (m0@8) is complete when it stops.
    stop["at"] = 4
    with pytest.raises(KeyboardInterrupt):
        runner.run_bench(mats, tmp_path, **kw)
    lines = (tmp_path / runner.RESULTS_JSONL).read_text().splitlines()
    assert [json.loads(x)["key"] for x in lines] == ["m0|homomorphic|pqp|8"]

    # Restart (a new run keeps no memory of shapes): 3 rows left. m0@16: shape @16 new → cold + warm (2);
    # m1@8: shape @8 new in this run → 2; m1@16: shape seen → warm only (1). 5 fits in all.
    calls.clear()
    stop["at"] = None
    res = runner.run_bench(mats, tmp_path, **kw)
    assert res["skipped"] == 1 and len(res["new"]) == 3
    assert len(calls) == 5
    assert len(res["rows"]) == 4

    # A third run has nothing to do: no fit at all.
    calls.clear()
    res = runner.run_bench(mats, tmp_path, **kw)
    assert calls == [] and res["skipped"] == 4 and res["new"] == []

    # A torn last line (killed while writing) is ignored and its row run again.
    with open(tmp_path / runner.RESULTS_JSONL, "a") as f:
        f.write('{"key": "m1|homomorphic|pqp|16", "sta')
    rows = runner.load_rows(tmp_path / runner.RESULTS_JSONL)
    assert len(rows) == 4


def test_cold_and_warm_times(tmp_path):
    res = runner.run_bench(_materials(), tmp_path, resolutions=(8,), methods=("homomorphic",), verify_size=0,
                           backend="scipy")
    first, second = res["rows"]
    assert first["fit_seconds_cold"] is not None and first["fit_seconds_warm"] > 0
    assert second["fit_seconds_cold"] is None and second["fit_seconds_warm"] > 0


def test_configurations_skip_separable_above_32():
    configs, notes = runner.configurations(["homomorphic", "svd"], ["pqp"], [16, 64])
    assert [(c.method, c.resolution) for c in configs] == [("homomorphic", 16), ("homomorphic", 64), ("svd", 16)]
    assert any("svd" in n for n in notes)
    with pytest.raises(ValueError):
        runner.configurations(["nope"], ["pqp"], [8])


def test_errors_are_finite_numbers(tmp_path):
    res = runner.run_bench(_materials(1), tmp_path, resolutions=(8,), methods=("homomorphic",), verify_size=0,
                           backend="scipy")
    r = res["rows"][0]
    for k in ("test_log_rmse", "test_cos_nrmse", "train_log_rmse", "train_cos_nrmse"):
        assert math.isfinite(r[k]) and r[k] >= 0
    assert np.isfinite(r["fit_seconds_warm"])


def test_separable_baseline_rows_are_fitted_at_the_pqp_budget(tmp_path):
    res = runner.run_bench(_materials(1), tmp_path, resolutions=(8,), methods=("svd",), verify_size=0, backend="scipy")
    (row,) = res["rows"]
    assert row["status"] != "failed", row.get("error")
    # one term of two 8×8 RGB half-float maps: the texture budget of pqp at 8²
    assert row["texture_bytes"] == 2 * 8 * 8 * 3 * 2
    assert math.isfinite(row["test_log_rmse"])


def test_rank_agreement_is_spearman_over_rows_with_both_numbers():
    from usdbrdf.bench.report import rank_agreement

    rows = [{"status": "ok", "method": "lobes", "flip": f, "test_render_rmse": r, "test_log_rmse": -r,
             "test_cos_nrmse": c} for f, r, c in [(0.1, 1.0, 3.0), (0.2, 2.0, 1.0), (0.3, 3.0, 2.0), (0.4, 4.0, 4.0)]]
    rows.append({"status": "ok", "method": "lobes", "flip": None, "test_render_rmse": 9.0})  # no FLIP: left out
    rows.append({"status": "error", "method": "lobes", "flip": 0.0, "test_render_rmse": 9.0})
    agree = rank_agreement(rows)
    assert agree["test_render_rmse"] == {"spearman": pytest.approx(1.0), "rows": 4}
    assert agree["test_log_rmse"]["spearman"] == pytest.approx(-1.0)
    # ranks (3, 1, 2, 4) against (1, 2, 3, 4): ρ = 1 − 6 Σd² / (n (n² − 1)) = 1 − 6·6 / 60 = 0.4
    assert agree["test_cos_nrmse"]["spearman"] == pytest.approx(0.4)
    assert rank_agreement(rows, methods=["auto"])["test_render_rmse"] == {"spearman": None, "rows": 0}
