"""Fuzz: damaged and hostile inputs end in one clear error (exit 2 from the CLI), never a traceback, and a
kill -9 at any moment of ``convert`` or ``scene`` leaves DIR as it was or as the finished run writes it.

Run with ``-s`` to print the counts (cases, clear errors, accepted, tracebacks, files lost).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usdbrdf.errors import UsdBrdfError
from usdbrdf.formats import read_measurement

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "examples" / "data" / "paper_white_rgb.bsdf"
COUNTS: dict[str, int] = {"cases": 0, "clear errors": 0, "accepted": 0, "tracebacks": 0, "files lost": 0}


def _seeds(root: Path) -> dict[str, bytes]:
    """One small valid file per format (RGL from examples/, the rest written here)."""
    from usdbrdf.analytic import Lambert
    from usdbrdf.formats.merl import write_merl
    from usdbrdf.formats.scattered import write_scattered_csv, write_scattered_npz

    rng = np.random.default_rng(0)
    wi = rng.normal(size=(40, 3))
    wi[:, 2] = np.abs(wi[:, 2]) + 0.1
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo = wi[::-1].copy()
    values = rng.uniform(0.05, 1.0, (40, 3))
    write_scattered_csv(root / "s.csv", wi, wo, values, ("R", "G", "B"))
    write_scattered_npz(root / "s.npz", wi, wo, values, ("R", "G", "B"))
    write_merl(Lambert(albedo=(0.5, 0.5, 0.5)), root / "m.binary")
    seeds = {name: (root / name).read_bytes() for name in ("s.csv", "s.npz", "m.binary")}
    seeds["p.bsdf"] = PAPER.read_bytes()
    alta = REPO.parent / "shared" / "data" / "alta" / "retro-gray-tape.dat"
    if alta.is_file():
        seeds["t.dat"] = alta.read_bytes()
    return seeds


def _mutations(data: bytes, rng: np.random.Generator):
    """(label, bytes): truncations, flipped header bytes, zeroed and 0xff headers, trailing garbage."""
    n = len(data)
    for cut in sorted({0, 1, 11, 12, 100, n // 3, n // 2, n - 1}):
        if cut < n:
            yield f"truncated at {cut}", data[:cut]
    for k in range(6):
        b = bytearray(data)
        for pos in rng.integers(0, min(n, 512), 4):
            b[pos] = int(rng.integers(0, 256))
        yield f"header bytes flipped #{k}", bytes(b)
    yield "zeroed header", bytes(64) + data[64:]
    yield "0xff header", b"\xff" * 64 + data[64:]
    yield "trailing garbage", data + rng.integers(0, 256, 333, dtype=np.uint8).tobytes()


def _classify(path: Path) -> str:
    COUNTS["cases"] += 1
    try:
        read_measurement(path)
    except (UsdBrdfError, OSError):
        COUNTS["clear errors"] += 1
        return "clear"
    except Exception:  # noqa: BLE001  (what the test is looking for)
        COUNTS["tracebacks"] += 1
        return "traceback"
    COUNTS["accepted"] += 1
    return "accepted"


@pytest.mark.slow
def test_damaged_files_of_every_format_are_refused_with_a_clear_error(tmp_path, run_cli):
    rng = np.random.default_rng(7)
    (tmp_path / "seeds").mkdir()
    seeds = _seeds(tmp_path / "seeds")
    crashes = []
    cli_checked = 0
    for name, data in seeds.items():
        for k, (label, mutated) in enumerate(_mutations(data, rng)):
            path = tmp_path / f"case{k}_{name}"
            path.write_bytes(mutated)
            outcome = _classify(path)
            if outcome == "traceback":
                crashes.append(f"{name}: {label}")
            if outcome == "clear" and k % 4 == 0:  # the CLI prints the same error as one line, exit 2
                code, _, err = run_cli("info", path)
                assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, (label, err)
                cli_checked += 1
            path.unlink()
    assert not crashes, crashes
    assert cli_checked >= 10


@pytest.mark.parametrize("kind", ["fifo", "device", "folder", "symlink to a device", "empty"])
def test_what_is_not_a_measurement_file_is_refused_without_reading(tmp_path, kind):
    path = tmp_path / "x.bsdf"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "device":
        path = Path("/dev/zero")
    elif kind == "folder":
        path.mkdir()
    elif kind == "symlink to a device":
        path.symlink_to("/dev/zero")
    else:
        path.write_bytes(b"")
    t0 = time.perf_counter()
    assert _classify(path) == "clear"
    assert time.perf_counter() - t0 < 5  # refused, not read


_FIELD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "x", "nan", "-inf", "1e999", "-1", "0", " ", '"1"', "1,2"]),
    st.integers(-10, 10).map(str),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    header=st.sampled_from(["wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b", "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,value",
                            "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,s400,s500,s600,s700",
                            "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,s400,s450,s500,s550,s600,s650", "wi_x,wi_y,wo_x", ""]),
    rows=st.lists(st.lists(_FIELD, min_size=0, max_size=11), min_size=0, max_size=12),
)
def test_any_csv_text_is_read_or_refused_with_a_clear_error(tmp_path, header, rows):
    path = tmp_path / "h.csv"
    path.write_text(header + "\n" + "\n".join(",".join(r) for r in rows) + "\n", encoding="utf-8")
    assert _classify(path) != "traceback"


# --- kills ------------------------------------------------------------------------------------------


def _tree_digest(root: Path) -> str:
    """Digest of a folder's relative names and bytes ("" when it does not exist)."""
    if not root.exists():
        return ""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(str(p.relative_to(root)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def _scene_digest(root: Path) -> str:
    """A scene output's state: its root layer and the material folders it references, byte for byte, each
    referenced folder complete. (report.json, written last, records run times and is left out.)"""
    import re

    layer = root / "scene.usda"
    if not layer.is_file():
        return ""
    text = layer.read_text(encoding="utf-8")
    h = hashlib.sha256(text.encode())
    for folder in sorted(set(re.findall(r"@\./(materials/[^/@]+)/", text))):
        assert (root / folder / ".usdbrdf-output").is_file(), f"{folder}: referenced but incomplete"
        h.update(_tree_digest(root / folder).encode())
    return h.hexdigest()


def _cli(*args) -> list[str]:
    return [sys.executable, "-c", "import sys; from usdbrdf.cli import main; main(sys.argv[1:])", *map(str, args)]


def _run(args, cwd) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(_cli(*args), cwd=cwd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return time.perf_counter() - t0


def _kill_at(args, cwd, delay: float) -> None:
    proc = subprocess.Popen(_cli(*args), cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


@pytest.mark.slow
@pytest.mark.parametrize("command", ["convert", "scene"])
def test_a_kill_at_any_moment_leaves_dir_old_or_new(tmp_path, command):
    """Kill -9 at spread moments of a run that replaces a previous output: DIR is always the old output or
    the new one (byte for byte), nothing beside it but the tool's own temporaries, which the next run removes."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("the user's file")
    if command == "convert":
        src = work / "paper.bsdf"
        shutil.copy(PAPER, src)
        # judged on held-out samples, where pgp at 16² unrefined is closer than its fallback (at 8² or 32² it is
        # refused); the new output differs in its layer format
        old_args = ["convert", src, "-o", "out", "--layout", "pgp", "--resolution", "16", "--no-refine", "--judge",
                    "held-out"]
        new_args = old_args + ["--usd-format", "usdc"]
        out = work / "out"
    else:
        from test_scene import _three_material_scene

        scene = _three_material_scene(work / "scene" / "scene.usda", str(PAPER))
        old_args = ["scene", scene, "-o", "so", "--resolution", "8", "--no-refine"]
        new_args = ["scene", scene, "-o", "so", "--resolution", "16", "--no-refine"]
        out = work / "so"
    digest = _tree_digest if command == "convert" else _scene_digest
    _run(old_args, work)
    old = digest(out)
    saved = tmp_path / "old_output"
    shutil.copytree(out, saved, symlinks=True)
    full = _run(new_args, work)  # the duration of a replacing run, for the kill moments
    new = digest(out)
    assert old != new
    for f in (0.2, 0.5, 0.75, 0.9, 1.0):
        if digest(out) != old:  # back to the old output
            shutil.rmtree(out)
            shutil.copytree(saved, out, symlinks=True)
        _kill_at(new_args, work, f * full)
        COUNTS["cases"] += 1
        state = digest(out)
        lost = not (work / "mine.txt").is_file()
        COUNTS["files lost"] += int(lost or state not in (old, new))
        assert state in (old, new), f"killed at {f:.0%} of {full:.1f} s: DIR is neither the old nor the new output"
        assert not lost
        strays = [p.name for p in work.iterdir() if p.name not in ("mine.txt", out.name, "paper.bsdf", "scene")]
        assert all(s.startswith(f".{out.name}.") for s in strays), strays
    _run(new_args, work)  # the next run removes what the killed ones left
    if command == "convert":
        assert sorted(p.name for p in work.iterdir()) == sorted(["mine.txt", "out", "paper.bsdf"])
    assert digest(out) == new


@pytest.mark.parametrize("bands, ok", [((500, 600), False), ((300, 900), False),
                                       ((100, 110, 120, 130, 140, 150), False),
                                       ((400, 450, 500, 550, 600, 650, 700), True)])
def test_spectral_csv_needs_six_bands_in_the_visible_range(tmp_path, bands, ok):
    path = tmp_path / "spec.csv"
    header = "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z," + ",".join(f"s{b}" for b in bands)
    rows = [f"0,0,1,{x:.3f},0,{(1 - x * x) ** 0.5:.6f}," + ",".join("0.2" for _ in bands) for x in (0.0, 0.1, 0.2)]
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    assert _classify(path) == ("accepted" if ok else "clear")


def test_print_counts():
    """Last in the file: the counts of the cases above (``pytest -s`` shows them)."""
    print("\nfuzz counts: " + ", ".join(f"{k} {v}" for k, v in COUNTS.items()))
    assert COUNTS["tracebacks"] == 0 and COUNTS["files lost"] == 0


# --- every option at hostile values: exit 0 with an asset that validates, or one line and exit 2 --------------

_HOSTILE = st.sampled_from(["0", "-1", "1e308", "nan", "inf", "-inf", "", "bogus", "999999999999", "2", "1", "8"])
_CONVERT_OPTIONS = ["--resolution", "--smoothness", "--budget", "--layout", "--color-space", "--usd-format",
                    "--judge", "--format", "--lods", "--name"]


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(option=st.sampled_from(_CONVERT_OPTIONS), value=_HOSTILE)
def test_any_convert_option_value_converts_to_a_valid_asset_or_is_one_line(tmp_path_factory, run_cli, option, value):
    from usdbrdf.usd.validate import validate_asset

    root = tmp_path_factory.mktemp("opt")
    src = root / "s.csv"
    src.write_bytes(_seeds(tmp_path_factory.mktemp("seed"))["s.csv"])
    before = src.read_bytes()
    fixed = {"--layout": "pqp", "--resolution": "8", "--judge": "held-out"}
    fixed.pop(option, None)
    args = ["convert", src, "-o", root / "out", "--no-refine", *[x for kv in fixed.items() for x in kv], option, value]
    code, out, err = run_cli(*args)
    COUNTS["cases"] += 1
    assert "Traceback" not in out + err, err
    assert src.read_bytes() == before
    assert sorted(p.name for p in root.iterdir()) in (["s.csv"], ["out", "s.csv"])  # nothing beside DIR
    if code == 0:
        COUNTS["accepted"] += 1
        assert validate_asset(root / "out").ok
    else:
        COUNTS["clear errors"] += 1
        lines = err.strip().splitlines()  # progress lines of the work done before a late refusal come first
        assert code == 2 and lines[-1].startswith("usdbrdf: error: ") and sum(
            ln.startswith("usdbrdf: error") for ln in lines) == 1, err
        assert option in lines[-1] or "s.csv" in lines[-1] or "'--" in lines[-1], err
        assert not (root / "out").exists()
