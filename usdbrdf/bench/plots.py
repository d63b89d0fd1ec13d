"""Bench plots (matplotlib, Agg): held-out error against fit time, texture bytes and render time.

Each plot has one point per configuration (method, layout, resolution): the median over the materials of
the suite; faint dots are the individual materials. The Pareto front of the configuration points
(:func:`usdbrdf.bench.pareto.pareto_front`) is drawn as a step line and its points ringed. Analytic fits
store no texture: on the bytes axis they sit at 1 byte (labelled). Figures are small PNGs (≈ 6 × 4 in, 90 dpi).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .pareto import pareto_front

__all__ = ["plot_all", "plot_tradeoff", "AXES"]

#: plot name → (row key of the cost, axis label)
AXES = {
    "error_vs_fit_time": ("fit_seconds_warm", "fit time, warm (s)"),
    "error_vs_texture_bytes": ("texture_bytes", "texture bytes (half float)"),
    "error_vs_render_time": ("render_ms", "render time (ms per frame, llvmpipe)"),
}

_COLORS = {"homomorphic": "tab:blue", "homomorphic-lowfloor": "tab:purple", "refined": "tab:cyan", "svd": "tab:red", "nmf": "tab:orange", "analytic": "tab:green"}


def _val(r, key):
    v = r.get(key)
    if key == "texture_bytes" and v == 0:
        return 1.0
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v if math.isfinite(v) and v > 0 else float("nan")


def plot_tradeoff(rows: list[dict], cost_key: str, xlabel: str, path: str | Path, error_key: str = "test_log_rmse",
                  title: str = "") -> Path | None:
    """One error-against-cost plot with the Pareto front; None when no row has both values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple, list] = {}
    for r in rows:
        if r.get("status") != "ok":
            continue
        x, y = _val(r, cost_key), _val(r, error_key)
        if math.isnan(x) or math.isnan(y):
            continue
        groups.setdefault((r["method"], r["layout"], r["resolution"]), []).append((x, y))
    if not groups:
        return None
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=90)
    labels, pts = [], []
    for (method, layout, res), xy in groups.items():
        xy = np.array(xy)
        c = _COLORS.get(method, "gray")
        ax.scatter(xy[:, 0], xy[:, 1], s=6, color=c, alpha=0.25, linewidths=0)
        mx, my = float(np.median(xy[:, 0])), float(np.median(xy[:, 1]))
        pts.append((mx, my))
        label = method if method == "analytic" else f"{method} {layout if layout not in ('-', 'hd') else ''}{res}".replace("  ", " ")
        labels.append(label)
        ax.scatter([mx], [my], s=30, color=c, edgecolors="black", linewidths=0.5, zorder=3)
        ax.annotate(label, (mx, my), fontsize=6, xytext=(3, 3), textcoords="offset points")
    front = pareto_front(pts)
    fp = sorted((pts[i] for i in front))
    if fp:
        ax.step([p[0] for p in fp], [p[1] for p in fp], where="post", color="black", lw=0.8, ls="--", zorder=2,
                label="Pareto front")
        ax.scatter([p[0] for p in fp], [p[1] for p in fp], s=90, facecolors="none", edgecolors="black", zorder=4)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel + (" (analytic: no texture, drawn at 1)" if cost_key == "texture_bytes" else ""), fontsize=8)
    ax.set_ylabel(f"held-out {error_key.replace('test_', '')}", fontsize=8)
    ax.tick_params(labelsize=7)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="o", ls="", color=_COLORS[m], label=m) for m in _COLORS
               if any(k[0] == m for k in groups)]
    handles.append(Line2D([], [], ls="--", color="black", label="Pareto front"))
    ax.legend(handles=handles, fontsize=6, loc="best")
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(True, which="major", lw=0.3, alpha=0.5)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_all(rows: list[dict], out_dir: str | Path, prefix: str = "", title: str = "") -> dict[str, str]:
    """The three trade-off plots in ``out_dir``; returns name → file name (relative to ``out_dir``)."""
    out = {}
    for name, (key, label) in AXES.items():
        fname = f"{prefix}{name}.png"
        p = plot_tradeoff(rows, key, label, Path(out_dir) / fname, title=title)
        if p is not None:
            out[name] = fname
    return out
