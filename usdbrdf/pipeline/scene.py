"""Convert only what a scene needs: measured materials bound to renderable geometry, overridden in a new layer.

**Marking a material as measured.** Apply ``UsdBrdfMeasuredMaterialAPI`` to the
Material and set ``usdbrdf:measurement`` to the measurement file (an asset
path, so it resolves against the layer that authored it); optionally
``usdbrdf:measurement:resolution`` (int) and ``usdbrdf:measurement:layout``
(token). The Material's own network (a UsdPreviewSurface placeholder, say) is
what renderers show until the scene is converted. :func:`mark_measured` does
this from Python::

    #usda 1.0
    def Material "Paper" (prepend apiSchemas = ["UsdBrdfMeasuredMaterialAPI"])
    {
        uniform asset usdbrdf:measurement = @../data/paper_white_rgb.bsdf@
        uniform int usdbrdf:measurement:resolution = 32
    }

**What counts as needed.** Every ``UsdGeom.Gprim`` (and every material-bind
``GeomSubset`` of one) on the composed stage, instance proxies included, whose
bound material (``UsdShade.MaterialBindingAPI.ComputeBoundMaterials``: direct,
collection and inherited bindings, for the all-purpose, ``preview`` and
``full`` material purposes) is measured, and that is *renderable*: active,
visible (``ComputeVisibility`` at the default time or at any authored time
sample of a visibility on its ancestor chain) and of purpose ``default`` or
``render``. A measured material with no renderable use is skipped with the
reason: ``unbound`` (no geometry resolves to it), or ``bound only to
invisible / inactive / guide / proxy prims`` (with those prims listed).
Inactive prims are found on a second view of the stage whose session layer
re-activates them.

**Settings per material.** Resolution: the material's own
``usdbrdf:measurement:resolution`` when authored; else ``resolution``; else,
with ``budget``, the largest power of two R in [4, 512] such that the texel
bytes of all needed distinct conversions — each texture R×R RGB half floats
(6·R² bytes), no mip chain; pinned materials at their own resolution — fit in
the budget (:func:`allocate_budget`); else what ``convert`` picks
(:func:`usdbrdf.factor.plan.recommended_resolution`: 64 for dense data, 32 for
sparse), so a file gets the same asset here as from ``convert``. Layout: the material's
``usdbrdf:measurement:layout``, else ``auto`` (as ``convert``: sums of lobes
judged by a probe render; without a resolution from the material, the CLI or
the budget, its candidates at their own resolution within 100 KB). Each distinct (measurement
content, settings) is converted once, through the cache.

**Output** (everything inside ``out_dir``)::

    out_dir/<scene stem>.usda   root layer: subLayers = [relative path of the scene];
                                one `over` per converted Material
    out_dir/materials/<name>_<key12>/   the converted asset (one resolution only)
    out_dir/report.json         converted, reused, skipped, failed materials with reasons
    out_dir/.cache/             conversions by content (see usdbrdf.pipeline.cache)

Each override *references* the converted asset's Material
(``prepend references = @./materials/…/<name>.usda@</<name>/Looks/<name>>``)
rather than authoring the network inline: the network stays one reusable,
validated asset, and the scene layer stays small and readable. A reference is
weaker than the scene's own opinions on the Material, so the override also
authors, as the strongest opinions, every surface output of the asset
(``outputs:surface`` → the fitted UsdPreviewSurface, ``outputs:glslfx:surface``
→ the Storm node, ``outputs:usdbrdf:surface`` → the factored node), blocks other
``outputs:*surface`` of the original (explicit empty connection list), and,
after composing the result, re-authors any property of the factored network
that a scene opinion (a placeholder shader with the same name, say) would
otherwise override. References, not payloads: a material is small and always
needed when its geometry is drawn.

The stage metadata that USD reads only from the root layer (``defaultPrim``,
``upAxis``, ``metersPerUnit``, time codes …) is copied to the new root layer.
Writes are atomic: conversions happen in the cache first; each material
folder and then the layer and the report are renamed into place, and material
folders no longer used are removed last. A run that fails or is interrupted
before its layer is in place removes the material folders it added, so
``out_dir`` is left as it was (the cache may keep finished conversions).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..atomic import OUTPUT_MARKER, atomic_path, check_output_dir, mark_output
from ..errors import InputError, UsdBrdfError
from ..jsonable import report_json
from ..factor.layouts import MAX_RESOLUTION, check_layout_name
from ..reports import SceneReport
from ..settings import ConvertSettings

__all__ = [
    "MEASURED_SCHEMA",
    "BUDGET_RESOLUTIONS",
    "mark_measured",
    "MaterialUse",
    "scan_scene",
    "texture_bytes_for",
    "allocate_budget",
    "convert_scene",
]

#: The applied API schema that marks a Material as measured (schema.usda).
MEASURED_SCHEMA = "UsdBrdfMeasuredMaterialAPI"
#: Resolutions the budget allocation chooses from.
BUDGET_RESOLUTIONS = (4, 8, 16, 32, 64, 128, 256, 512)
_PRIM_LIST_LIMIT = 20


def mark_measured(material, measurement: str, resolution: int | None = None, layout: str | None = None) -> None:
    """Apply UsdBrdfMeasuredMaterialAPI to a ``UsdShade.Material`` (or its prim) and author its attributes."""
    import usdbrdf.usd  # noqa: F401  (registers the schema)
    from pxr import Sdf

    prim = material.GetPrim() if hasattr(material, "GetPrim") else material
    prim.ApplyAPI(MEASURED_SCHEMA)
    prim.GetAttribute("usdbrdf:measurement").Set(Sdf.AssetPath(str(measurement)))
    if resolution is not None:
        prim.GetAttribute("usdbrdf:measurement:resolution").Set(int(resolution))
    if layout is not None:
        prim.GetAttribute("usdbrdf:measurement:layout").Set(str(layout))


# --- scanning ------------------------------------------------------------------------------


@dataclass
class MaterialUse:
    """Where a measured material is used: geometry prims with their status (renderable, invisible, inactive, guide, proxy)."""

    path: str
    uses: list = field(default_factory=list)  # [(prim path, status)]

    @property
    def renderable(self) -> list[str]:
        return [p for p, s in self.uses if s == "renderable"]

    def skip_reason(self) -> str | None:
        """None when some renderable geometry uses it; else why it is not needed."""
        if self.renderable:
            return None
        if not self.uses:
            return "unbound: no geometry resolves its material binding to this material"
        statuses = sorted({s for _, s in self.uses}, key=["invisible", "inactive", "guide", "proxy"].index)
        return "bound only to " + " or ".join(statuses) + " prims"


def _all_prims(stage, predicate):
    from pxr import Usd

    return Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(predicate))


def _visible(img, prim) -> bool:
    """Visible at the default time or at any authored time sample of a visibility up the chain."""
    from pxr import Usd, UsdGeom

    if img.ComputeVisibility(Usd.TimeCode.Default()) != UsdGeom.Tokens.invisible:
        return True
    times = set()
    p = prim
    while p and not p.IsPseudoRoot():
        attr = UsdGeom.Imageable(p).GetVisibilityAttr() if p.IsA(UsdGeom.Imageable) else None
        if attr:
            times.update(attr.GetTimeSamples())
        p = p.GetParent()
    return any(img.ComputeVisibility(Usd.TimeCode(t)) != UsdGeom.Tokens.invisible for t in sorted(times))


def _status(prim) -> str:
    from pxr import UsdGeom

    img = UsdGeom.Imageable(prim)
    purpose = img.ComputePurpose()
    if purpose == UsdGeom.Tokens.guide:
        return "guide"
    if purpose == UsdGeom.Tokens.proxy:
        return "proxy"
    return "renderable" if _visible(img, prim) else "invisible"


def _geometry(stage, predicate) -> list:
    """Gprims and their material-bind subsets: [(binding target prim, gprim)]."""
    from pxr import UsdGeom, UsdShade

    out = []
    for prim in _all_prims(stage, predicate):
        if prim.IsA(UsdGeom.Gprim):
            out.append((prim, prim))
            for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
                out.append((subset.GetPrim(), prim))
    return out


def _bound(targets: list) -> list[set]:
    """For each target prim, the paths of the materials bound to it for any material purpose."""
    from pxr import UsdShade

    out = [set() for _ in targets]
    if not targets:
        return out
    for purpose in (UsdShade.Tokens.allPurpose, UsdShade.Tokens.preview, UsdShade.Tokens.full):
        materials, _ = UsdShade.MaterialBindingAPI.ComputeBoundMaterials(targets, purpose)
        for i, mat in enumerate(materials):
            if mat:
                out[i].add(str(mat.GetPath()))
    return out


def _reactivated_view(stage):
    """The same layers with every inactive prim re-activated in a session layer (to see their bindings)."""
    from pxr import Sdf, Usd

    session = Sdf.Layer.CreateAnonymous("usdbrdf-reactivate.usda")
    view = Usd.Stage.Open(stage.GetRootLayer(), session, Usd.Stage.LoadAll)
    view.SetEditTarget(view.GetSessionLayer())
    for _ in range(64):  # each round can reveal inactive prims below re-activated ones
        inactive = [p for p in _all_prims(view, Usd.PrimAllPrimsPredicate) if not p.IsActive()]
        if not inactive:
            break
        for p in inactive:
            if not p.IsInstanceProxy():
                p.SetActive(True)
    return view


def scan_scene(stage) -> dict[str, MaterialUse]:
    """Measured materials of ``stage`` (by path) with the geometry that uses them and its status."""
    from pxr import Usd, UsdShade

    measured = {}
    any_inactive = False
    for prim in _all_prims(stage, Usd.PrimAllPrimsPredicate):
        if prim.IsA(UsdShade.Material) and prim.HasAPI(MEASURED_SCHEMA):
            measured[str(prim.GetPath())] = MaterialUse(str(prim.GetPath()))
        any_inactive = any_inactive or not prim.IsActive()
    if not measured:
        return measured
    geometry = _geometry(stage, Usd.PrimDefaultPredicate)
    seen = set()
    for (target, gprim), mats in zip(geometry, _bound([t for t, _ in geometry])):
        seen.add(str(target.GetPath()))
        mats = mats & measured.keys()
        if mats:
            status = _status(gprim)
            for m in mats:
                measured[m].uses.append((str(target.GetPath()), status))
    if any_inactive:  # inactive geometry (and what lies below it) shows only on a re-activated view
        view = _reactivated_view(stage)
        hidden = [(t, g) for t, g in _geometry(view, Usd.PrimDefaultPredicate) if str(t.GetPath()) not in seen]
        for (target, _), mats in zip(hidden, _bound([t for t, _ in hidden])):
            for m in mats & measured.keys():
                measured[m].uses.append((str(target.GetPath()), "inactive"))
    for use in measured.values():
        use.uses.sort()
    return measured


# --- settings and budget -------------------------------------------------------------------


def texture_bytes_for(layout: str, resolution: int) -> int:
    """Half-float texel bytes that converting with ``layout`` at ``resolution`` may take on any measurement
    (:meth:`usdbrdf.factor.FitPlan.texture_bytes`: ``auto`` and ``recommended`` count their largest candidate)."""
    from ..factor import FitPlan

    return FitPlan.of(layout=layout, resolution=resolution).texture_bytes()


def allocate_budget(free: list[str], pinned_bytes: int, budget: int) -> tuple[int, int]:
    """Largest R of :data:`BUDGET_RESOLUTIONS` with ``pinned_bytes + Σ texture_bytes_for(layout, R) ≤ budget``.

    ``free``: the layout of each distinct conversion whose resolution is not
    pinned. Returns (R, total bytes); ``InputError`` when even the smallest R
    does not fit.
    """
    best = None
    for r in BUDGET_RESOLUTIONS:
        total = pinned_bytes + sum(texture_bytes_for(lay, r) for lay in free)
        if total <= budget:
            best = (r, total)
    if best is None:
        need = pinned_bytes + sum(texture_bytes_for(lay, BUDGET_RESOLUTIONS[0]) for lay in free)
        raise InputError(
            f"--budget {budget} bytes is too small: the needed materials take {need} bytes of texels "
            f"even at resolution {BUDGET_RESOLUTIONS[0]} (pinned materials: {pinned_bytes})"
        )
    return best


@dataclass
class _Job:
    """One needed material: where its measurement is and how to convert it."""

    path: str
    authored: str
    source: Path
    sha256: str
    layout: str
    resolution: int | None  # pinned by the material, or None
    pinned: bool = False
    name: str = ""
    key: str = ""
    row: dict = field(default_factory=dict)


def _measurement_of(prim) -> tuple[str, Path]:
    """(authored path, resolved file) of a measured material; InputError saying why when it does not resolve."""
    from pxr import Ar, Sdf

    attr = prim.GetAttribute("usdbrdf:measurement")
    value = attr.Get() if attr else None
    if value is not None and not isinstance(value, Sdf.AssetPath):
        raise InputError(f"usdbrdf:measurement is authored as {attr.GetTypeName()} {value!r}; it must be an "
                         "asset path (asset usdbrdf:measurement = @./file.bsdf@)")
    if not value or not value.path:
        raise InputError("no usdbrdf:measurement authored")
    if value.resolvedPath:
        if Ar.IsPackageRelativePath(value.resolvedPath):
            raise InputError(f"measurement {value.path!r} is inside a package ({value.resolvedPath}); extract it first")
        return value.path, Path(value.resolvedPath)
    stack = attr.GetPropertyStack()
    anchored = Sdf.ComputeAssetPathRelativeToLayer(stack[0].layer, value.path) if stack else value.path
    raise InputError(f"measurement {value.path!r} not found (resolved against {stack[0].layer.identifier if stack else '?'}: {anchored})")


def _plan(prim, resolution_cli: int | None) -> _Job:
    from ..samples import file_sha256

    authored, source = _measurement_of(prim)
    layout = ConvertSettings.layout
    attr = prim.GetAttribute("usdbrdf:measurement:layout")
    if attr and attr.HasAuthoredValue():
        value = attr.Get()
        if not isinstance(value, str):
            raise InputError(f"usdbrdf:measurement:layout must be a token or string, got {value!r} "
                             f"({attr.GetTypeName()})")
        layout = value
        check_layout_name(layout)  # InputError for an unknown name
    pinned = None
    attr = prim.GetAttribute("usdbrdf:measurement:resolution")
    if attr and attr.HasAuthoredValue():
        value = attr.Get()
        if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= MAX_RESOLUTION:
            raise InputError(f"usdbrdf:measurement:resolution must be an int in [2, {MAX_RESOLUTION}], got "
                             f"{value!r} ({attr.GetTypeName()})")
        pinned = value
    try:
        sha = file_sha256(source)
    except OSError as exc:
        raise InputError(f"{source}: cannot read the measurement ({exc.strerror or exc})") from None
    job = _Job(str(prim.GetPath()), authored, source, sha, layout, pinned if pinned is not None else resolution_cli)
    job.pinned = pinned is not None
    return job


# --- authoring the override layer ----------------------------------------------------------


def _rel(path: str | Path, start: Path) -> str:
    """``./``-prefixed relative path when one exists (same drive), else the absolute path."""
    try:
        rel = os.path.relpath(path, start)
    except ValueError:
        return str(Path(path).absolute())
    rel = rel.replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


_ROOT_SKIP_KEYS = {"subLayers", "subLayerOffsets", "primChildren", "documentation", "comment"}


def _author_root(layer, scene_layer, out_dir: Path, scene_path: Path) -> None:
    from .. import __version__

    for key in scene_layer.pseudoRoot.ListInfoKeys():
        if key not in _ROOT_SKIP_KEYS:
            layer.pseudoRoot.SetInfo(key, scene_layer.pseudoRoot.GetInfo(key))
    layer.documentation = (
        f"usdbrdf {__version__}: {scene_path.name} with its measured materials replaced by factored "
        "networks (usdbrdf scene). Generated; edit the scene, not this layer."
    )
    layer.subLayerPaths.append(_rel(scene_path, out_dir))


def _author_override(layer, out_path: str, asset_ref: str, asset_material: str, asset_stage, scene_stage):
    """The ``over`` of one material: reference + explicit surface outputs + blocked foreign surface outputs."""
    from pxr import Sdf, UsdShade

    spec = Sdf.CreatePrimInLayer(layer, out_path)
    spec.referenceList.Prepend(Sdf.Reference(asset_ref, asset_material))
    src = Sdf.Path(asset_material)
    dst = Sdf.Path(out_path)
    asset_mat = UsdShade.Material(asset_stage.GetPrimAtPath(asset_material))
    names = set()
    for output in asset_mat.GetOutputs():
        attr = output.GetAttr()
        names.add(attr.GetName())
        a = Sdf.AttributeSpec(spec, attr.GetName(), attr.GetTypeName())
        a.connectionPathList.explicitItems = [c.ReplacePrefix(src, dst) for c in attr.GetConnections()]
    blocked = []
    original = UsdShade.Material(scene_stage.GetPrimAtPath(out_path))
    for output in original.GetOutputs() if original else []:
        attr = output.GetAttr()
        name = attr.GetName()
        if name in names or not (name == "outputs:surface" or name.endswith(":surface")):
            continue
        if attr.HasAuthoredConnections():
            a = Sdf.AttributeSpec(spec, name, attr.GetTypeName())
            a.connectionPathList.ClearEditsAndMakeExplicit()
            blocked.append(name)
    return blocked


def _same(a, b) -> bool:
    from pxr import Sdf

    if isinstance(a, Sdf.AssetPath) or isinstance(b, Sdf.AssetPath):
        ra = a.resolvedPath if isinstance(a, Sdf.AssetPath) else None
        rb = b.resolvedPath if isinstance(b, Sdf.AssetPath) else None
        return ra == rb and bool(ra)
    return a == b


def _fix_collisions(layer, out_stage, out_path: str, asset_stage, asset_material: str, out_dir: Path) -> list[str]:
    """Re-author, in ``layer``, every property of the factored network whose composed value differs from the asset's."""
    from pxr import Sdf, Usd

    src, dst = Sdf.Path(asset_material), Sdf.Path(out_path)
    fixed = []
    for prim_a in Usd.PrimRange(asset_stage.GetPrimAtPath(asset_material)):
        path = prim_a.GetPath().ReplacePrefix(src, dst)
        prim_o = out_stage.GetPrimAtPath(path)
        if prim_o.GetTypeName() != prim_a.GetTypeName():
            Sdf.CreatePrimInLayer(layer, path).typeName = prim_a.GetTypeName()
            fixed.append(f"{path} (type)")
        for attr_a in prim_a.GetAuthoredAttributes():
            name = attr_a.GetName()
            attr_o = prim_o.GetAttribute(name)
            want_conn = [c.ReplacePrefix(src, dst) for c in attr_a.GetConnections()]
            value_a = attr_a.Get()
            ok_value = value_a is None or (attr_o and _same(value_a, attr_o.Get()))
            ok_conn = bool(attr_o) and list(attr_o.GetConnections()) == want_conn
            if ok_value and ok_conn:
                continue
            prim_spec = Sdf.CreatePrimInLayer(layer, path)
            spec = prim_spec.attributes.get(name) or Sdf.AttributeSpec(
                prim_spec, name, attr_a.GetTypeName(), attr_a.GetVariability()
            )
            if not ok_value:
                if value_a is not None and isinstance(value_a, Sdf.AssetPath):
                    value_a = Sdf.AssetPath(_rel(value_a.resolvedPath, out_dir))
                spec.default = value_a
            if not ok_conn:
                spec.connectionPathList.explicitItems = want_conn
            fixed.append(str(path.AppendProperty(name)))
        if path == dst:
            continue  # extra interface inputs on the Material itself feed nothing of ours
        # Inputs that only the scene authors on a node of ours (a placeholder's metallic, say) are blocked.
        own = {a.GetName() for a in prim_a.GetAuthoredAttributes()}
        for attr_o in prim_o.GetAuthoredAttributes():
            name = attr_o.GetName()
            if name in own or not name.startswith("inputs:"):
                continue
            if not (attr_o.HasAuthoredValue() or attr_o.GetConnections()):
                continue
            prim_spec = Sdf.CreatePrimInLayer(layer, path)
            spec = prim_spec.attributes.get(name) or Sdf.AttributeSpec(
                prim_spec, name, attr_o.GetTypeName(), attr_o.GetVariability()
            )
            spec.default = Sdf.ValueBlock()
            if attr_o.GetConnections():
                spec.connectionPathList.ClearEditsAndMakeExplicit()
            fixed.append(f"{path.AppendProperty(name)} (blocked)")
    return fixed


