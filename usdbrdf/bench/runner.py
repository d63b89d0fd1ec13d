"""Run a benchmark: every material × configuration, one row each, appended to a JSONL file as it finishes.

A configuration is (method, layout, resolution):

* ``homomorphic`` — :func:`usdbrdf.factor.factorize` (the log-space solve) per layout and resolution,
  library defaults; ``homomorphic-lowfloor`` — the same with floor :data:`LOW_FLOOR`;
* ``refined`` — the same followed by :func:`usdbrdf.factor.refine.refine` (log loss), when that module
  imports; otherwise the method is skipped with a note;
* ``svd``, ``nmf`` — the separable baselines at each resolution, with as many terms as fit the texture
  budget of ``pqp`` at that resolution (:func:`~usdbrdf.factor.baselines.terms_for_budget`: one term);
  their texel-pair matrix is built from the measurement's evaluator (as it would be from a MERL or RGL
  file), at resolutions ≤ :data:`SEPARABLE_MAX_RESOLUTION` (the matrix has n⁴ entries);
* ``analytic`` — :func:`usdbrdf.ggx_fit.fit_ggx`, once per material, no textures;
* ``lobes`` — :func:`usdbrdf.factor.lobes.fit_material` per layout of :data:`LOBE_LAYOUTS` and
  resolution, fitted from render-distributed samples of the measurement's evaluator (raw samples
  without one), refinement kept by held-out render error;
* ``auto`` — what ``usdbrdf convert`` does by default: :func:`usdbrdf.factor.lobes.auto_material`
  within the default budget, candidates and refinements judged by the probe render
  (:func:`usdbrdf.verify.probe.probe_judge`).

Per row: fit seconds — ``fit_seconds_cold`` for the first fit of its shape (method, layout, resolution,
sample count) in this process, then the fit is repeated and ``fit_seconds_warm`` is the repeat (not for
``lobes`` and ``auto``, whose fits take tens of seconds); rows of a shape already seen have only a warm
time — texture bytes (half float), BRDF-space errors
(:func:`usdbrdf.metrics.brdf_errors`) on the held-out samples (``test_*``) and on the training samples
(``train_*``) — ``render_rmse`` with ε of the held-out truth — and for the textured methods with ``verify_size`` > 0 the verifier's FLIP, PSNR and ms per
frame of the asset written from the benchmarked factorization by the writer `convert` uses
(:func:`usdbrdf.usd.write_material_asset`), against the source measurement file, with
``write_seconds`` (that asset) and ``verify_seconds`` (the whole :func:`usdbrdf.verify.verify` call at
``verify_size``²); ``auto`` rows add ``convert_seconds``: their fit, the material's UsdPreviewSurface fit
and the asset write, the stages of ``usdbrdf convert`` after reading the file.

Resume: rows already in ``results.jsonl`` (same key) are skipped; a row is written (and flushed, fsynced)
only when complete, so an interruption loses at most the row in progress.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..ggx_fit import fit_ggx
from ..errors import InputError
from ..factor import Factorization, factorize
from ..factor.baselines import nmf_factorize, svd_factorize, terms_for_budget
from ..metrics import brdf_errors, render_eps, render_weights
from .suites import BenchMaterial

__all__ = ["METHODS", "Config", "configurations", "run_bench", "load_rows", "refine_available",
           "SEPARABLE_MAX_RESOLUTION", "RESULTS_JSONL", "LOW_FLOOR",
           "fill_analytic_render"]

METHODS = ("homomorphic", "homomorphic-lowfloor", "refined", "svd", "nmf", "analytic", "lobes", "auto")
#: Layouts of the ``lobes`` method.
LOBE_LAYOUTS = ("d+pgep", "d+pgp+g", "d+pgp")
#: Methods whose rows are verified (an asset is written and rendered).
VERIFIED_METHODS = ("homomorphic", "homomorphic-lowfloor", "refined", "lobes", "auto")
#: The floor of ``homomorphic-lowfloor`` (× the channel's robust maximum; the library default is
#: :data:`usdbrdf.factor.DEFAULT_FLOOR`, 1e-4): ABC materials with sharp lobes have most of their
#: MERL cells below 1e-4 of the peak, which the default floor raises.
LOW_FLOOR = 1e-8
#: The separable baselines' texel-pair matrix has n⁴ entries per channel: above 32 it does not fit here.
SEPARABLE_MAX_RESOLUTION = 32
RESULTS_JSONL = "results.jsonl"


def refine_available() -> tuple[bool, str]:
    """Whether ``usdbrdf.factor.refine.refine`` imports, and why not."""
    try:
        from ..factor.refine import refine  # noqa: F401
    except Exception as exc:  # any import failure means: skip the method, say why
        return False, f"refined skipped: usdbrdf.factor.refine does not import ({type(exc).__name__}: {exc})"
    return True, ""


@dataclass(frozen=True)
class Config:
    """One fit configuration; ``layout`` is "-" for methods without one (svd/nmf: "hd"), resolution 0 for analytic."""

    method: str
    layout: str
    resolution: int

    def key(self, material: str) -> str:
        return f"{material}|{self.method}|{self.layout}|{self.resolution}"


def configurations(methods: Iterable[str], layouts: Iterable[str], resolutions: Iterable[int]) -> tuple[list[Config], list[str]]:
    """The configurations of a run, and notes on what was skipped."""
    notes, out = [], []
    methods = list(methods)
    for m in methods:
        if m not in METHODS:
            raise InputError(f"unknown method {m!r}; known: {', '.join(METHODS)}")
    if "refined" in methods:
        ok, why = refine_available()
        if not ok:
            notes.append(why)
            methods = [m for m in methods if m != "refined"]
    for m in methods:
        if m in ("homomorphic", "homomorphic-lowfloor", "refined"):
            out += [Config(m, lay, int(r)) for lay in layouts for r in resolutions]
        elif m == "lobes":
            out += [Config(m, lay, int(r)) for lay in LOBE_LAYOUTS for r in resolutions]
        elif m == "auto":
            out.append(Config(m, "auto", 0))
        elif m in ("svd", "nmf"):
            rs = [int(r) for r in resolutions if int(r) <= SEPARABLE_MAX_RESOLUTION]
            if len(rs) < len(list(resolutions)):
                notes.append(f"{m}: resolutions above {SEPARABLE_MAX_RESOLUTION} skipped (n⁴ texel-pair matrix)")
            out += [Config(m, "hd", r) for r in rs]
        else:
            out.append(Config(m, "-", 0))
    return out, notes


def load_rows(path: str | Path) -> list[dict]:
    """Rows of a results.jsonl (a torn last line from an interruption is ignored)."""
    path = Path(path)
    rows = []
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _errors(model, brdf) -> dict:
    m = brdf.valid & (brdf.weights > 0)
    wi, wo, f, w = brdf.wi[m], brdf.wo[m], brdf.values[m], brdf.weights[m]
    eps = render_eps(f, wi, render_weights(wi, wo, w))
    return brdf_errors(model.evaluate(wi, wo), f, wi, w, wo=wo, eps=eps)


class _Fitter:
    """Fits one configuration, timing cold and warm fits per shape within this process."""

    def __init__(self, backend: str, nmf_iterations: int = 300):
        self.backend = backend
        self.nmf_iterations = int(nmf_iterations)
        self.seen: set = set()
        self.ggx: dict = {}
        self.ggx_seconds: dict = {}

    def _fit_once(self, cfg: Config, mat: BenchMaterial):
        if cfg.method in ("homomorphic", "homomorphic-lowfloor", "refined"):
            extra: dict = {"floor": LOW_FLOOR} if cfg.method == "homomorphic-lowfloor" else {}
            fac = factorize(mat.train, layout=cfg.layout, resolution=cfg.resolution, backend=self.backend, **extra)
            if cfg.method == "refined":
                from ..factor.refine import refine

                fac = refine(fac, mat.train, loss="log")
            return fac, fac.texture_bytes("half")
        if cfg.method in ("lobes", "auto"):
            from ..convert import fit_judged
            from ..factor import FitPlan
            from ..factor.lobes import as_stored

            data = mat.train_with_evaluator()
            if cfg.method == "lobes":  # one named layout, kept by the held-out error
                plan = FitPlan.of(layout=cfg.layout, resolution=cfg.resolution, judge="held-out", backend=self.backend)
            else:  # convert's default fit
                plan = FitPlan.of(backend=self.backend)
            fac, _ = fit_judged(plan, data)
            return as_stored(fac), fac.texture_bytes("half")
        if cfg.method in ("svd", "nmf"):
            c = mat.train.num_channels
            budget = (2 * cfg.resolution**2) * c * 2  # pqp's two R² maps, half float
            terms = max(1, terms_for_budget(budget, cfg.resolution, c))
            if cfg.method == "svd":
                approx = svd_factorize(mat.train_with_evaluator(), cfg.resolution, terms)
            else:
                approx = nmf_factorize(mat.train_with_evaluator(), cfg.resolution, terms, iterations=self.nmf_iterations)
            return approx, approx.texture_bytes("half")
        t0 = time.perf_counter()
        fit = fit_ggx(mat.train)
        self.ggx[mat.name], self.ggx_seconds[mat.name] = fit, time.perf_counter() - t0
        return fit, 0

    def fit(self, cfg: Config, mat: BenchMaterial):
        shape = (cfg.method, cfg.layout, cfg.resolution, mat.train.count, mat.train.num_channels)
        t0 = time.perf_counter()
        model, nbytes = self._fit_once(cfg, mat)
        first = time.perf_counter() - t0
        cold = warm = None
        if shape in self.seen:
            warm = first
        elif cfg.method in ("lobes", "auto"):  # tens of seconds a fit: timed once, not repeated for a warm time
            self.seen.add(shape)
            cold = first
        else:
            self.seen.add(shape)
            cold = first
            t0 = time.perf_counter()
            model, nbytes = self._fit_once(cfg, mat)
            warm = time.perf_counter() - t0
        return model, nbytes, cold, warm

    def preview(self, mat: BenchMaterial):
        """The material's UsdPreviewSurface fit (once per material; its seconds in ``ggx_seconds``)."""
        if mat.name not in self.ggx:
            t0 = time.perf_counter()
            self.ggx[mat.name] = fit_ggx(mat.train)
            self.ggx_seconds[mat.name] = time.perf_counter() - t0
        return self.ggx[mat.name]


