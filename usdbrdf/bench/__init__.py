"""Benchmarks of the factorization against its baselines: suites, runner, reports, plots.

* :mod:`.suites` — the inputs (ABC-MERL, RGL files, the stiff suite);
* :mod:`.runner` — material × configuration rows, resumable (results.jsonl);
* :mod:`.report` — CSV, JSON, Markdown, the Pareto front;
* :mod:`.plots` — error against fit time, texture bytes and render time;
* :mod:`.make_docs` — the one command that regenerates docs/accuracy.md and docs/factorization.md.
"""

from .pareto import pareto_front

__all__ = ["pareto_front"]