# --- the pipeline --------------------------------------------------------------------------


def _open_stage(path: Path):
    from ..usd.material import open_stage

    if not path.is_file():
        raise InputError(f"{path}: no such scene file")
    return open_stage(path, reload=False)


def _summary_of(entry: dict) -> dict:
    fit = entry.get("fit", {})
    return {k: fit.get(k) for k in ("log_rmse", "cos_nrmse", "rel_rmse")} | {"preview_log_rmse": entry.get("preview", {}).get("log_rmse")}


def _claim_output_dir(out_dir: Path) -> None:
    """Refuse an ``out_dir`` the tool did not write (:func:`usdbrdf.atomic.check_output_dir`) or whose
    ``materials`` is not a real folder, before any work; then mark it as an output."""
    check_output_dir(out_dir)
    materials = out_dir / "materials"
    if materials.is_symlink() or (materials.exists() and not materials.is_dir()):
        raise InputError(f"{materials}: not a real folder (a link or a file); the scene's materials are written "
                         "only inside the output folder: remove it or choose another -o")
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / OUTPUT_MARKER).is_file():
        mark_output(out_dir, "scene: the materials/ folders it wrote are replaced or removed by the next run")


def _write_report(out_dir: Path, report: SceneReport, t0: float) -> None:
    report.seconds = time.perf_counter() - t0
    with atomic_path(out_dir / "report.json") as tmp:
        tmp.write_text(report_json(report.to_dict()), encoding="utf-8")


