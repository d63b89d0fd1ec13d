"""Many measurements to many material assets: in-process, on a local process pool, or on a Dask cluster.

Inputs (:func:`collect_inputs`) are measurement files, folders (searched
recursively for the extensions of the :mod:`usdbrdf.formats` registry) and
manifests:

* ``.txt``: one path per line, optionally followed by ``key=value`` settings
  (``resolution=32 layout=pq refine=false name=felt``); ``#`` starts a comment;
* ``.json``: a list whose items are paths or objects ``{"path": ..., <setting>: ...}``,
  or an object ``{"defaults": {...}, "inputs": [...]}``.

Relative paths in a manifest are relative to the manifest's folder. Settings
are the fields of :class:`~usdbrdf.settings.ConvertSettings`.

Every input becomes ``DIR/<name>/`` (``<name>`` from the file name, made
unique with ``_2``, ``_3``… in input order). Conversions go through the cache
(:mod:`usdbrdf.pipeline.cache`, default ``DIR/.cache``), so a rerun converts
nothing that is unchanged. One failing input is reported and does not stop
the others.

Executors (:func:`execute`): ``workers=1`` runs in this process; more use a
``concurrent.futures.ProcessPoolExecutor`` with the *spawn* start method
(JAX is not fork-safe: a forked child inherits its threads' locks); a Dask
``scheduler`` address sends the tasks to a ``dask.distributed`` cluster,
whose workers must see the input files, the cache folder and ``DIR`` at the
same paths (a shared file system). Workers write only into the cache; the
caller copies finished entries into ``DIR``.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable, Iterable, Sequence

from ..errors import InputError, UsdBrdfError
from ..factor.layouts import MAX_RESOLUTION
from ..reports import BatchReport
from ..settings import ConvertSettings, convert_settings
from .cache import Cache, cache_root, materialize

__all__ = [
    "BatchInput",
    "collect_inputs",
    "measurement_extensions",
    "parse_setting",
    "execute",
    "convert_task",
    "run_batch",
    "default_workers",
]

_SETTING_TYPES = {f.name: f.type for f in fields(ConvertSettings)}
_MANIFEST_SUFFIXES = (".txt", ".json")


@dataclass
class BatchInput:
    """One measurement to convert, with its per-file settings (``ConvertSettings`` field names)."""

    path: Path
    settings: dict = field(default_factory=dict)
    origin: str = ""  # the argument or manifest line it came from


def measurement_extensions() -> tuple[str, ...]:
    """File-name endings of every registered measurement format (lower case)."""
    from ..formats import formats

    return tuple(sorted({ext.lower() for spec in formats().values() for ext in spec.extensions}))


def parse_setting(key: str, value, where: str):
    """A per-file setting checked and converted to its type (``InputError`` naming ``where``)."""
    if key == "path":
        raise InputError(f"{where}: 'path' is not a setting")
    if key not in _SETTING_TYPES:
        raise InputError(f"{where}: unknown setting {key!r}; known: {', '.join(sorted(_SETTING_TYPES))}")
    if key in ("resolution", "budget"):
        if value in (None, "", "none"):
            return None
        low, high = (2, MAX_RESOLUTION) if key == "resolution" else (1, 1 << 40)
        try:
            value = int(value)
        except (TypeError, ValueError):
            raise InputError(f"{where}: {key} must be an integer, got {value!r}") from None
        if not low <= value <= high:
            raise InputError(f"{where}: {key} must be in [{low}, {high}], got {value}")
    elif key in ("refine", "keep_fallback"):
        if isinstance(value, str):
            low = value.strip().lower()
            if low not in ("true", "false", "1", "0", "yes", "no"):
                raise InputError(f"{where}: {key} must be true or false, got {value!r}")
            value = low in ("true", "1", "yes")
        value = bool(value)
    elif key == "smoothness":
        try:
            value = None if value in (None, "", "none") else float(value)
        except (TypeError, ValueError):
            raise InputError(f"{where}: smoothness must be a number, got {value!r}") from None
    elif key == "fallbacks":
        from ..settings import parse_fallbacks

        if isinstance(value, (list, tuple)):  # a JSON manifest's list
            value = ",".join(str(v) for v in value)
        try:
            value = parse_fallbacks(None if value is None else str(value))
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
    elif value is not None:
        value = str(value)
    return value


def _manifest_txt(path: Path) -> list[BatchInput]:
    out = []
    for n, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        first, *rest = line.split()
        where = f"{path}:{n}"
        settings = {}
        for item in rest:
            if "=" not in item:
                raise InputError(f"{where}: expected key=value after the path, got {item!r}")
            k, v = item.split("=", 1)
            settings[k] = parse_setting(k, v, where)
        out.append(BatchInput((path.parent / first), settings, where))
    return out


def _manifest_json(path: Path) -> list[BatchInput]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    defaults = {}
    if isinstance(doc, dict):
        defaults = doc.get("defaults", {}) or {}
        doc = doc.get("inputs")
    if not isinstance(doc, list) or not isinstance(defaults, dict):
        raise InputError(f"{path}: expected a list of inputs or {{'defaults': {{...}}, 'inputs': [...]}}")
    base = {k: parse_setting(k, v, f"{path}: defaults") for k, v in defaults.items()}
    out = []
    for i, item in enumerate(doc):
        where = f"{path}: inputs[{i}]"
        if isinstance(item, str):
            item = {"path": item}
        if not isinstance(item, dict) or not isinstance(item.get("path"), str):
            raise InputError(f"{where}: expected a path or an object with a 'path' string")
        settings = dict(base)
        settings.update({k: parse_setting(k, v, where) for k, v in item.items() if k != "path"})
        out.append(BatchInput(path.parent / item["path"], settings, where))
    return out


def collect_inputs(args: Iterable[str | Path]) -> list[BatchInput]:
    """Expand files, folders and manifests into the list of measurements, in a stable order.

    A missing path is an ``InputError`` (nothing would be converted as asked);
    a folder without any measurement is one too.
    """
    exts = measurement_extensions()
    out: list[BatchInput] = []
    for arg in args:
        p = Path(arg)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.name.lower().endswith(exts)
                           and not any(part.startswith(".") for part in q.relative_to(p).parts))
            if not found:
                raise InputError(f"{p}: no measurement files ({', '.join(exts)}) in this folder")
            out.extend(BatchInput(q, {}, str(arg)) for q in found)
        elif p.is_file() and p.suffix.lower() in _MANIFEST_SUFFIXES and not p.name.lower().endswith(exts):
            out.extend(_manifest_json(p) if p.suffix.lower() == ".json" else _manifest_txt(p))
        elif p.exists() or p.suffix.lower() not in _MANIFEST_SUFFIXES:
            out.append(BatchInput(p, {}, str(arg)))  # missing measurement files fail on their own
        else:
            raise InputError(f"{p}: no such manifest")
    return out


# --- execution -----------------------------------------------------------------------------


def default_workers() -> int:
    """Local worker processes by default: one per CPU core."""
    return max(1, os.cpu_count() or 1)


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, UsdBrdfError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def convert_task(task: dict) -> dict:
    """Run one conversion task (a plain dict, so it pickles anywhere); never raises.

    ``task``: ``source``, ``settings`` (ConvertSettings fields), ``cache``
    (folder), optional ``sha256``. Returns ``{"ok": True, "entry": ..., "cached": bool,
    "seconds": ...}`` or ``{"ok": False, "error": "..."}``.
    """
    t0 = time.perf_counter()
    try:
        import usdbrdf.usd  # noqa: F401  (registers the schema before any USD use in a fresh worker)

        entry, cached = Cache(task["cache"]).get_or_convert(
            task["source"], ConvertSettings(**task["settings"]), sha256=task.get("sha256"),
        )
        return {"ok": True, "entry": entry, "cached": cached, "seconds": time.perf_counter() - t0}
    except Exception as exc:  # one failed input must not stop the others
        result = {"ok": False, "error": _error_text(exc), "seconds": time.perf_counter() - t0}
        if not isinstance(exc, UsdBrdfError):
            result["traceback"] = traceback.format_exc(limit=6)
        return result


def check_scheduler(address: str | None) -> None:
    """Refuse, before any work, a ``--scheduler`` that is no Dask address: ``[tcp|tls|ucx]://host:port`` or an
    in-process ``inproc://…`` one."""
    import re

    if address is None:
        return
    ok = re.fullmatch(r"(?:(?:tcp|tls|ucx)://)?\[?[A-Za-z0-9_.:-]+?\]?:\d{1,5}/?", str(address)) or \
        re.fullmatch(r"inproc://\S+", str(address))
    if not ok:
        raise InputError(f"--scheduler: expected a Dask scheduler address such as tcp://host:8786, got {address!r}")


