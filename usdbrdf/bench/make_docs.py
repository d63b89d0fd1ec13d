"""Regenerate docs/accuracy.md, docs/factorization.md and docs/figures/ with one command.

    .venv/bin/python -m usdbrdf.bench.make_docs            # or: usdbrdf bench --docs docs --out build/bench-docs

It runs, resuming from ``build/bench-docs`` (each suite's results.jsonl) when interrupted:

1. the ABC-MERL suite on :data:`usdbrdf.bench.suites.ABC_MERL_SUBSET` (20 materials: diffuse, plastics and
   paints, metals), 20,000 MERL cells each for training and 5,000 other cells held out: homomorphic
   ``pqp`` at 32/64/128 with the default floor and with floor 1e-8 (verified at 64² px), the GGX fit, and
   on every other material, at 32 (the budget the n⁴ separable matrix allows), SVD, NMF (100 sweeps) and —
   when it imports — the refined factorization;
2. the four RGL measurements (80 % train / 20 % held out): the same methods;
3. the stiff suite (:data:`usdbrdf.bench.suites.STIFF_CASES`).

On the 2-core machine of the documentation it took 29 minutes (ABC-MERL 24, RGL 5, stiff < 1): more than
the 15 minutes aimed at. About half of the ABC-MERL time is SVD and NMF at 32² (25–40 s a fit, 10
materials); ``--no-rgl`` saves 5 minutes.
"""

from __future__ import annotations

import argparse
import math
import re
import time
from pathlib import Path

from .plots import plot_all
from .report import (RANKED_ERRORS, fmt, machine_info, machine_markdown, markdown_table, rank_agreement, summarize,
                     summary_table, write_outputs)
from .runner import fill_analytic_render, load_rows, run_bench
from .suites import ABC_MERL_SUBSET, abc_merl_suite, file_suite, rgl_files, run_stiff_case, stiff_suite

__all__ = ["make_docs", "main", "COMMAND"]

COMMAND = ".venv/bin/python -m usdbrdf.bench.make_docs"
ABC_SAMPLES = 20_000
RESOLUTIONS = (32, 64, 128)
VERIFY_SIZE = 64


def _quiet(done, total, label):
    pass


#: HALS sweeps of the NMF baseline in the documented run (the library default is 300; NMF at 32² took
#: 20-50 s per material with it here, most of the run's time, and its error changed in the third digit).
NMF_ITERATIONS = 100


def _run_suite(mats, work: Path, progress, suite: str, baseline_mats=None) -> tuple[list[dict], list[str]]:
    notes = []
    r1 = run_bench(mats, work, RESOLUTIONS, ("pqp",), ("homomorphic", "homomorphic-lowfloor", "analytic"), verify_size=VERIFY_SIZE,
                   suite=suite, progress=progress)
    notes += r1["notes"]
    r2 = run_bench(mats if baseline_mats is None else baseline_mats, work, (32,), ("pqp",), ("refined", "svd", "nmf"),
                   verify_size=VERIFY_SIZE, suite=suite, progress=progress, nmf_iterations=NMF_ITERATIONS)
    notes += r2["notes"]
    r3 = run_bench(mats if baseline_mats is None else baseline_mats, work, (32,), (), ("lobes", "auto"),
                   verify_size=VERIFY_SIZE, suite=suite, progress=progress)
    notes += r3["notes"]
    rows = load_rows(work / "results.jsonl")
    fill_analytic_render(rows)
    return rows, notes


def _rows_for(rows, material, method, res=None):
    for r in rows:
        if r["material"] == material and r["method"] == method and (res is None or r["resolution"] == res) \
                and r.get("status") == "ok":
            return r
    return None


