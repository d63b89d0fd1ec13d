"""Batches: inputs from files, folders and manifests; a failed input never stops the others; local pool and Dask."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from usdbrdf.usd import read_material_asset

from usdbrdf.errors import InputError
from usdbrdf.pipeline import batch as bt

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "examples" / "data" / "paper_white_rgb.bsdf"
FELT = REPO / "examples" / "data" / "acrylic_felt_green_rgb.bsdf"


@pytest.fixture
def inputs(tmp_path) -> Path:
    """A folder with two real measurements (one nested), a corrupt one and a file that is no measurement."""
    root = tmp_path / "in"
    (root / "sub").mkdir(parents=True)
    shutil.copyfile(PAPER, root / "paper.bsdf")
    shutil.copyfile(FELT, root / "sub" / "felt.bsdf")
    (root / "broken.bsdf").write_bytes(b"tensor_file\0" + b"\x07" * 40)
    (root / "notes.md").write_text("not a measurement\n")
    return root


def test_collect_inputs_expands_folders_and_manifests(tmp_path, inputs):
    found = bt.collect_inputs([inputs])
    assert [p.path.name for p in found] == ["broken.bsdf", "paper.bsdf", "felt.bsdf"]
    (tmp_path / "list.txt").write_text("# comment\nin/paper.bsdf resolution=8 name=p8\n\nin/sub/felt.bsdf refine=no\n")
    txt = bt.collect_inputs([tmp_path / "list.txt"])
    assert [(i.path, i.settings) for i in txt] == [
        (tmp_path / "in/paper.bsdf", {"resolution": 8, "name": "p8"}),
        (tmp_path / "in/sub/felt.bsdf", {"refine": False}),
    ]
    (tmp_path / "list.json").write_text(json.dumps(
        {"defaults": {"layout": "pq"}, "inputs": ["in/paper.bsdf", {"path": "in/sub/felt.bsdf", "resolution": 16}]}
    ))
    js = bt.collect_inputs([tmp_path / "list.json"])
    assert [i.settings for i in js] == [{"layout": "pq"}, {"layout": "pq", "resolution": 16}]
    (tmp_path / "bad.txt").write_text("in/paper.bsdf colour=red\n")
    with pytest.raises(InputError, match=r"bad.txt:1: unknown setting 'colour'"):
        bt.collect_inputs([tmp_path / "bad.txt"])
    with pytest.raises(InputError, match="no measurement files"):
        bt.collect_inputs([tmp_path / "empty"] if (tmp_path / "empty").mkdir() is None else [])


@pytest.mark.slow
def test_a_corrupt_input_is_reported_and_the_others_finish(tmp_path, inputs, run_cli):
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("batch", inputs, tmp_path / "missing.bsdf", "-o", out, "--workers", "2",
                                   "--resolution", "16", "--no-refine", "--json")
    assert code == 1, stderr
    report = json.loads(stdout)
    assert report["executor"] == "processes x2"
    rows = {Path(r["input"]).name: r for r in report["results"]}
    assert (report["converted"], report["failed"]) == (2, 2)
    assert set(report) == {"output_dir", "cache_dir", "executor", "inputs", "converted", "reused", "failed",
                           "fallback", "results", "seconds"}  # the keys the README documents
    assert rows["paper.bsdf"]["status"] == rows["felt.bsdf"]["status"] == "converted"
    assert "broken.bsdf" in rows["broken.bsdf"]["error"]
    assert "no such file" in rows["missing.bsdf"]["error"]
    for name in ("paper", "felt"):
        assert (out / name / f"{name}.usda").is_file()
        layout = read_material_asset(out / name / f"{name}.usda").layout
        assert len(list((out / name / "textures").glob("*_r16.exr"))) == sum(not t.fixed for t in layout.textures) >= 2
    assert not (out / "broken").exists()

    # Rerun in-process: everything that worked comes from the cache; the summary table goes to stderr.
    code, stdout, stderr = run_cli("batch", inputs, "-o", out, "--workers", "1", "--resolution", "16", "--no-refine")
    assert code == 1
    assert "2 reused" in stderr and "1 failed" in stderr and stdout == ""


@pytest.mark.slow
def test_dask_cluster_converts_two_inputs(tmp_path, inputs):
    distributed = pytest.importorskip("dask.distributed")
    import usdbrdf.ggx_fit  # noqa: F401  (jaxopt's import-time warning meets pytest's filter here, not in a worker thread)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        report = bt.run_batch(
            [inputs / "paper.bsdf", inputs / "sub" / "felt.bsdf"], tmp_path / "out",
            scheduler=cluster.scheduler_address, defaults={"resolution": 16, "refine": False},
        )
    assert report.executor.startswith("dask ")
    assert [r["status"] for r in report.results] == ["converted", "converted"], report.results
    assert (tmp_path / "out" / "felt" / "felt.usda").is_file()


@pytest.mark.slow
def test_duplicate_names_get_suffixes_and_bad_settings_fail_alone(tmp_path, inputs):
    report = bt.run_batch(
        [bt.BatchInput(inputs / "paper.bsdf", {"resolution": 8}), bt.BatchInput(inputs / "paper.bsdf", {"resolution": 8}),
         bt.BatchInput(inputs / "paper.bsdf", {"layout": "nonsense"})],
        tmp_path / "out", workers=1, defaults={"refine": False},
    )
    names = [r["name"] for r in report.results]
    assert names == ["paper", "paper_2", "paper_3"]
    assert [r["status"] for r in report.results] == ["converted", "converted", "failed"]
    assert "nonsense" in report.results[2]["error"]
    assert (tmp_path / "out" / "paper_2" / "paper_2.usda").is_file()


@pytest.mark.slow
def test_a_damaged_cache_entry_is_converted_again(tmp_path, inputs):
    out = tmp_path / "out"
    first = bt.run_batch([inputs / "paper.bsdf"], out, workers=1, defaults={"resolution": 8, "refine": False})
    key = first.results[0]["key"]
    entry = out / ".cache" / key[:2] / key / "asset"
    next(entry.rglob("*.exr")).unlink()
    second = bt.run_batch([inputs / "paper.bsdf"], out, workers=1, defaults={"resolution": 8, "refine": False})
    assert second.results[0]["status"] == "converted"
    third = bt.run_batch([inputs / "paper.bsdf"], out, workers=1, defaults={"resolution": 8, "refine": False})
    assert third.results[0]["status"] == "reused"


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["truncated exr", "zeroed exr", "broken usda", "entry without asset",
                                    "entry.json not json"])
def test_every_damaged_entry_is_proved_bad_recomputed_and_said_so(tmp_path, inputs, damage):
    """The report's cache classes: a truncated or zeroed EXR and a broken cached .usda were reused (validate then
    failed, or every later scene died); an entry without its asset key failed the material instead of recomputing."""
    import json

    from usdbrdf.usd.validate import validate_asset

    out = tmp_path / "out"
    settings = {"resolution": 8, "refine": False}
    first = bt.run_batch([inputs / "paper.bsdf"], out, workers=1, defaults=settings)
    key = first.results[0]["key"]
    entry_dir = out / ".cache" / key[:2] / key
    exr = sorted((entry_dir / "asset" / "textures").glob("*_p_*.exr"))[0]
    if damage == "truncated exr":
        exr.write_bytes(exr.read_bytes()[:100])
    elif damage == "zeroed exr":
        exr.write_bytes(b"\0" * exr.stat().st_size)
    elif damage == "broken usda":
        next((entry_dir / "asset").glob("*.usda")).write_text("#usda 1.0\n(\n garbage", encoding="utf-8")
    else:
        meta = entry_dir / "entry.json"
        doc = json.loads(meta.read_text(encoding="utf-8"))
        doc.pop("asset")
        meta.write_text(json.dumps(doc) if damage == "entry without asset" else "{not json", encoding="utf-8")
    second = bt.run_batch([inputs / "paper.bsdf"], out, workers=1, defaults=settings)
    row = second.results[0]
    assert row["status"] == "converted" and "was damaged" in row["note"], row
    assert validate_asset(out / row["name"]).ok
    assert bt.run_batch([inputs / "paper.bsdf"], out, workers=1, defaults=settings).results[0]["status"] == "reused"


def test_temporaries_of_killed_conversions_are_removed_by_the_next(tmp_path):
    import subprocess
    import sys

    from usdbrdf.atomic import TEMP_OWNER, owner_line, remove_dead_temporaries

    ended = subprocess.Popen([sys.executable, "-c", "pass"])
    ended.wait()
    dead, alive, foreign = tmp_path / ".k1.abc.tmp", tmp_path / ".k2.def.tmp", tmp_path / ".k3.ghi.tmp"
    for d in (dead, alive, foreign):
        d.mkdir()
    host = owner_line().split()[0]
    (dead / TEMP_OWNER).write_text(f"{host} {ended.pid}\n", encoding="utf-8")
    (alive / TEMP_OWNER).write_text(owner_line(), encoding="utf-8")  # this process: alive
    remove_dead_temporaries(tmp_path)
    assert not dead.exists() and alive.exists() and foreign.exists()  # no owner file: not ours to remove
