"""`usdbrdf bench [INPUTS ...] --out DIR`: error against run time of the factorization and its baselines."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError
from ..progress import count_progress
from .app import app, console, emit_json

__all__ = ["bench", "parse_list"]

SUITES = ("abc-merl", "rgl", "stiff")


def parse_list(text: str | None, cast=str) -> list:
    """"a,b,c" → [cast(a), cast(b), cast(c)] (empty items dropped)."""
    if text is None:
        return []
    try:
        return [cast(x.strip()) for x in str(text).split(",") if x.strip()]
    except ValueError as exc:
        raise InputError(f"cannot parse {text!r}: {exc}") from exc


def check_bench_options(resolutions: list, layouts: list, methods: list, backend: str, suite: str | None,
                        materials: str | None) -> None:
    """Every option of ``bench`` checked before any work (one line, exit 2), so a typo never runs the default bench."""
    from ..bench.runner import METHODS
    from ..factor.layouts import MAX_RESOLUTION, get_layout
    from ..factor.solve import check_backend

    if not resolutions or any(not 2 <= r <= MAX_RESOLUTION for r in resolutions):
        raise InputError(f"--resolutions: expected integers in [2, {MAX_RESOLUTION}], got {resolutions}")
    if not layouts:
        raise InputError("--layouts: expected at least one layout")
    for lay in layouts:
        try:
            get_layout(lay)
        except InputError as exc:
            raise InputError(f"--layouts: {exc}") from None
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown:
        raise InputError(f"--methods: expected some of {', '.join(METHODS)}, got {methods}")
    check_backend(backend, "--backend")
    if materials is not None:
        if suite != "abc-merl":
            raise InputError("--materials: applies to --suite abc-merl only")
        text = materials.strip()
        if text.lstrip("+-").isdigit() and int(text) < 1:
            raise InputError(f"--materials: expected a count >= 1 or material names, got {materials!r}")


def _stiff_rows(out: Path, progress) -> tuple[list[dict], list[str]]:
    from ..bench.suites import run_stiff_case, stiff_suite

    rows = []
    cases = stiff_suite()
    for k, case in enumerate(cases):
        progress(k, len(cases), case.name)
        try:
            r = run_stiff_case(case, out / "stiff_assets")
        except Exception as exc:  # report, do not stop
            r = {"case": case.name, "outcome": "error", "message": f"{type(exc).__name__}: {exc}"}
        rows.append(r)
    progress(len(cases), len(cases), "done")
    return rows, []


@app.command()
def bench(
    inputs: list[Path] = typer.Argument(None, help="Measurement files to benchmark (any format); none: use --suite."),
    out: Path = typer.Option(..., "--out", help="Output folder (results.jsonl, results.csv/json, report.md, plots)."),
    resolutions: str = typer.Option("16,32,64,128", "--resolutions", help="Comma-separated texture resolutions."),
    layouts: str = typer.Option("pqp", "--layouts", help="Comma-separated factor layouts (pqp, pq, pgp)."),
    methods: str = typer.Option("homomorphic,refined,svd,nmf,analytic", "--methods",
                                help="Comma-separated methods: homomorphic, homomorphic-lowfloor, refined, svd, nmf, analytic, "
                                     "lobes (the sums of lobes), auto (convert's default)."),
    suite: str = typer.Option(None, "--suite", help="Built-in suite: abc-merl, rgl or stiff."),
    materials: str = typer.Option(None, "--materials",
                                  help="abc-merl: a count N (the first N of the documented subset) or comma-separated names."),
    samples: int = typer.Option(20_000, "--samples", min=10, help="Training samples per material (abc-merl: MERL cells; files: a cap)."),
    verify_size: int = typer.Option(64, "--verify-size", min=0, help="Verifier image size (0: no image-space errors)."),
    frames: int = typer.Option(5, "--frames", min=0, help="Frames timed per shader by the verifier."),
    backend: str = typer.Option("auto", "--backend", help="Linear solver backend: auto, jax or scipy."),
    docs: Path = typer.Option(None, "--docs", help="Regenerate docs/accuracy.md and docs/factorization.md into this folder "
                                                  "(runs the documented suites; other options ignored)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
) -> None:
    """Benchmark fit time, texture bytes, BRDF- and image-space error of every method; resumable."""
    from ..bench.report import summarize, write_json, write_outputs
    from ..bench.runner import run_bench
    if docs is not None:
        from ..bench.make_docs import make_docs

        with count_progress(enabled=not as_json) as progress:
            result = make_docs(docs, work=out, progress=progress)
        if as_json:
            emit_json(result)
        else:
            console.print(f"wrote {', '.join(result['written'])}")
        return

    if suite is not None and suite not in SUITES:
        raise InputError(f"--suite: expected one of {', '.join(SUITES)}, got {suite!r}")
    check_bench_options(parse_list(resolutions, int), parse_list(layouts), parse_list(methods), backend, suite,
                        materials)
    if not inputs and suite is None:
        raise InputError("give measurement files or --suite abc-merl|rgl|stiff")
    out.mkdir(parents=True, exist_ok=True)

    if suite == "stiff":
        with count_progress(enabled=not as_json) as progress:
            rows, notes = _stiff_rows(out, progress)
        write_json({"cases": rows}, out / "stiff.json")
        if as_json:
            emit_json({"stiff": rows})
        else:
            for r in rows:
                console.print(f"{r['case']:<22} {r['outcome']}")
        return

    from ..bench.suites import abc_merl_suite, file_suite, rgl_files

    mats = []
    if inputs:
        mats += file_suite(inputs, samples=samples)
    if suite == "abc-merl":
        mats += abc_merl_suite(materials, samples=samples)
    elif suite == "rgl":
        files = rgl_files()
        if not files:
            raise InputError("no RGL files found (set USDBRDF_SHARED_DATA)")
        mats += file_suite(files, samples=samples, group="rgl")
    with count_progress(enabled=not as_json) as progress:
        result = run_bench(mats, out, parse_list(resolutions, int), parse_list(layouts), parse_list(methods),
                           verify_size=verify_size, frames=frames, backend=backend, suite=suite or "files",
                           progress=progress)
    files = write_outputs(result["rows"], out, result["notes"], title=f"Benchmark: {suite or 'files'}")
    summary = summarize(result["rows"])
    if as_json:
        emit_json({"summary": summary, "notes": result["notes"], "files": files, "rows_run": len(result["new"]),
                   "rows_skipped": result["skipped"]})
    else:
        for n in result["notes"]:
            console.print(f"note: {n}")
        console.print(f"{len(result['new'])} rows run, {result['skipped']} already done → {files['markdown']}")