def factorization_table(rows: list[dict], materials: list[str]) -> str:
    """Per material: held-out log_rmse / cos_nrmse of pqp 32/64/128, SVD, NMF (32) and GGX, and fit seconds."""
    header = ["material"]
    cols = [("homomorphic", 32, "pqp 32"), ("homomorphic", 64, "pqp 64"), ("homomorphic", 128, "pqp 128"),
            ("homomorphic-lowfloor", 32, "pqp 32 floor 1e-8"), ("homomorphic-lowfloor", 64, "pqp 64 floor 1e-8"),
            ("homomorphic-lowfloor", 128, "pqp 128 floor 1e-8"),
            ("refined", 32, "refined 32"), ("svd", 32, "SVD 32"), ("nmf", 32, "NMF 32"), ("analytic", 0, "GGX")]
    present = [c for c in cols if any(r["method"] == c[0] for r in rows)]
    for _, _, label in present:
        header.append(f"{label} log / cos")
    for _, _, label in present:
        header.append(f"{label} s")
    body = []
    for m in materials:
        line, secs = [m], []
        for method, res, _ in present:
            r = _rows_for(rows, m, method, res)
            line.append("–" if r is None else f"{fmt(r['test_log_rmse'], 3)} / {fmt(r['test_cos_nrmse'], 3)}")
            secs.append("–" if r is None else fmt(r.get("fit_seconds_warm"), 2))
        body.append(line + secs)
    return markdown_table(header, body)


def faithful_table(rows: list[dict], materials: list[str]) -> str:
    """Per material: rendered FLIP of the plain product, each sum of lobes, the ``convert`` default (with the
    layout it chose, its convert seconds and verify seconds) and the UsdPreviewSurface fallback (the GGX
    fit), with held-out render_rmse."""
    from .runner import LOBE_LAYOUTS

    cols = [("homomorphic", "pqp", 64, "pqp 64")] + [("lobes", lay, 32, f"{lay} 32") for lay in LOBE_LAYOUTS] + [
        ("auto", "auto", 0, "convert default")]
    header = ["material"] + [f"{c[3]} FLIP / render_rmse" for c in cols] + [
        "chosen by convert", "convert s / verify s", "fallback FLIP"]
    body = []
    for m in materials:
        line = [m]
        for method, layout, res, _ in cols:
            r = next((x for x in rows if x["material"] == m and x["method"] == method and x["layout"] == layout
                      and x["resolution"] == res and x.get("status") == "ok"), None)
            line.append("–" if r is None else f"{fmt(r.get('flip'), 3)} / {fmt(r.get('test_render_rmse'), 3)}")
        auto = _rows_for(rows, m, "auto")
        line.append("–" if auto is None else str(auto.get("chosen_layout", "–")))
        line.append("–" if auto is None else f"{fmt(auto.get('convert_seconds'), 3)} / {fmt(auto.get('verify_seconds'), 3)}")
        line.append("–" if auto is None else fmt(auto.get("flip_fallback"), 3))
        if any(c != "–" for c in line[1:-3]):
            body.append(line)
    return markdown_table(header, body)


def rank_table(suites: dict[str, list[dict]]) -> str:
    """Spearman ρ of each BRDF-space error against the rendered FLIP, per suite (:func:`rank_agreement`)."""
    header = ["suite", "rows"] + [f"ρ({k.removeprefix('test_')}, FLIP)" for k in RANKED_ERRORS]
    body = []
    for name, rows in suites.items():
        agree = rank_agreement(rows)
        body.append([name, str(max(a["rows"] for a in agree.values()))] +
                    [fmt(agree[k]["spearman"], 3) for k in RANKED_ERRORS])
    return markdown_table(header, body)


