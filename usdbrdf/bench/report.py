"""Bench outputs: results.csv, results.json, report.md, and the Pareto front they mark.

The summary groups rows by (suite, method, layout, resolution) and gives the median and the worst
(largest) held-out log_rmse and cos_nrmse over the materials, the median fit seconds (warm), texture
bytes and render ms. The Pareto front of a plot is the set of configurations that no other configuration
beats on both axes (lower error *and* lower cost, one of them strictly).
"""

from __future__ import annotations

import csv
import json
import math
import platform
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from .pareto import pareto_front

__all__ = ["pareto_front", "summarize", "write_csv", "write_json", "write_markdown", "write_outputs",
           "CSV_COLUMNS", "machine_info", "markdown_table", "fmt"]

CSV_COLUMNS = [
    "suite", "material", "group", "method", "layout", "resolution", "status", "train_samples", "test_samples",
    "fit_seconds_cold", "fit_seconds_warm", "texture_bytes",
    "test_log_rmse", "test_cos_nrmse", "test_rel_rmse", "train_log_rmse", "train_cos_nrmse", "train_rel_rmse",
    "flip", "psnr", "render_ms", "flip_fallback", "render_ms_fallback", "convert_seconds", "verify_seconds", "error",
]


def _num(v):
    return float(v) if isinstance(v, (int, float)) and v is not None and math.isfinite(float(v)) else float("nan")


def _median(values):
    v = [x for x in (_num(x) for x in values) if not math.isnan(x)]
    return float(np.median(v)) if v else float("nan")


def _worst(values):
    v = [x for x in (_num(x) for x in values) if not math.isnan(x)]
    return float(np.max(v)) if v else float("nan")


def summarize(rows: list[dict]) -> list[dict]:
    """One summary row per (suite, method, layout, resolution), in first-seen order."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r.get("status") != "ok":
            continue
        groups.setdefault((r["suite"], r["method"], r["layout"], r["resolution"]), []).append(r)
    out = []
    for (suite, method, layout, res), rs in groups.items():
        out.append({
            "suite": suite, "method": method, "layout": layout, "resolution": res, "materials": len(rs),
            "median_log_rmse": _median(r.get("test_log_rmse") for r in rs),
            "worst_log_rmse": _worst(r.get("test_log_rmse") for r in rs),
            "median_cos_nrmse": _median(r.get("test_cos_nrmse") for r in rs),
            "median_render_rmse": _median(r.get("test_render_rmse") for r in rs),
            "worst_cos_nrmse": _worst(r.get("test_cos_nrmse") for r in rs),
            "median_train_log_rmse": _median(r.get("train_log_rmse") for r in rs),
            "median_fit_seconds": _median(r.get("fit_seconds_warm") for r in rs),
            "cold_fit_seconds": _median(r.get("fit_seconds_cold") for r in rs),
            "texture_bytes": _median(r.get("texture_bytes") for r in rs),
            "median_flip": _median(r.get("flip") for r in rs),
            "median_render_ms": _median(r.get("render_ms") for r in rs),
            "median_convert_seconds": _median(r.get("convert_seconds") for r in rs),
            "median_verify_seconds": _median(r.get("verify_seconds") for r in rs),
        })
    return out


#: BRDF-space errors whose ranking :func:`rank_agreement` compares with the rendered FLIP.
RANKED_ERRORS = ("test_render_rmse", "test_log_rmse", "test_cos_nrmse")


def rank_agreement(rows: list[dict], methods=None) -> dict:
    """Spearman correlation of each of :data:`RANKED_ERRORS` with the rendered ``flip``, over the rows that
    have both (optionally only ``methods``): how well a BRDF-space number ranks fits the way the render
    does. Returns ``{error: {"spearman": ρ, "rows": n}}`` (ρ None with fewer than 3 rows)."""
    from scipy.stats import spearmanr

    out = {}
    for key in RANKED_ERRORS:
        pairs: list[tuple[float, float]] = [(r[key], r["flip"]) for r in rows if r.get("status") == "ok" and
                 (methods is None or r["method"] in methods) and
                 isinstance(r.get(key), (int, float)) and isinstance(r.get("flip"), (int, float)) and
                 math.isfinite(r[key]) and math.isfinite(r["flip"])]
        res = spearmanr([a for a, _ in pairs], [b for _, b in pairs]) if len(pairs) >= 3 else None
        rho = None if res is None else float(res[0])  # pyright: ignore[reportArgumentType]  # scipy's loose stub
        out[key] = {"spearman": rho, "rows": len(pairs)}
    return out


def fmt(v, digits: int = 4) -> str:
    """A number for a Markdown table ("–" for missing)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) >= 100):
        return f"{int(v):,}"
    return f"{v:.{digits}g}"


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(fmt(c) if not isinstance(c, str) else c for c in row) + " |" for row in rows]
    return "\n".join(lines)


