"""Outputs never replace what the tool did not write (usdbrdf.atomic): refusals before any work, one line,
exit 2, every user file intact."""

import json
import os
import socket
import shutil
from pathlib import Path

import pytest

from usdbrdf.atomic import OUTPUT_MARKER, atomic_dir, check_output_dir
from usdbrdf.errors import InputError, UsdBrdfError

PAPER_FILE = Path(__file__).resolve().parents[1] / "examples" / "data" / "paper_white_rgb.bsdf"


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_atomic_dir_marks_its_folder_and_replaces_only_marked_or_empty_ones(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("1")
    assert (out / OUTPUT_MARKER).is_file() and (out / "a.txt").read_text() == "1"
    with atomic_dir(out) as tmp:  # a previous output: replaced whole
        (tmp / "b.txt").write_text("2")
    assert not (out / "a.txt").exists() and (out / "b.txt").read_text() == "2"
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_dir(empty) as tmp:  # an empty folder: taken
        (tmp / "c.txt").write_text("3")
    assert (empty / "c.txt").exists()


@pytest.mark.parametrize("kind", ["user folder", "file", "symlink", "cwd", "parent of cwd"])
def test_check_output_dir_refuses_what_the_tool_did_not_write(tmp_path, kind, monkeypatch):
    target = tmp_path / "target"
    if kind == "user folder":
        target.mkdir()
        (target / "notes.txt").write_text("mine")
    elif kind == "file":
        target.write_text("keep")
    elif kind == "symlink":
        (tmp_path / "real").mkdir()
        target.symlink_to(tmp_path / "real")
    elif kind in ("cwd", "parent of cwd"):
        (target / OUTPUT_MARKER).parent.mkdir(parents=True)
        (target / OUTPUT_MARKER).write_text("")  # even a marked folder: never the folder the user stands in
        (target / "sub").mkdir()
        monkeypatch.chdir(target if kind == "cwd" else target / "sub")
    before = _tree(tmp_path)
    with pytest.raises(InputError, match="target"):
        check_output_dir(target)
    with pytest.raises(InputError):
        with atomic_dir(target) as tmp:
            (tmp / "x").write_text("new")
    assert _tree(tmp_path) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".target")]  # no temporary left


@pytest.mark.slow
def test_convert_refuses_a_user_folder_an_input_inside_and_keeps_every_file(tmp_path, run_cli):
    from usdbrdf.formats.merl import write_merl
    from usdbrdf.analytic import Lambert

    own = tmp_path / "own"
    own.mkdir()
    src = own / "m.binary"
    write_merl(Lambert(albedo=(0.5, 0.5, 0.5)), src)
    (own / "notes.txt").write_text("n")
    before = _tree(tmp_path)
    code, out, err = run_cli("convert", src, "-o", own, "--layout", "pgp", "--resolution", "8", "--no-refine")
    assert code == 2 and "did not write" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert _tree(tmp_path) == before
    # a previous output that holds the input: refused too, the input kept
    out_dir = tmp_path / "asset"
    code, _, err = run_cli("convert", src, "-o", out_dir, "--layout", "pgp", "--resolution", "8", "--no-refine")
    assert code == 0 and (out_dir / OUTPUT_MARKER).is_file()
    shutil.copy(src, out_dir / "m.binary")
    code, _, err = run_cli("convert", out_dir / "m.binary", "-o", out_dir, "--layout", "pgp", "--resolution", "8",
                           "--no-refine")
    assert code == 2 and "holds the input" in err and (out_dir / "m.binary").is_file()
    # onto an existing file: refused, the file kept
    keep = tmp_path / "f.txt"
    keep.write_text("keep")
    code, _, err = run_cli("convert", src, "-o", keep, "--layout", "pgp", "--resolution", "8", "--no-refine")
    assert code == 2 and keep.read_text() == "keep" and not (tmp_path / ".f.txt.old").exists()