def _verify(fac, mat: BenchMaterial, cfg: Config, fitter: _Fitter, work: Path, size: int, frames: int) -> dict:
    """Write the asset of ``fac`` and verify it against the material's source file at ``size``²."""
    from ..usd import write_material_asset
    from ..verify import verify

    src = mat.source_file(work / "sources")
    if src is None:
        return {"verify_note": "no source file to verify against"}
    ggx = fitter.preview(mat)
    asset = work / "assets" / f"{mat.name}_{cfg.method}_{cfg.layout}_{cfg.resolution}"
    try:
        t0 = time.perf_counter()
        written = write_material_asset(fac, asset, "bench_material", preview=ggx.asset_preview(), source_path=src)
        write_seconds = time.perf_counter() - t0
        rep = verify(asset / written["layer"], None, size=size, frames=frames, table_shape=None)
    finally:
        shutil.rmtree(asset, ignore_errors=True)
    t = rep.timing
    return {
        "write_seconds": write_seconds,
        "verify_seconds": rep.seconds,
        "flip": rep.flip_factored,
        "psnr": rep.psnr_factored,
        "render_ms": t.get("factored_ms"),
        "flip_fallback": rep.flip_fallback,
        "psnr_fallback": rep.psnr_fallback,
        "render_ms_fallback": t.get("fallback_ms"),
        "renderer": t.get("renderer"),
    }