def _plan_jobs(stage, uses: dict[str, MaterialUse], resolution: int | None) -> tuple[dict[str, dict], list[_Job]]:
    """Plan: a report row per used material (skipped, failed or to convert) and a job per material to convert."""
    rows: dict[str, dict] = {}
    jobs: list[_Job] = []
    for path, use in sorted(uses.items()):
        row = {"path": path, "status": None}
        rows[path] = row
        prim = stage.GetPrimAtPath(path)
        reason = use.skip_reason()
        renderable = use.renderable
        if renderable:
            row["bound_prims"] = renderable[:_PRIM_LIST_LIMIT]
        if reason is None and prim.IsInstanceProxy():
            reason = "inside an instance: an instance proxy cannot be overridden (make it uninstanced or bind a material outside)"
        if reason is not None:
            row.update(status="skipped", reason=reason)
            if use.uses:
                row["bound_to"] = [{"prim": p, "status": s} for p, s in use.uses[:_PRIM_LIST_LIMIT]]
            continue
        row["bound_prim_count"] = len(renderable)
        try:
            job = _plan(prim, resolution)
        except InputError as exc:
            row.update(status="failed", reason=str(exc))
            continue
        row["measurement"] = {"authored": job.authored, "resolved": str(job.source), "sha256": job.sha256}
        job.row = row
        jobs.append(job)
    return rows, jobs