def test_usdz_name_keeps_the_whole_folder_name(tmp_path):
    from usdbrdf.convert import usdz_path_for

    assert usdz_path_for(tmp_path / "o_v1.2") == tmp_path / "o_v1.2.usdz"
    assert usdz_path_for(Path("out/paper_white")) == Path("out/paper_white.usdz")
    assert os.sep not in usdz_path_for(Path("a")).name


def test_error_lines_print_paths_literally_and_os_errors_are_one_line(tmp_path, run_cli):
    odd = tmp_path / "[bold]x[/bold].binary"  # not a file: the error names it as typed
    code, _, err = run_cli("info", odd)
    assert code == 2 and "[bold]x[/bold].binary" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    if os.geteuid() != 0:  # root writes anywhere: the permission case needs an ordinary user
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        code, _, err = run_cli("synth", "lambert", "-o", locked / "sub" / "l.binary")
        assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_verify_refuses_a_non_finite_max_flip(tmp_path):
    from usdbrdf.verify import verify

    with pytest.raises(InputError, match="max_flip must be a finite number"):
        verify(tmp_path / "missing.usda", max_flip=float("nan"))


def test_a_killed_swap_is_recovered_and_dead_writers_temporaries_are_removed(tmp_path):
    from usdbrdf.atomic import TEMP_OWNER

    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("old")
    # what a kill between the two renames of the fallback swap leaves: only .out.old and a temporary
    os.rename(out, tmp_path / ".out.old")
    dead = subprocess_pid_that_ended()
    stale = tmp_path / ".out.abc123.tmp"
    stale.mkdir()
    (stale / TEMP_OWNER).write_text(f"{socket.gethostname()} {dead}\n")
    (stale / "half.txt").write_text("half")
    alive = tmp_path / ".out.live.tmp"  # a writer that still runs (this process's parent): kept
    alive.mkdir()
    (alive / TEMP_OWNER).write_text(f"{socket.gethostname()} {os.getppid()}\n")
    foreign = tmp_path / ".out.user.tmp"  # no owner line: not the tool's, kept
    foreign.mkdir()
    (foreign / "mine.txt").write_text("mine")
    with atomic_dir(out) as tmp:
        assert (out / "a.txt").read_text() == "old"  # put back before the new output is made
        (tmp / "b.txt").write_text("new")
    assert (out / "b.txt").read_text() == "new" and not (out / "a.txt").exists()
    assert not (out / TEMP_OWNER).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.live.tmp", ".out.user.tmp", "out"]
    assert (foreign / "mine.txt").read_text() == "mine"


def subprocess_pid_that_ended() -> int:
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_swap_is_one_exchange_where_the_system_has_it(tmp_path):
    from usdbrdf.atomic import _exchange

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("from a")
    (b / "y").write_text("from b")
    if not _exchange(a, b):
        pytest.skip("no renameat2(RENAME_EXCHANGE) on this system: the two-rename fallback is used")
    assert (b / "x").read_text() == "from a" and (a / "y").read_text() == "from b"


