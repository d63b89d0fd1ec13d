"""Outputs never replace what the tool did not write (usdbrdf.atomic): refusals before any work, one line,
exit 2, every user file intact."""

import os
import shutil
from pathlib import Path

import pytest

from usdbrdf.atomic import OUTPUT_MARKER, atomic_dir, check_output_dir
from usdbrdf.errors import InputError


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