def stiff_table(results: list[dict]) -> str:
    header = ["case", "expected behaviour", "outcome", "held-out log_rmse", "cos_nrmse", "files finite", "fit s"]
    body = []
    for r in results:
        e = r.get("errors", {})
        out = r.get("outcome", "")
        if out == "refused":
            message = re.sub(r"(?:/[^\s:/]+)+/([^/\s:]+)", r"\1", r.get("message", ""))  # file names, not temp dirs
            out = f"refused: {r.get('error_type')}: {message[:80]}"
        extra = ""
        if r.get("kind") == "quantize":
            extra = (f" (log_rmse +{fmt(r.get('half_log_rmse_increase'), 2)} half, "
                     f"+{fmt(r.get('8bit_linear_log_rmse_increase'), 2)} 8-bit linear; cos_nrmse "
                     f"+{fmt(r.get('half_cos_nrmse_increase'), 2)} half, +{fmt(r.get('8bit_linear_cos_nrmse_increase'), 2)} 8-bit)")
        if r.get("kind") == "half":
            extra = f" (max texel × scale {fmt(r.get('max_texel_product'), 3)}; read back max rel. diff {fmt(r.get('read_back_max_rel_diff'), 2)})"
        if r.get("kind") == "refuse" and r.get("as_promised"):
            extra = " (as promised)"
        body.append([r["case"], r.get("expected", "").replace("|", "/"), out + extra, e.get("log_rmse"), e.get("cos_nrmse"),
                     str(r.get("files_finite", "–")), r.get("fit_seconds")])
    return markdown_table(header, body)


def headlines(rows: list[dict]) -> list[str]:
    """Bullet lines computed from the rows: medians per resolution, the best method, the floor effect."""
    summ = summarize(rows)
    out = []

    def line(method):
        ss = [x for x in summ if x["method"] == method]
        if not ss:
            return None
        parts = [f"{x['resolution'] or ''}²: median {fmt(x['median_log_rmse'], 3)} (worst {fmt(x['worst_log_rmse'], 3)}), "
                 f"fit {fmt(x['median_fit_seconds'], 2)} s, FLIP {fmt(x['median_flip'], 3)}, "
                 f"{fmt(x['median_render_ms'], 3)} ms" if x["resolution"] else
                 f"median {fmt(x['median_log_rmse'], 3)} (worst {fmt(x['worst_log_rmse'], 3)}), fit "
                 f"{fmt(x['median_fit_seconds'], 2)} s, FLIP {fmt(x['median_flip'], 3)}, {fmt(x['median_render_ms'], 3)} ms"
                 for x in ss]
        return f"**{method}** held-out log_rmse — " + "; ".join(parts) + "."

    for m in ("homomorphic", "homomorphic-lowfloor", "refined", "svd", "nmf", "analytic"):
        text = line(m)
        if text:
            out.append(text)
    ok = [x for x in summ if not math.isnan(x["median_log_rmse"])]
    if ok:
        best = min(ok, key=lambda x: x["median_log_rmse"])
        label = " ".join(str(x) for x in (best["method"], best["layout"] if best["layout"] not in ("-", "hd") else "",
                                           best["resolution"] or "") if x)
        out.append(f"Lowest median held-out log_rmse: {label} ({fmt(best['median_log_rmse'], 3)}).")
    return out


def _figs(rows, fig_dir: Path, prefix: str, title: str) -> dict:
    return {k: f"figures/{v}" for k, v in plot_all(rows, fig_dir, prefix=prefix, title=title).items()}