def test_outputs_follow_the_umask_not_the_private_modes_of_temporaries(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_dir(tmp_path / "out") as tmp:
            (tmp / "sub").mkdir()
            (tmp / "sub" / "f.txt").write_text("x")
    finally:
        os.umask(old)
    mode = lambda p: p.stat().st_mode & 0o777  # noqa: E731
    assert mode(tmp_path / "out") == 0o755 and mode(tmp_path / "out" / "sub") == 0o755
    assert mode(tmp_path / "out" / "sub" / "f.txt") == 0o644 and mode(tmp_path / "out" / OUTPUT_MARKER) == 0o644


def _scene(tmp_path: Path) -> Path:
    from test_scene import PAPER, _three_material_scene

    return _three_material_scene(tmp_path / "scene" / "scene.usda", str(PAPER))


@pytest.mark.slow
def test_scene_keeps_user_folders_and_never_follows_a_materials_link(tmp_path, run_cli):
    scene = _scene(tmp_path)
    fast = ("--resolution", "16", "--no-refine")
    # a folder the tool did not write as -o: refused before any work
    user = tmp_path / "so_user"
    (user / "materials" / "mine").mkdir(parents=True)
    (user / "materials" / "mine" / "l.usda").write_text("#usda 1.0\n")
    before = _tree(tmp_path)
    code, _, err = run_cli("scene", scene, "-o", user, *fast)
    assert code == 2 and "did not write" in err and len(err.strip().splitlines()) == 1
    assert _tree(tmp_path) == before
    # materials/ as a link out of DIR: refused, the linked folder untouched
    ext = tmp_path / "ext"
    (ext / "keep").mkdir(parents=True)
    (ext / "keep" / "k.txt").write_text("k")
    linked = tmp_path / "so_link"
    linked.mkdir()
    (linked / OUTPUT_MARKER).write_text("")  # even in a previous output
    (linked / "materials").symlink_to(ext)
    code, _, err = run_cli("scene", scene, "-o", linked, *fast)
    assert code == 2 and "materials" in err and (ext / "keep" / "k.txt").read_text() == "k"
    assert sorted(p.name for p in ext.rglob("*")) == ["k.txt", "keep"]
    # a folder a user adds inside a previous output's materials/: kept by the next run
    out = tmp_path / "so"
    code, _, err = run_cli("scene", scene, "-o", out, *fast)
    assert code == 0, err
    (out / "materials" / "mine").mkdir()
    (out / "materials" / "mine" / "l.usda").write_text("#usda 1.0\n")
    code, _, err = run_cli("scene", scene, "-o", out, "--resolution", "8", "--no-refine")
    assert code == 0, err
    assert (out / "materials" / "mine" / "l.usda").read_text() == "#usda 1.0\n"
    report = json.loads((out / "report.json").read_text())
    assert len(report["removed_material_folders"]) == 1 and "mine" not in report["removed_material_folders"]


def test_verify_refuses_a_file_or_user_folder_as_its_output_before_rendering(tmp_path, run_cli):
    keep = tmp_path / "f.txt"
    keep.write_text("keep")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.json").write_text("{}")
    for target in (keep, mine):
        code, _, err = run_cli("verify", tmp_path / "missing.usda", "-o", target)
        assert code == 2 and len(err.strip().splitlines()) == 1 and str(target.name) in err
    assert keep.read_text() == "keep" and (mine / "report.json").read_text() == "{}"


@pytest.mark.parametrize("table", ["2000,2000,2000", "1025,2,2", "400,400,400"])
def test_verify_table_is_bounded(table):
    from usdbrdf.cli.verify import parse_table

    with pytest.raises(InputError, match="at most"):
        parse_table(table)
    assert parse_table("90,90,180") == (90, 90, 180)


def test_scene_measurement_authored_as_a_string_is_one_failed_row(tmp_path):
    from test_scene import one_material_scene
    from usdbrdf.pipeline import scene as sc

    path = one_material_scene(tmp_path / "s.usda", '  custom string usdbrdf:measurement = "./paper.bsdf"')
    report = sc.convert_scene(path, tmp_path / "out", resolution=8, refine=False)
    row = report.materials[0]
    assert report.failed == 1 and row["status"] == "failed" and "must be an asset path" in row["reason"]


def test_an_overlong_name_is_refused_before_the_fit(tmp_path, run_cli):
    code, _, err = run_cli("convert", PAPER_FILE, "-o", tmp_path / "o", "--name", "a" * 300)
    assert code == 2 and "at most 96" in err and not (tmp_path / "o").exists()
    from usdbrdf.convert import asset_name_for

    assert len(asset_name_for(tmp_path / ("b" * 200 + ".bsdf"))) <= 96


def _npz_with_channels(path: Path, n: int) -> Path:
    import numpy as np

    wi = np.tile([0.0, 0.0, 1.0], (10, 1))
    np.savez(path, wi=wi, wo=wi, f=np.ones((10, n)))
    return path


@pytest.mark.parametrize("case", ["empty -o", "fit -o a folder", "sample --at missing", "npz with 7 channels",
                                  "npy renamed npz", "scene -o a file", "verify --size 8192", "convert --lods 8,99999",
                                  "bare command", "unknown flag", "exr with bad metadata"])
def test_each_reproducer_is_one_line_and_exit_2(tmp_path, run_cli, case):
    """The hostile-user reproducers not covered elsewhere: one line on stderr, exit 2, no traceback."""
    import numpy as np

    keep = tmp_path / "keep.txt"
    keep.write_text("keep")
    if case == "empty -o":
        args = ("convert", PAPER_FILE, "-o", "")
    elif case == "fit -o a folder":
        (tmp_path / "d").mkdir()
        args = ("fit", PAPER_FILE, "-o", tmp_path / "d")
    elif case == "sample --at missing":
        args = ("sample", PAPER_FILE, "--at", tmp_path / "nope.csv", "-o", tmp_path / "s.csv")
    elif case == "npz with 7 channels":
        args = ("info", _npz_with_channels(tmp_path / "c7.npz", 7))
    elif case == "npy renamed npz":
        np.save(tmp_path / "a.npy", np.zeros(3))
        os.replace(tmp_path / "a.npy", tmp_path / "a.npz")
        args = ("info", tmp_path / "a.npz")
    elif case == "scene -o a file":
        from test_scene import _three_material_scene

        args = ("scene", _three_material_scene(tmp_path / "sc" / "s.usda", str(PAPER_FILE)), "-o", keep)
    elif case == "verify --size 8192":
        args = ("verify", tmp_path / "a.usda", "--size", "8192")
    elif case == "convert --lods 8,99999":
        args = ("convert", PAPER_FILE, "-o", tmp_path / "o", "--lods", "8,99999")
    elif case == "bare command":
        args = ("convert",)
    elif case == "unknown flag":
        args = ("info", PAPER_FILE, "--bogus")
    else:
        import OpenImageIO as oiio

        from usdbrdf.textures import read_factor_texture

        spec = oiio.ImageSpec(4, 4, 3, oiio.FLOAT)
        spec.attribute("usdbrdf:metadata", "{not json")
        buf = oiio.ImageBuf(spec)
        buf.set_pixels(oiio.ROI(), np.ones((4, 4, 3), np.float32))
        assert buf.write(str(tmp_path / "t.exr"))
        with pytest.raises(UsdBrdfError, match="not JSON"):
            read_factor_texture(tmp_path / "t.exr")
        return
    code, _, err = run_cli(*args)
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert keep.read_text() == "keep"


def test_a_run_that_cannot_fit_in_memory_is_refused_before_it_starts(tmp_path, run_cli, monkeypatch):
    import usdbrdf.memory as mem
    from usdbrdf.factor import FitPlan

    def largest_map_texels(layout, resolution):
        return FitPlan.of(layout=layout, resolution=resolution).largest_map_texels()

    # the estimate grows with the texels of the largest candidate: 1024² auto needs far more than 32² auto
    assert largest_map_texels("auto", 1024) == 1024 ** 2 * 3  # d+pgep: p, g and e maps
    assert mem.estimate_peak_bytes(largest_map_texels("auto", 1024)) > 16 * mem.estimate_peak_bytes(
        largest_map_texels("auto", None))
    monkeypatch.setattr(mem, "available_bytes", lambda: 1 << 30)  # a machine with 1 GiB free
    out = tmp_path / "o"
    code, _, err = run_cli("convert", PAPER_FILE, "-o", out, "--resolution", "512")
    assert code == 2 and "GiB of memory" in err and len(err.strip().splitlines()) == 1 and not out.exists()
    code, _, err = run_cli("fit", PAPER_FILE, "-o", tmp_path / "f.npz", "--resolution", "512")
    assert code == 2 and "GiB of memory" in err and not (tmp_path / "f.npz").exists()