def summary_table(summary: list[dict]) -> str:
    """The headline table: per suite, method and resolution, held-out errors, fit, convert and verify seconds,
    bytes, FLIP, render ms."""
    header = ["suite", "method", "layout", "res", "n", "log_rmse median", "log_rmse worst", "cos_nrmse median",
              "cos_nrmse worst", "render_rmse median", "fit s (warm, median)", "fit s (cold)", "convert s",
              "verify s", "texture bytes", "FLIP median", "render ms"]
    body = [[s["suite"], s["method"], s["layout"], str(s["resolution"] or "–"), s["materials"], s["median_log_rmse"],
             s["worst_log_rmse"], s["median_cos_nrmse"], s["worst_cos_nrmse"], s.get("median_render_rmse"),
             s["median_fit_seconds"], s["cold_fit_seconds"], s.get("median_convert_seconds"),
             s.get("median_verify_seconds"), s["texture_bytes"], s["median_flip"],
             s["median_render_ms"]] for s in summary]
    return markdown_table(header, body)


def rows_table(rows: list[dict]) -> str:
    """Every row (material × configuration)."""
    header = ["material", "method", "layout", "res", "log_rmse (held-out)", "cos_nrmse (held-out)", "log_rmse (train)",
              "fit s", "convert s", "verify s", "bytes", "FLIP", "PSNR", "render ms"]
    body = []
    for r in rows:
        if r.get("status") != "ok":
            body.append([r["material"], r["method"], r["layout"], str(r["resolution"]), "error: " + str(r.get("error", ""))[:60],
                         "", "", "", "", "", "", "", "", ""])
            continue
        body.append([r["material"], r["method"], r["layout"], str(r["resolution"] or "–"), r.get("test_log_rmse"),
                     r.get("test_cos_nrmse"), r.get("train_log_rmse"),
                     r.get("fit_seconds_warm") if r.get("fit_seconds_warm") is not None else r.get("fit_seconds_cold"),
                     r.get("convert_seconds"), r.get("verify_seconds"), r.get("texture_bytes"),
                     r.get("flip"), r.get("psnr"), r.get("render_ms")])
    return markdown_table(header, body)


def machine_info() -> dict:
    """CPU count, platform, Python and the versions of the packages the numbers depend on."""
    import os
    from importlib import metadata

    versions = {}
    for pkg in ("usdbrdf", "numpy", "scipy", "jax", "jaxopt", "usd-core", "OpenImageIO", "moderngl", "flip-evaluator",
                "matplotlib"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(), "machine": platform.machine(),
            "processor": platform.processor(), "python": platform.python_version(), "versions": versions}


def machine_markdown(info: dict) -> str:
    v = ", ".join(f"{k} {val}" for k, val in info["versions"].items() if val)
    return (f"Machine: {info['cpu_count']} CPUs, {info['platform']} ({info['machine']}), Python {info['python']}.  \n"
            f"Packages: {v}.")


def write_csv(rows: list[dict], path: str | Path) -> Path:
    """results.csv: one line per row, :data:`CSV_COLUMNS`."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})
    return path


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(doc: dict, path: str | Path) -> Path:
    """A JSON document (NaN/Inf written as null)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_clean(doc), indent=1), encoding="utf-8")
    return path


def write_markdown(rows: list[dict], path: str | Path, figures: dict[str, str], notes: list[str], title: str = "Benchmark") -> Path:
    """report.md: machine, notes, the summary table, the figures, and every row."""
    path = Path(path)
    parts = [f"# {title}", "", machine_markdown(machine_info()), ""]
    if notes:
        parts += ["Notes:", ""] + [f"- {n}" for n in notes] + [""]
    parts += ["## Summary (held-out errors)", "", summary_table(summarize(rows)), ""]
    if figures:
        parts += ["## Figures", "", "Pareto front (lowest error for the cost) drawn as a line, its points ringed.", ""]
        parts += [f"![{k}]({v})" for k, v in figures.items()] + [""]
    parts += ["## All rows", "", rows_table(rows), ""]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(parts), encoding="utf-8")
    return path


def write_outputs(rows: list[dict], out_dir: str | Path, notes: list[str] | None = None, plots: bool = True,
                  title: str = "Benchmark") -> dict:
    """results.csv, results.json, the plots and report.md in ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    notes = list(notes or [])
    figures = {}
    if plots:
        from .plots import plot_all

        figures = plot_all(rows, out_dir)
    files: dict = {
        "csv": str(write_csv(rows, out_dir / "results.csv")),
        "json": str(write_json({"machine": machine_info(), "notes": notes, "summary": summarize(rows), "rows": rows},
                               out_dir / "results.json")),
    }
    files["markdown"] = str(write_markdown(rows, out_dir / "report.md", figures, notes, title))
    files["figures"] = {k: str(out_dir / v) for k, v in figures.items()}
    return files