def _allocate_resolutions(jobs: list[_Job], resolution: int | None, budget: int | None) -> dict:
    """Set each job's resolution (pinned > ``resolution`` > ``budget`` > None: convert decides) and return the
    report's ``allocation``."""
    allocation = {"mode": "resolution" if resolution is not None else "default"}
    if budget is not None:
        pinned = {(j.sha256, j.layout, j.resolution) for j in jobs if j.pinned and j.resolution is not None}
        free = sorted({(j.sha256, j.layout) for j in jobs if not j.pinned})
        pinned_bytes = sum(texture_bytes_for(lay, r) for _, lay, r in pinned)
        r, total = allocate_budget([lay for _, lay in free], pinned_bytes, budget) if jobs else (None, 0)
        allocation = {"mode": "budget", "budget": budget, "resolution": r, "texel_bytes": total, "pinned_bytes": pinned_bytes}
        for j in jobs:
            if not j.pinned:
                j.resolution = r
    # No resolution from the material, the caller or the budget: None, and convert decides from the data
    # (usdbrdf.factor.plan.recommended_resolution for a named layout; auto's candidates at their own).
    return allocation


def _write_root_layer(out_layer_path: Path, stage, out_dir: Path, scene: Path, converted: list) -> str:
    """Author the root layer (a sublayer of the scene and one override per converted material), compose it,
    re-author what the scene still overrides, and rename it into place; returns its text."""
    from pxr import Sdf, Usd

    from ..usd.material import save_layer

    with atomic_path(out_layer_path) as tmp:
        layer = Sdf.Layer.CreateNew(str(tmp), args={"format": "usda"})
        _author_root(layer, stage.GetRootLayer(), out_dir, scene)
        asset_stages = {}
        for j, entry, asset in converted:
            if asset["layer_path"] not in asset_stages:
                asset_stages[asset["layer_path"]] = Usd.Stage.Open(asset["layer_path"])
            blocked = _author_override(layer, j.path, _rel(asset["layer_path"], out_dir), asset["material"],
                                       asset_stages[asset["layer_path"]], stage)
            if blocked:
                j.row["blocked_outputs"] = blocked
        save_layer(layer)
        out_stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
        for round_ in range(2):
            fixes = {}
            for j, entry, asset in converted:
                fixed = _fix_collisions(layer, out_stage, j.path, asset_stages[asset["layer_path"]], asset["material"], out_dir)
                if fixed:
                    fixes[j.path] = fixed
            if not fixes:
                break
            if round_ == 1:
                raise UsdBrdfError(f"factored networks still overridden by the scene after re-authoring: {fixes}")
            for j, entry, asset in converted:
                if j.path in fixes:
                    j.row["reauthored"] = fixes[j.path]
            save_layer(layer)
        del out_stage, asset_stages
        text = layer.ExportToString()
        del layer
    return text