def run_bench(
    materials: list[BenchMaterial],
    out_dir: str | Path,
    resolutions=(16, 32, 64, 128),
    layouts=("pqp",),
    methods=("homomorphic", "refined", "svd", "nmf", "analytic"),
    verify_size: int = 64,
    frames: int = 5,
    backend: str = "auto",
    suite: str = "",
    progress: Callable[[int, int, str], None] | None = None,
    nmf_iterations: int = 300,
) -> dict:
    """Run every material × configuration not yet in ``out_dir/results.jsonl``; returns
    ``{"rows": all rows, "notes": [...], "new": rows run now, "skipped": rows found}``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    work = out_dir / "work"
    configs, notes = configurations(methods, layouts, resolutions)
    jsonl = out_dir / RESULTS_JSONL
    rows = load_rows(jsonl)
    done = {r["key"] for r in rows}
    todo = [(mat, cfg) for mat in materials for cfg in configs if cfg.key(mat.name) not in done]
    total = len(materials) * len(configs)
    skipped = total - len(todo)
    fitter = _Fitter(backend, nmf_iterations)
    new = []
    if progress:
        progress(skipped, total, "resuming" if skipped else "starting")
    with open(jsonl, "a", encoding="utf-8") as fh:
        for k, (mat, cfg) in enumerate(todo):
            if progress:
                progress(skipped + k, total, f"{mat.name} {cfg.method} {cfg.layout} {cfg.resolution or ''}".strip())
            row = {"key": cfg.key(mat.name), "suite": suite or mat.group, "material": mat.name, "group": mat.group,
                   "method": cfg.method, "layout": cfg.layout, "resolution": cfg.resolution,
                   "train_samples": mat.train.valid_count, "test_samples": mat.test.valid_count}
            try:
                model, nbytes, cold, warm = fitter.fit(cfg, mat)
                row.update(fit_seconds_cold=cold, fit_seconds_warm=warm, texture_bytes=int(nbytes))
                row.update({f"test_{k2}": v for k2, v in _errors(model, mat.test).items()})
                row.update({f"train_{k2}": v for k2, v in _errors(model, mat.train).items()})
                if cfg.method == "refined":
                    row["refine_accepted"] = model.diagnostics.get("refine", {}).get("accepted")
                if cfg.method in ("lobes", "auto") and isinstance(model, Factorization):
                    row["chosen_layout"] = f"{model.layout.name} {model.layout.resolution}"
                if cfg.method in VERIFIED_METHODS and verify_size:
                    row.update(_verify(model, mat, cfg, fitter, work, int(verify_size), frames))
                    if cfg.method == "auto":  # convert's stages as run here: fit, preview fit, asset
                        row["convert_seconds"] = ((cold if cold is not None else warm)
                                                  + fitter.ggx_seconds[mat.name] + row["write_seconds"])
                row["status"] = "ok"
            except Exception as exc:  # a failing configuration is a result, not the end of the run
                row.update(status="error", error=f"{type(exc).__name__}: {exc}")
            row = json.loads(json.dumps(row, default=_json_default))
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            new.append(row)
            rows.append(row)
    fill_analytic_render(rows)
    shutil.rmtree(work, ignore_errors=True)
    if progress:
        progress(total, total, "done")
    return {"rows": rows, "notes": notes, "new": new, "skipped": skipped}


def fill_analytic_render(rows: list[dict]) -> None:
    """The analytic row of a material takes the UsdPreviewSurface fallback's image error and render time from
    a verified row of the same material (the fallback is the same GGX fit)."""
    for r in rows:
        if r.get("method") != "analytic" or r.get("render_ms") is not None:
            continue
        for v in rows:
            if v["material"] == r["material"] and v.get("render_ms_fallback") is not None:
                r.update(flip=v.get("flip_fallback"), psnr=v.get("psnr_fallback"), render_ms=v["render_ms_fallback"])
                break


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
