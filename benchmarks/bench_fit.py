"""Benchmark of :func:`usdbrdf.factor.factorize` at MERL size (not a test).

The input is what a MERL file gives the fitter: one sample per cell of the
90 × 90 × 180 (θ_h, θ_d, φ_d) grid at the cell centre, φ_h = 0 — 1,458,000
pairs, RGB, valid where both directions are above the horizon, weighted by
the cell's solid-angle measure — with the values of an analytic material
(default: GGX α = 0.3 with separable Smith masking and no Fresnel, which is
exactly a p·q·p product, so the errors printed are the fitter's own).

Every configuration runs in its own process, so that "cold" (the first fit
in a fresh interpreter: imports, page faults, JIT compilation for the JAX
backend) and the peak resident memory (``VmHWM``, which covers
the sample generation too) are honest. "warm" is a second identical fit in
the same process. Fractions of the samples are random subsets of the cells
(the same distribution), to show how the cost grows with the sample count.

Run from the repository root::

    .venv/bin/python benchmarks/bench_fit.py                 # both backends, 1/4, 1/2, 1
    .venv/bin/python benchmarks/bench_fit.py --backends scipy --fractions 1
    .venv/bin/python benchmarks/bench_fit.py --model ggx-schlick
    .venv/bin/python benchmarks/bench_fit.py --backends scipy --layouts pqp,pgp --fractions 0.0686,0.2743,1

Timings on a shared machine are noisy: the 1-minute load average is printed
with every row, and "cpu s" is the process CPU time of the warm fit (for the
single-threaded scipy backend close to what the wall time would be on an
idle machine); compare rows of one run, not runs of different days.
"ns/sample" is the warm wall time per valid sample (flat = linear cost).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time

import numpy as np

MODELS = {
    "ggx": {"name": "ggx", "alpha": 0.3, "f0": 1.0, "masking": "separable"},
    "ggx-schlick": {"name": "ggx", "alpha": 0.3},  # height-correlated masking, Schlick f0 = 0.04
    "abc-gold": {"name": "abc", "material": "gold-metallic-paint"},
}


def _merl_grid():
    """Cell-centre pairs and weights of the MERL grid (the MERL reader's own, if present)."""
    try:
        from usdbrdf.formats.merl import merl_cell_directions, merl_cell_weights

        wi, wo = merl_cell_directions()
        return np.array(wi), np.array(wo), np.array(merl_cell_weights())
    except ImportError:
        from usdbrdf.geometry import from_rusinkiewicz

        th = ((np.arange(90) + 0.5) / 90) ** 2 * (math.pi / 2)
        td = (np.arange(90) + 0.5) * (math.pi / 180)
        pd = (np.arange(180) + 0.5) * (math.pi / 180)
        TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
        wi, wo = from_rusinkiewicz(TH.ravel(), np.zeros(TH.size), TD.ravel(), PD.ravel())
        return wi, wo, np.ones(TH.size)


def _measurement(model_key: str, fraction: float, seed: int = 0):
    import dataclasses

    from usdbrdf import analytic as an

    wi, wo, weights = _merl_grid()
    if fraction < 1.0:
        keep = np.sort(np.random.default_rng(seed).permutation(len(wi))[: int(round(fraction * len(wi)))])
        wi, wo, weights = wi[keep], wo[keep], weights[keep]
    params = dict(MODELS[model_key])
    model = an.make_model(params.pop("name"), **params)
    brdf = an.as_measurement(model, wi, wo)
    return dataclasses.replace(brdf, weights=weights)


def _peak_rss_mb() -> float:
    """This process's peak resident memory: VmHWM, which starts afresh at exec. (getrusage's max RSS
    carries over the parent's peak through fork and exec, so under a large parent every row read the same.)"""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _worker(args) -> dict:
    t0 = time.perf_counter()
    brdf = _measurement(args.model, args.fraction)
    t_data = time.perf_counter() - t0
    from usdbrdf.factor import factorize

    kwargs = dict(layout=args.layout, resolution=args.resolution, backend=args.backend, preconditioner=args.preconditioner)
    t0 = time.perf_counter()
    factorize(brdf, **kwargs)
    cold = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    fact = factorize(brdf, **kwargs)
    warm, warm_cpu = time.perf_counter() - t0, time.process_time() - c0
    d = fact.diagnostics
    return {
        "layout": args.layout,
        "backend": args.backend,
        "fraction": args.fraction,
        "samples": brdf.count,
        "valid": d["samples_used"],
        "data_s": t_data,
        "cold_s": cold,
        "warm_s": warm,
        "warm_cpu_s": warm_cpu,
        "iterations": d["iterations"],
        "residual": d["residual"],
        "errors": d["errors"],
        "timings": d["timings"],
        "max_rss_mb": _peak_rss_mb(),
        "load": os.getloadavg()[0],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backends", default="scipy,jax")
    ap.add_argument("--fractions", default="0.25,0.5,1")
    ap.add_argument("--model", default="ggx", choices=sorted(MODELS))
    ap.add_argument("--layouts", default="pqp", help="comma-separated layouts, each fitted in its own rows")
    ap.add_argument("--layout", default="pqp", help=argparse.SUPPRESS)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--preconditioner", default="block")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--backend", default="scipy", help=argparse.SUPPRESS)
    ap.add_argument("--fraction", type=float, default=1.0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args)))
        return 0

    rows = []
    print(f"model {args.model}, {args.resolution}², preconditioner {args.preconditioner}, {os.cpu_count()} CPUs")
    head = (f"{'layout':6} {'backend':8} {'samples':>9} {'valid':>9} {'cold s':>7} {'warm s':>7} {'cpu s':>6} {'iters':>5} {'residual':>9} "
            f"{'cos_nrmse':>9} {'log_rmse':>9} {'RSS MB':>7} {'ns/sample':>9} {'load':>5}")
    print(head)
    print("-" * len(head))
    for layout, backend, frac in [(lay, b, float(f)) for lay in args.layouts.split(",")
                                  for b in args.backends.split(",") for f in args.fractions.split(",")]:
        cmd = [sys.executable, __file__, "--worker", "--backend", backend, "--fraction", str(frac),
               "--model", args.model, "--resolution", str(args.resolution), "--layout", layout,
               "--preconditioner", args.preconditioner]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            print(f"{layout:6} {backend:8} fraction {frac}: failed\n{out.stderr[-2000:]}")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(r)
        print(f"{r['layout']:6} {r['backend']:8} {r['samples']:9d} {r['valid']:9d} {r['cold_s']:7.2f} {r['warm_s']:7.2f} {r['warm_cpu_s']:6.2f} "
              f"{r['iterations']:5d} {r['residual']:9.1e} {r['errors']['cos_nrmse']:9.4f} "
              f"{r['errors']['log_rmse']:9.5f} {r['max_rss_mb']:7.0f} {1e9 * r['warm_s'] / r['valid']:9.0f} "
              f"{r['load']:5.1f}", flush=True)
    if rows:
        print("\nwarm stage seconds (largest input per layout and backend):")
        for key in dict.fromkeys((r["layout"], r["backend"]) for r in rows):
            r = max((r for r in rows if (r["layout"], r["backend"]) == key), key=lambda r: r["samples"])
            print(f"  {key[0]} {key[1]}: " + ", ".join(f"{k} {v:.2f}" for k, v in r["timings"].items()))
        print("targets: warm <= 2 s, cold <= 10 s, RSS < 2 GB at 1,458,000 samples; cost linear in samples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