def make_docs(docs_dir: str | Path = "docs", work: str | Path | None = None, progress=None,
              materials=None, abc_samples: int = ABC_SAMPLES, rgl=True) -> dict:
    """Run the documented suites and write accuracy.md, factorization.md and figures/ into ``docs_dir``."""
    progress = progress or _quiet
    docs_dir = Path(docs_dir)
    work = Path(work) if work is not None else Path("build") / "bench-docs"
    fig_dir = docs_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    names: list[str] = list(materials or ABC_MERL_SUBSET)

    import json

    seconds_file = work / "seconds.json"
    seconds = json.loads(seconds_file.read_text()) if seconds_file.exists() else {}
    work.mkdir(parents=True, exist_ok=True)
    seconds["invocations"] = int(seconds.get("invocations", 0)) + 1

    def account(suite: str, elapsed: float, accumulate: bool = True) -> None:
        """Wall seconds spent on each suite, summed over the invocations that resumed it."""
        seconds[suite] = (seconds.get(suite, 0.0) if accumulate else 0.0) + elapsed
        seconds_file.write_text(json.dumps(seconds))

    abc_mats = abc_merl_suite(names, samples=abc_samples)
    baseline_names = names[::2]
    abc_rows, abc_notes = _run_suite(abc_mats, work / "abc-merl", progress, "abc-merl",
                                     [m for m in abc_mats if m.name in baseline_names])
    write_outputs(abc_rows, work / "abc-merl", abc_notes, title="Benchmark: ABC-MERL subset")
    t_abc = time.perf_counter() - t0
    account("abc-merl", t_abc)

    rgl_rows, rgl_notes = [], []
    if rgl and rgl_files():
        rgl_rows, rgl_notes = _run_suite(file_suite(rgl_files(), group="rgl"), work / "rgl", progress, "rgl")
        write_outputs(rgl_rows, work / "rgl", rgl_notes, title="Benchmark: RGL")
    t_rgl = time.perf_counter() - t0 - t_abc
    account("rgl", t_rgl)

    stiff = []
    cases = stiff_suite()
    for k, case in enumerate(cases):
        progress(k, len(cases), f"stiff {case.name}")
        try:
            stiff.append(run_stiff_case(case, work / "stiff"))
        except Exception as exc:
            stiff.append({"case": case.name, "outcome": f"error: {type(exc).__name__}: {exc}", "expected": case.expected})
    t_stiff = time.perf_counter() - t0 - t_abc - t_rgl
    account("stiff", t_stiff, accumulate=False)
    s_abc, s_rgl, s_stiff = seconds.get("abc-merl", t_abc), seconds.get("rgl", t_rgl), seconds["stiff"]

    abc_figs = _figs(abc_rows, fig_dir, "abc_merl_", "ABC-MERL subset (20 materials), held-out log_rmse")
    rgl_figs = _figs(rgl_rows, fig_dir, "rgl_", "RGL measurements (4), held-out log_rmse") if rgl_rows else {}
    info = machine_info()
    notes = sorted(set(abc_notes + rgl_notes))
    total = time.perf_counter() - t0

    def figs_md(figs):
        return "\n".join(f"![{k}]({v})" for k, v in figs.items())

    acc = [
        "# Accuracy against cost",
        "",
        f"Generated by `{COMMAND}` (equivalently `usdbrdf bench --docs docs --out build/bench-docs`); "
        f"the run took {(s_abc + s_rgl + s_stiff) / 60:.1f} min of wall time (ABC-MERL {s_abc:.0f} s, RGL {s_rgl:.0f} s, "
        f"stiff {s_stiff:.0f} s; summed over the invocations when it was resumed, "
        f"{seconds.get('invocations', 1)} here). "
        "Numbers are from one run on a shared machine: compare rows of this page, not pages of different days.",
        "",
        machine_markdown(info),
        "",
        "## What is measured",
        "",
        "- **BRDF-space errors** (`usdbrdf.metrics.brdf_errors`, one definition each): `log_rmse` = weighted RMS of "
        "ln(1 + f̂ cosθ_i) − ln(1 + f cosθ_i); `cos_nrmse` = sqrt(Σ w ((f̂ − f) cosθ_i)² / Σ w (f cosθ_i)²). "
        "Tables give them on **held-out** samples (never fitted); the per-row CSV also has them on the training samples.",
        f"- **Image-space** (homomorphic rows): the asset written from the benchmarked factorization (the writer `convert` "
        f"uses) is rendered by the verifier at {VERIFY_SIZE}² px against the source measurement (HDR-FLIP, PSNR); "
        "render ms per frame is the layout-specialised factored shader on Mesa llvmpipe. The GGX row takes the "
        "UsdPreviewSurface fallback's FLIP and ms from the same renders (it is the same fit).",
        "- **Fit seconds**: `warm` is a fit of a shape (method, layout, resolution, sample count) already fitted in "
        "the process; `cold` is the first, including imports and compilation.",
        "- **Texture bytes**: half-float texels of all factor maps (no mipmaps). SVD/NMF get the texture budget of "
        "pqp at the same resolution (two maps: one term).",
        "- **ABC-MERL inputs**: the published ABC fits of MERL materials (Löw et al. 2012) at 20,000 random MERL cell "
        "centres (weights = cell measure; the full 1.458M-cell grid costs ~6 s per fit here), held out: 5,000 other "
        "cells, each pair rotated by a random azimuth (same value by isotropy). The separable baselines build their "
        "texel-pair matrix from the material's evaluator, as they would from a MERL file; the homomorphic fits and "
        "the GGX fit see only the 20,000 training samples.",
        f"- **Subset**: {', '.join(names)}. Refined, SVD and NMF (at 32², the budget the n⁴ texel-pair matrix "
        f"allows) run on every other one of them ({', '.join(baseline_names)}), NMF with {NMF_ITERATIONS} HALS "
        "sweeps, to bound the run: SVD and NMF take 25–40 s a fit here, about half of the ABC-MERL time.",
        "- **RGL**: the four real measurements (8,192 scattered samples each), a seeded 20 % held out.",
        "- **Sums of lobes** (`lobes`, `usdbrdf.factor.lobes.fit_material` at 32²) and the **`convert` default** "
        "(`auto`: `auto_material` within 100 KB, candidates and refinements judged by the probe render, "
        "`usdbrdf.verify.probe`) run on the same materials as the baselines. They fit render-distributed "
        "samples drawn from the measurement's evaluator (as `convert` does), so for RGL the evaluator has seen "
        "the held-out samples: their held-out errors are optimistic, their FLIP is not.",
        "- **render_rmse** (`usdbrdf.metrics.render_rmse`): weighted RMS of ln(ε + f̂ cosθ_i) − ln(ε + f cosθ_i), "
        "ε = 10 % of the lower quartile of f cosθ_i, weights = measure × cosθ_i cosθ_o.",
        "",
    ]
    if notes:
        acc += ["Notes from the runs:", ""] + [f"- {n}" for n in notes] + [""]
    acc += ["## ABC-MERL subset: headline", ""] + [f"- {x}" for x in headlines(abc_rows)] + [
        "",
        "The floor: `factorize` raises values below 1e-4 × the channel's 99.9th percentile before the logarithm "
        "(`usdbrdf.factor.DEFAULT_FLOOR`). The sharp ABC lobes reach 1e3–1e4 /sr in MERL's dense near-θ_h = 0 "
        "cells, so for most plastics and metals the whole diffuse and tail part lies below that floor and is "
        "flattened; `homomorphic-lowfloor` (floor 1e-8) keeps it. Both are shown. Since this finding the default "
        "floor is also capped at 1e-2 × the channel's median positive value (`usdbrdf.factor.system.MEDIAN_FLOOR`); "
        "pages generated before that change show the uncapped default in the `homomorphic` rows.",
        "", "## ABC-MERL subset: summary", "", summary_table(summarize(abc_rows)), "", figs_md(abc_figs), ""]
    if rgl_rows:
        acc += ["## RGL measurements: headline", ""] + [f"- {x}" for x in headlines(rgl_rows)] + [
                "", "## RGL measurements: summary", "", summary_table(summarize(rgl_rows)), "", figs_md(rgl_figs), "",
                "### RGL per material", "", factorization_table(rgl_rows, sorted({r['material'] for r in rgl_rows})), ""]
    lobe_materials = [n for n in names if any(r["material"] == n and r["method"] == "auto" for r in abc_rows)]
    acc += ["## Faithful materials: sums of lobes and the convert default", "",
            f"Rendered FLIP ({VERIFY_SIZE}² px, the verifier) / held-out render_rmse per material; the last columns "
            "are the layout `convert` chose and the FLIP of its UsdPreviewSurface fallback.", "",
            "### ABC-MERL", "", faithful_table(abc_rows, lobe_materials), ""]
    if rgl_rows:
        acc += ["### RGL", "", faithful_table(rgl_rows, sorted({r["material"] for r in rgl_rows})), ""]
    acc += ["## Which BRDF-space error ranks like the render", "",
            "Spearman rank correlation, over every verified row of a suite (every method, layout and resolution "
            "with a FLIP), between the held-out error and the rendered FLIP. `usdbrdf.metrics.render_rmse` is "
            "the error the fits minimise; `convert` ranks its candidates by the probe render itself.", "",
            rank_table({"abc-merl": abc_rows, **({"rgl": rgl_rows} if rgl_rows else {})}), ""]
    acc += ["## Stiff and extreme cases", "",
            "Each case is generated by `usdbrdf.bench.suites.STIFF_CASES` with its expected behaviour next to it; "
            "`tests/test_stiff.py` asserts it (finite outputs, no NaN in the written textures and asset read back, "
            "the error bound, or the promised error) and holds each case's bounds (`STIFF_BOUNDS`), apart from "
            "the code they judge.", "", stiff_table(stiff), ""]
    acc += ["## Reproduce", "", f"```\n{COMMAND}\n```", "",
            "Per-row results (CSV/JSON) and per-suite reports are in `build/bench-docs/<suite>/`; the run resumes "
            "there after an interruption. For other inputs: `usdbrdf bench FILES... --out DIR` "
            "(see `usdbrdf bench --help`).", ""]
    (docs_dir / "accuracy.md").write_text("\n".join(acc), encoding="utf-8")

    fac = [
        "# Homomorphic factorization: accuracy per material",
        "",
        f"Generated by `{COMMAND}` with docs/accuracy.md (same run, same machine: {info['cpu_count']} CPUs, "
        f"{info['platform']}).",
        "",
        "Held-out `log_rmse / cos_nrmse` per material of the ABC-MERL subset: homomorphic pqp at 32², 64², 128²; "
        "the refined pqp 32² (when available); the Kautz–McCool SVD and NMF separable baselines (one term, the "
        "texture budget of pqp 32²); the fitted GGX model (no texture). Then warm fit seconds of each.",
        "",
        factorization_table(abc_rows, names),
        "",
        "## Medians and worst cases",
        "",
        "\n".join(f"- {x}" for x in headlines(abc_rows)),
        "",
        summary_table(summarize(abc_rows)),
        "",
        "How to read it: log_rmse weighs the whole lobe in relative terms (the quantity the log-space fit "
        "minimises); cos_nrmse is dominated by the brightest samples (the highlight peak), which SVD's absolute "
        "error fit favours. See docs/accuracy.md for the trade-off plots and the stiff cases.",
        "",
    ]
    (docs_dir / "factorization.md").write_text("\n".join(fac), encoding="utf-8")
    written = [str(docs_dir / "accuracy.md"), str(docs_dir / "factorization.md")] + \
        [str(docs_dir / v) for v in list(abc_figs.values()) + list(rgl_figs.values())]
    return {"written": written, "seconds": total, "stiff": stiff, "notes": notes}


def main(argv=None) -> None:
    """Command line: ``python -m usdbrdf.bench.make_docs [--docs docs] [--work build/bench-docs]``."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--docs", default="docs")
    ap.add_argument("--work", default=str(Path("build") / "bench-docs"))
    ap.add_argument("--materials", default=None, help="comma-separated ABC names (default: the 20-subset)")
    ap.add_argument("--no-rgl", action="store_true")
    args = ap.parse_args(argv)
    from ..progress import count_progress

    mats = args.materials.split(",") if args.materials else None
    with count_progress() as progress:
        res = make_docs(args.docs, args.work, progress, materials=mats, rgl=not args.no_rgl)
    print(f"wrote {len(res['written'])} files in {res['seconds'] / 60:.1f} min")


if __name__ == "__main__":
    main()
