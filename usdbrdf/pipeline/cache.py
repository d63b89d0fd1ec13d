"""Content-addressed cache of converted material assets: convert once, copy many times.

An entry is the asset folder that :func:`usdbrdf.convert.convert_measurement`
writes, plus ``entry.json`` (what the conversion reported), stored under::

    <root>/<key[:2]>/<key>/asset/...     the asset folder
    <root>/<key[:2]>/<key>/entry.json    key inputs, asset summary, fit errors, seconds

The key is the SHA-256 of a canonical JSON document holding the SHA-256 of
the measurement file's bytes, every setting that changes the asset's bytes
(:class:`ConvertSettings`, the asset name included: it names the prims and
texture files) and the package version. The measurement's *path* is not in
the key: moving or renaming a file does not invalidate its conversion.

Entries are immutable and prove themselves: ``entry.json`` holds the SHA-256
of every file of the asset, checked on every reuse; an entry that fails the
check (a file edited, truncated or deleted, an ``entry.json`` that does not
parse or lacks a field) is converted again and replaced, and the run says so
(``entry["repaired"]``). A new entry is written into a temporary folder beside
its place and renamed into place only when complete; when two writers race,
the first rename wins and the second discards its copy. So a reader sees an
entry whole or not at all; the temporaries of killed conversions are removed
by the next conversion beside them (:func:`usdbrdf.atomic.remove_dead_temporaries`).

:func:`materialize` copies an entry into an output folder (atomically, via
:func:`usdbrdf.atomic.atomic_dir`) and sets the recorded source path to the
caller's, so outputs say where *their* measurement lives.
"""

from __future__ import annotations

import filecmp
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from ..atomic import TEMP_OWNER, atomic_dir, owner_line, publish_modes, remove_dead_temporaries
from ..errors import InputError
from ..samples import file_sha256
from ..settings import ConvertSettings

__all__ = ["CACHE_FORMAT", "ConvertSettings", "Cache", "cache_key", "materialize", "trees_equal", "cache_root"]

#: Version of the entry layout; part of every key (2: entries carry the hashes of their files).
CACHE_FORMAT = 2


def cache_root(cache_dir: str | Path | None, out_dir: Path) -> Path:
    """The cache folder of a run: ``cache_dir`` (absolute) or ``out_dir/.cache``; refused before any work when it
    exists and is not a folder."""
    root = Path(cache_dir).absolute() if cache_dir else out_dir / ".cache"
    if root.is_symlink() or (root.exists() and not root.is_dir()):
        raise InputError(f"{root}: --cache-dir is not a folder; name a folder (new or a previous cache)")
    return root


