"""Progress on stderr (rich) behind the callbacks long library work accepts: one console, two bars.

Human-readable output goes to stderr so that ``--json`` output on stdout stays machine-readable. The CLI
(:mod:`usdbrdf.cli`) and ``python -m usdbrdf.bench.make_docs`` draw with these; the library itself only
calls the callbacks it is given.
"""

from __future__ import annotations

import contextlib

from rich.console import Console

__all__ = ["console", "stage_progress", "count_progress"]

#: The one stderr console of the command-line fronts.
console = Console(stderr=True)


@contextlib.contextmanager
def stage_progress(enabled: bool = True):
    """Yield a callback ``progress(stage: str, fraction: float)`` drawing one bar per stage on stderr."""
    if not enabled:
        yield lambda stage, fraction: None
        return
    from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description:<24}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    ) as bar:
        tasks: dict[str, TaskID] = {}

        def progress(stage: str, fraction: float) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=1.0)
            bar.update(tasks[stage], completed=min(max(float(fraction), 0.0), 1.0))

        yield progress


@contextlib.contextmanager
def count_progress(enabled: bool = True):
    """Yield ``progress(done, total, label)`` drawing one rich bar (rows done of all rows) on stderr."""
    if not enabled:
        yield lambda done, total, label: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description:<44}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=False) as bar:
        task = bar.add_task("bench", total=1)

        def progress(done: int, total: int, label: str) -> None:
            bar.update(task, completed=done, total=max(total, 1), description=label[:44])

        yield progress