def _dask_client(address: str):
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError(
            "--scheduler needs dask.distributed: pip install 'usdbrdf[dask]' (or 'dask[distributed]')"
        ) from None
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {address!r}: {' '.join(str(exc).split())}") from None


def execute(tasks: Sequence[dict], workers: int = 1, scheduler: str | None = None,
            on_done: Callable[[int, dict], None] | None = None, fn: Callable[[dict], dict] = convert_task) -> list[dict]:
    """Run ``fn`` on every task; results in task order. ``on_done(index, result)`` as each finishes.

    ``scheduler``: a Dask scheduler address (wins over ``workers``); else
    ``workers`` > 1 runs a spawn-context process pool, 1 runs here.
    A task whose worker dies is reported as failed, the rest go on.
    """
    on_done = on_done or (lambda i, r: None)
    results: list[dict | None] = [None] * len(tasks)

    def done(i, result):
        results[i] = result
        on_done(i, result)

    if not tasks:
        return []
    if scheduler:
        from dask.distributed import as_completed

        client = _dask_client(scheduler)
        try:
            futures = {client.submit(fn, t, pure=False): i for i, t in enumerate(tasks)}
            for fut in as_completed(list(futures)):
                try:
                    result = fut.result()
                except Exception as exc:  # the worker or the transport failed
                    result = {"ok": False, "error": f"dask: {_error_text(exc)}"}
                done(futures[fut], result)
        finally:
            client.close()
    elif workers > 1 and len(tasks) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as pool:
            futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            for fut in as_completed(futures):
                try:
                    result = fut.result()
                except Exception as exc:  # e.g. BrokenProcessPool: a worker died
                    result = {"ok": False, "error": f"worker process failed: {_error_text(exc)}"}
                done(futures[fut], result)
    else:
        for i, t in enumerate(tasks):
            done(i, fn(t))
    return results  # type: ignore[return-value]