def _conversion_tasks(jobs: list[_Job], refine: bool | None, cache_root: Path,
                      keep_fallback: bool = False, smoothness: float | None = None) -> tuple[list[dict], list[list[_Job]]]:
    """One conversion task (:func:`usdbrdf.pipeline.batch.execute`) per distinct (measurement content, settings),
    and the jobs each serves; names each job's asset and cache key."""
    from ..convert import asset_name_for
    from ..settings import convert_settings
    from .cache import cache_key

    # the name comes from the first material (path order)
    groups: dict[tuple, list[_Job]] = {}
    for j in jobs:
        groups.setdefault((j.sha256, j.layout, j.resolution), []).append(j)
    tasks, task_groups = [], []
    for (sha, layout, res), members in groups.items():
        name = asset_name_for(members[0].source)
        # at a resolution the scene chose, the conversion may take what its largest candidate needs there (and
        # no more: a residual table beside it would break the scene's budget)
        share = texture_bytes_for(layout, res) if res is not None else None
        settings = convert_settings(name=name, layout=layout, resolution=res, refine=refine, budget=share,
                                    keep_fallback=keep_fallback or None, smoothness=smoothness)
        key = cache_key(sha, settings)
        for j in members:
            j.name, j.key = name, key
        tasks.append({"source": str(members[0].source), "settings": settings.to_dict(), "cache": str(cache_root), "sha256": sha})
        task_groups.append(members)
    return tasks, task_groups