def cache_key(measurement_sha256: str, settings: ConvertSettings) -> str:
    """Hex SHA-256 identifying the asset that ``settings`` make of the measurement with this hash: the fit
    plan's :meth:`~usdbrdf.factor.FitPlan.identity` and this folder's :data:`CACHE_FORMAT`."""
    from ..factor import FitPlan

    doc = {"cache_format": CACHE_FORMAT, **FitPlan(settings).identity(measurement_sha256)}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class Cache:
    """A cache folder (created on first write)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def entry_dir(self, key: str) -> Path:
        """Folder of the entry ``key`` (it may not exist)."""
        return self.root / key[:2] / key

    def lookup(self, key: str) -> dict | None:
        """The entry's ``entry.json`` (with ``asset_dir`` added), or None when absent or damaged (:meth:`check`)."""
        entry, _ = self.check(key)
        return entry

    def check(self, key: str) -> tuple[dict | None, str | None]:
        """(entry, None) for a sound entry; (None, None) when there is none; (None, why) when it is damaged: its
        ``entry.json`` unreadable or incomplete, or a file of the asset missing or not the bytes it recorded."""
        entry_dir = self.entry_dir(key)
        meta = entry_dir / "entry.json"
        if not entry_dir.exists():
            return None, None
        try:
            entry = json.loads(meta.read_text(encoding="utf-8"))
            files = dict(entry["files"])
            asset = entry["asset"]
            listed = [asset["layer"], *asset["textures"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return None, f"entry.json unreadable or incomplete ({type(exc).__name__})"
        asset_dir = entry_dir / "asset"
        if not set(listed) <= set(files):
            return None, "entry.json lists files it has no hash of"
        for rel, digest in files.items():
            path = asset_dir / rel
            if not path.is_file() or file_sha256(path) != digest:
                return None, f"{rel} is missing or not the bytes the entry recorded"
        entry["asset_dir"] = str(asset_dir)
        return entry, None

    def get_or_convert(self, source: str | Path, settings: ConvertSettings, sha256: str | None = None,
                       progress=None) -> tuple[dict, bool]:
        """The entry for ``source`` under ``settings`` and whether it came from the cache (True) or was converted now."""
        from ..samples import file_sha256

        sha256 = sha256 or file_sha256(source)
        key = cache_key(sha256, settings)
        entry, damaged = self.check(key)
        if entry is not None:
            return entry, True
        entry = self._convert(Path(source), settings, sha256, key, progress)
        if damaged:
            entry["repaired"] = f"cache entry {key[:12]} was damaged ({damaged}): converted again"
        return entry, False

    def _convert(self, source: Path, settings: ConvertSettings, sha256: str, key: str, progress) -> dict:
        from ..convert import convert_measurement

        final = self.entry_dir(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        remove_dead_temporaries(final.parent)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", suffix=".tmp", dir=final.parent))
        try:
            (tmp / TEMP_OWNER).write_text(owner_line(), encoding="utf-8")
            t0 = time.perf_counter()
            report = convert_measurement(
                source, tmp / "asset", name=settings.name, layout=settings.layout,
                resolution=settings.resolution, smoothness=settings.smoothness, refine=settings.refine,
                loss=settings.loss, color_space=settings.color_space, file_format=settings.file_format,
                format=settings.format, budget=settings.budget, judge=settings.judge,
                fallbacks=settings.fallbacks, keep_fallback=settings.keep_fallback, progress=progress,
            )
            asset, fit = report.asset, report.fit.to_dict()
            entry = {
                "key": key,
                "cache_format": CACHE_FORMAT,
                "measurement_sha256": sha256,
                "settings": settings.to_dict(),
                "converted_from": str(source),
                "asset": {k: asset[k] for k in ("layer", "material", "textures", "texture_bytes", "resolution")},
                "fit": {k: fit.get(k) for k in ("layout", "log_rmse", "cos_nrmse", "rel_rmse",
                                                          "fit_seconds", "iterations", "converged")},
                "preview": {k: v for k, v in report.preview.to_dict().items() if k != "inputs"},
                "seconds": time.perf_counter() - t0,
            }
            if report.fallback_only is not None:
                entry["fallback_only"] = report.fallback_only
            asset_root = tmp / "asset"
            entry["files"] = {p.relative_to(asset_root).as_posix(): file_sha256(p)
                              for p in sorted(asset_root.rglob("*")) if p.is_file()}
            (tmp / TEMP_OWNER).unlink()
            (tmp / "entry.json").write_text(json.dumps(entry, indent=2, sort_keys=True) + "\n", encoding="utf-8")
            publish_modes(tmp)  # a cache shared by a team is read by all of it
            try:
                os.rename(tmp, final)
            except OSError:
                # Another writer committed this key first (entries are immutable: use theirs),
                # or the entry there is damaged: move it aside and put this one in its place.
                if self.lookup(key) is None:
                    # no writer file in it: remove_dead_temporaries leaves it to this writer alone
                    trash = final.with_name(f".{key}.{os.getpid()}.damaged.tmp")
                    os.rename(final, trash)
                    os.rename(tmp, final)
                    shutil.rmtree(trash, ignore_errors=True)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        entry = self.lookup(key)
        if entry is None:
            raise InputError(f"{final}: cache entry vanished right after it was written")
        return entry


def _forget_layer(path: Path) -> None:
    """Reload a layer USD still holds under ``path`` (an earlier output at the same place)."""
    from pxr import Sdf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)


def trees_equal(a: Path, b: Path) -> bool:
    """Whether two folders hold the same relative file names with the same bytes (the marks of
    :mod:`usdbrdf.atomic`, :data:`~usdbrdf.atomic.OUTPUT_MARKER` and :data:`~usdbrdf.atomic.TEMP_OWNER`, aside)."""
    from ..atomic import OUTPUT_MARKER, TEMP_OWNER

    a, b = Path(a), Path(b)
    if not (a.is_dir() and b.is_dir()):
        return False

    def files(root: Path) -> list[Path]:
        return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file() and p.name not in (OUTPUT_MARKER, TEMP_OWNER))

    files_a, files_b = files(a), files(b)
    return files_a == files_b and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files_a)


def materialize(entry: dict, dest: str | Path, source_path: str | None = None) -> dict:
    """Copy the entry's asset folder to ``dest`` (replaced whole, atomically; untouched when already identical).

    ``source_path`` (a string, as it should be recorded; relative paths are
    read relative to the asset layer's folder) replaces the path recorded in
    the Material's ``usdbrdf:source:path``. Returns the asset summary with
    ``dir``, ``layer_path`` and ``written`` (False when ``dest`` already held
    exactly these bytes).
    """
    from pxr import Sdf, Tf

    from ..usd.material import save_layer

    dest = Path(dest)
    asset = dict(entry["asset"])
    layer_name = asset["layer"]
    written = False
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".stage", dir=dest.parent))
    try:
        shutil.copytree(entry["asset_dir"], staging, dirs_exist_ok=True)
        if source_path is not None:
            try:
                layer = Sdf.Layer.FindOrOpen(str(staging / layer_name))
            except Tf.ErrorException:
                layer = None
            if layer is None:
                raise InputError(f"{entry['asset_dir']}: the cached layer {layer_name} does not open")
            spec = layer.GetAttributeAtPath(Sdf.Path(asset["material"]).AppendProperty("usdbrdf:source:path"))
            if spec is None:
                raise InputError(f"{entry['asset_dir']}: cached asset has no usdbrdf:source:path")
            if spec.default != source_path:
                spec.default = source_path
                save_layer(layer)
            del layer, spec
        if not trees_equal(staging, dest):
            with atomic_dir(dest) as tmp:
                shutil.copytree(staging, tmp, dirs_exist_ok=True)
            _forget_layer(dest / layer_name)
            written = True
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    asset.update(dir=str(dest), layer_path=str(dest / layer_name), written=written)
    return asset