# --- the batch command ---------------------------------------------------------------------


def _unique_names(items: list[BatchInput]) -> list[str]:
    """One asset name per input, distinct across all of them (case-insensitively, for file systems that fold
    case): a repeated base name gets the first free ``_2``, ``_3``, … that no other input's name takes
    (``a/pw``, ``b/pw`` and ``pw_2`` become pw, pw_3 and pw_2)."""
    from ..convert import asset_name_for

    bases = [item.settings.get("name") or asset_name_for(item.path) for item in items]
    taken = {b.lower() for b in bases}
    used: set[str] = set()
    names = []
    for base in bases:
        name, n = base, 1
        while name.lower() in used or (n > 1 and name.lower() in taken):
            n += 1
            name = f"{base}_{n}"
        used.add(name.lower())
        names.append(name)
    return names


def run_batch(
    inputs: Sequence[str | Path] | Sequence[BatchInput],
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    cache_dir: str | Path | None = None,
    defaults: dict | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> BatchReport:
    """Convert every input into ``out_dir/<name>/``; returns the summary (``failed`` > 0 when any failed).

    Args:
        inputs: paths (files, folders, manifests) or :class:`BatchInput`.
        out_dir: output folder; each asset folder in it is replaced atomically.
        workers: local worker processes (default: one per core; 1 = in this process).
        scheduler: Dask scheduler address (e.g. ``tcp://host:8786``); wins over ``workers``.
        cache_dir: cache folder (default ``out_dir/.cache``).
        defaults: settings for every input (per-file settings win).
        progress: ``progress(stage, fraction)`` callback.
    """
    from ..samples import file_sha256

    t0 = time.perf_counter()
    check_scheduler(scheduler)
    progress = progress or (lambda stage, fraction: None)
    out_dir = Path(out_dir).absolute()
    cache = cache_root(cache_dir, out_dir)
    items = [i for i in inputs if isinstance(i, BatchInput)]
    if len(items) < len(inputs):
        items = collect_inputs(i for i in inputs if not isinstance(i, BatchInput))
    if not items:
        raise InputError("no inputs")
    # a default left None is no setting: the ConvertSettings field's own default applies
    base = {k: parse_setting(k, v, "defaults") for k, v in (defaults or {}).items() if v is not None}
    convert_settings(**base)  # a bad option is refused before any work, as convert refuses it
    names = _unique_names(items)
    rows: list[dict] = []
    tasks, task_rows = [], []
    for item, name in zip(items, names):
        settings = {**base, **item.settings, "name": name}
        row = {"input": str(item.path), "name": name, "output": str(out_dir / name), "status": None}
        rows.append(row)
        try:
            cs = ConvertSettings(**settings)
            if not item.path.is_file():
                raise InputError(f"{item.path}: no such file" if not item.path.exists() else f"{item.path}: not a regular file")
            sha = file_sha256(item.path)
        except (InputError, OSError, TypeError) as exc:
            row.update(status="failed", error=_error_text(exc))
            continue
        row.update(resolution=cs.resolution, layout=cs.layout, sha256=sha)
        tasks.append({"source": str(item.path.absolute()), "settings": cs.to_dict(), "cache": str(cache), "sha256": sha})
        task_rows.append(row)
    finished = 0

    def on_done(i, result):
        nonlocal finished
        finished += 1
        progress("convert", finished / len(tasks))

    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    results = execute(tasks, workers=workers, scheduler=scheduler, on_done=on_done)
    for row, task, result in zip(task_rows, tasks, results):
        row["seconds"] = result.get("seconds")
        if not result["ok"]:
            row.update(status="failed", error=result["error"])
            continue
        entry = result["entry"]
        try:
            dest = out_dir / row["name"]
            source_text = os.path.relpath(task["source"], dest)
            asset = materialize(entry, dest, source_text)
        except (UsdBrdfError, OSError) as exc:
            row.update(status="failed", error=_error_text(exc))
            continue
        row.update(
            status="fallback" if entry.get("fallback_only") else "reused" if result["cached"] else "converted",
            asset=str(Path(asset["layer_path"]).relative_to(out_dir)),
            texture_bytes=asset["texture_bytes"],
            key=entry["key"],
            log_rmse=entry["fit"].get("log_rmse"),
            fitted_layout=entry["fit"].get("layout"),
            resolution=entry["asset"].get("resolution", row.get("resolution")),
        )
        if entry.get("fallback_only"):
            row.update(reason=entry["fallback_only"], cached=bool(result["cached"]))
        if entry.get("repaired"):
            row["note"] = entry["repaired"]
    def count(status: str) -> int:
        return sum(r["status"] == status for r in rows)

    return BatchReport(
        output_dir=str(out_dir),
        cache_dir=str(cache),
        executor=f"dask {scheduler}" if scheduler else (f"processes x{workers}" if workers > 1 and len(tasks) > 1 else "in-process"),
        inputs=len(rows),
        converted=count("converted"), reused=count("reused"), failed=count("failed"), fallback=count("fallback"),
        results=rows,
        seconds=time.perf_counter() - t0,
    )