def convert_scene(
    scene: str | Path,
    out_dir: str | Path,
    budget: int | None = None,
    resolution: int | None = None,
    refine: bool | None = None,
    verify: bool = False,
    cache_dir: str | Path | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    progress: Callable[[str, float], None] | None = None,
    verify_options: dict | None = None,
    keep_fallback: bool = False,
    smoothness: float | None = None,
) -> SceneReport:
    """Convert the measured materials that ``scene`` renders and write the overriding root layer into ``out_dir``.

    Args:
        scene: the scene's root layer.
        out_dir: output folder (created); nothing is written outside it
            (unless ``cache_dir`` points elsewhere).
        budget: total texel bytes for the materials whose resolution is not
            pinned (:func:`allocate_budget`); exclusive with ``resolution``.
        resolution: texels per side for the materials whose resolution is not pinned.
        refine: refine the factorization (``convert_measurement(refine=...)``; None: the
            :class:`usdbrdf.settings.ConvertSettings` default, on).
        verify: render the result with :func:`usdbrdf.verify.verify` into ``out_dir/verify``.
        cache_dir: conversion cache (default ``out_dir/.cache``).
        workers, scheduler: how conversions run (:func:`usdbrdf.pipeline.batch.execute`).
        progress: ``progress(stage, fraction)`` callback.
        verify_options: extra keyword arguments of :func:`usdbrdf.verify.verify`.
        keep_fallback: where a material's factorization is refused, override it with an asset that keeps the
            fitted fallbacks only (status ``fallback``, with the reason) instead of reporting it failed.
        smoothness: λ of every conversion's log solve (None: the fit's default, see
            :data:`usdbrdf.factor.fit.SPARSE_SMOOTHNESS`).

    Returns:
        The report (``to_dict()`` is ``out_dir/report.json``); ``failed`` > 0
        when a needed material could not be converted (its original network
        is then left as it was).
    """
    import usdbrdf.usd  # noqa: F401  (registers the schemas before the stage is opened)

    from .. import __version__
    from ..settings import convert_settings
    from .batch import check_scheduler, execute
    from .cache import _forget_layer, materialize
    from .cache import cache_root as cache_folder

    t0 = time.perf_counter()
    progress = progress or (lambda stage, fraction: None)
    if budget is not None and resolution is not None:
        raise InputError("give --resolution or --budget, not both")
    convert_settings(budget=budget, resolution=resolution, refine=refine, smoothness=smoothness)  # checked as convert checks them
    check_scheduler(scheduler)
    if verify:
        try:
            from ..verify import verify as run_verify
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("usdbrdf.verify"):
                raise InputError("--verify: verification is unavailable (usdbrdf.verify is not installed)") from None
            raise
    scene = Path(scene).absolute()
    out_dir = Path(out_dir).absolute()
    out_layer_path = out_dir / f"{scene.stem}.usda"
    if out_layer_path == scene:
        raise InputError(f"{out_dir}: would overwrite the scene itself; choose another output folder")
    cache_root = cache_folder(cache_dir, out_dir)
    check_output_dir(out_dir)  # a folder the tool did not write is refused before anything is read
    stage = _open_stage(scene)  # and a scene that does not compose before the output is claimed
    _claim_output_dir(out_dir)
    progress("scan scene", 0.0)
    uses = scan_scene(stage)
    progress("scan scene", 1.0)

    rows, jobs = _plan_jobs(stage, uses, resolution)

    allocation = _allocate_resolutions(jobs, resolution, budget)

    tasks, task_groups = _conversion_tasks(jobs, refine, cache_root, keep_fallback, smoothness)
    finished = 0

    def on_done(i, result):
        nonlocal finished
        finished += 1
        progress("convert", finished / len(tasks))

    if tasks:
        progress("convert", 0.0)
    results = execute(tasks, workers=workers, scheduler=scheduler, on_done=on_done)

    # Materialize into out_dir/materials/ (each folder atomic; untouched when identical).
    materials_dir = out_dir / "materials"
    converted: list[tuple[_Job, dict, dict]] = []  # (job, entry, asset)
    created: list[Path] = []  # material folders this run added (removed again if it fails)
    try:
        for members, result in zip(task_groups, results):
            if not result["ok"]:
                for j in members:
                    j.row.update(status="failed", reason=result["error"])
                continue
            entry = result["entry"]
            folder = materials_dir / f"{members[0].name}_{entry['key'][:12]}"
            existed = folder.exists()
            try:
                asset = materialize(entry, folder, _rel(members[0].source, folder))
                if not existed:
                    created.append(folder)
            except (UsdBrdfError, OSError) as exc:
                for j in members:
                    j.row.update(status="failed", reason=f"could not write {folder}: {exc}")
                continue
            for n, j in enumerate(members):
                if n == 0:
                    status = "reused" if result["cached"] else "converted"
                    reason = "cache hit: converted earlier from the same measurement bytes and settings" if result["cached"] else None
                else:
                    status, reason = "reused", f"same measurement and settings as {members[0].path}"
                j.row.update(status=status, resolution=j.resolution if j.resolution is not None else
                             entry["asset"].get("resolution"),
                             layout=j.layout, fitted_layout=entry["fit"].get("layout"), key=entry["key"],
                             asset=str(Path(asset["layer_path"]).relative_to(out_dir)),
                             texture_bytes=asset["texture_bytes"], fit=_summary_of(entry))
                if n == 0 and entry.get("repaired"):
                    reason = entry["repaired"]
                if entry.get("fallback_only"):
                    status, reason = "fallback", entry["fallback_only"]
                    j.row["status"] = status
                if reason:
                    j.row["reason"] = reason
                if n == 0 and not result["cached"]:
                    j.row["convert_seconds"] = entry.get("seconds")
                converted.append((j, entry, asset))

        # The root layer: written beside its final place, composed, checked, renamed into place.
        progress("write layer", 0.0)
        out_dir.mkdir(parents=True, exist_ok=True)
        text = _write_root_layer(out_layer_path, stage, out_dir, scene, converted)
        _forget_layer(out_layer_path)
    except BaseException:
        # Leave out_dir as it was: the old layer still references only the old folders.
        for folder in created:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    progress("write layer", 1.0)

    # Material folders no longer referenced go last (after the new layer is in place).
    keep = {Path(a["dir"]).name for _, _, a in converted}
    removed = []
    if materials_dir.is_dir():
        for child in sorted(materials_dir.iterdir()):
            if (child.is_dir() and not child.is_symlink() and (child / OUTPUT_MARKER).is_file()
                    and child.name not in keep and not child.name.startswith(".")):
                shutil.rmtree(child)
                removed.append(child.name)

    ordered = [rows[p] for p in sorted(rows)]
    def count(status: str) -> int:
        return sum(r["status"] == status for r in ordered)

    report = SceneReport(
        usdbrdf=__version__,
        scene=str(scene),
        output_dir=str(out_dir),
        layer=str(out_layer_path),
        cache_dir=str(cache_root),
        settings={"refine": convert_settings(refine=refine).refine, "resolution": resolution, "budget": budget,
                  "allocation": allocation, "keep_fallback": bool(keep_fallback), "smoothness": smoothness},
        converted=count("converted"), reused=count("reused"), skipped=count("skipped"), failed=count("failed"),
        fallback=count("fallback"),
        texture_bytes=sum({a["dir"]: a["texture_bytes"] for _, _, a in converted}.values()),
        materials=ordered,
        removed_material_folders=removed,
        layer_sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
    )
    _write_report(out_dir, report, t0)
    if verify:
        progress("verify", 0.0)
        vreport = run_verify(out_layer_path, out_dir=out_dir / "verify", progress=progress, **(verify_options or {}))
        report.verify = {
            "report": str(out_dir / "verify" / "report.json"),
            "passed": vreport.passed,
            "materials": [
                {k: m.get(k) for k in ("path", "factored", "flip_factored", "flip_fallback", "psnr_factored")}
                for m in vreport.to_dict()["materials"]
            ],
        }
        progress("verify", 1.0)
        _write_report(out_dir, report, t0)
    return report
