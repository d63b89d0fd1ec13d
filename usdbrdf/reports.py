"""Typed reports: what `convert`, `fit`, `verify`, `batch` and `scene` return, and their JSON form.

Each report is a dataclass; :meth:`Report.to_dict` gives the JSON object the
README's command reference documents (``usdbrdf convert --json``, ``usdbrdf
fit --json``, ``verify``'s and ``scene``'s report.json, ``batch --json``). A field marked :func:`optional` is
left out of the JSON while it is None, so keys appear exactly where they did
when reports were built as dicts. Code reads the attributes; scripts read the
JSON.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Report", "FitReport", "RefineReport", "PreviewReport", "ConvertReport", "MaterialReport",
           "StormReport", "VerifyReport", "BatchReport", "SceneReport", "optional"]


def optional(default: Any = None) -> Any:
    """A field left out of :meth:`Report.to_dict` while it is None."""
    return field(default=default, metadata={"omit_none": True})


def _plain(value: Any) -> Any:
    if isinstance(value, Report):
        return value.to_dict()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


class Report:
    """Base of the typed reports: ``to_dict()`` in field order, optional fields dropped while None."""

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]  # every subclass is a dataclass
            value = getattr(self, f.name)
            if value is None and f.metadata.get("omit_none"):
                continue
            out[f.name] = _plain(value)
        return out


@dataclass
class RefineReport(Report):
    """The refinement of a fit (``fit.refine``): errors before and after and whether it was kept."""

    loss: str | None
    errors_before: dict | None
    errors_after: dict | None
    seconds: float | None
    accepted: bool | None
    measured_on: str | None = optional()
    accepted_by: str | None = optional()
    judge_before: float | None = optional()
    judge_after: float | None = optional()

    @classmethod
    def from_diagnostics(cls, ref: dict) -> RefineReport:
        """From ``Factorization.diagnostics["refine"]`` (:mod:`usdbrdf.factor.refine`, :mod:`usdbrdf.factor.lobes`)."""
        return cls(loss=ref.get("loss"), errors_before=ref.get("errors_before"),
                   errors_after=ref.get("errors_after"), seconds=ref.get("seconds"), accepted=ref.get("accepted"),
                   measured_on=ref.get("measured_on"), accepted_by=ref.get("accepted_by"),
                   judge_before=ref.get("judge_before"), judge_after=ref.get("judge_after"))


@dataclass
class FitReport(Report):
    """``usdbrdf fit --json`` and the ``fit`` of ``convert --json``: one factorization, its errors and cost."""

    source: str | None
    layout: str
    resolution: int
    samples: int
    valid_samples: int
    log_rmse: float | None
    cos_nrmse: float | None
    rel_rmse: float | None
    render_rmse: float | None
    fit_seconds: float | None
    wall_seconds: float
    iterations: int | None
    converged: bool | None
    texture_bytes: int
    holdout_errors: dict | None = optional()
    fit_samples: str | None = optional()
    refine: RefineReport | None = optional()
    judge: float | None = optional()
    candidates: list | None = optional()
    selected_by: str | None = optional()
    #: λ of the kept fit's log solve (``auto`` on sparse scattered data also tries SPARSE_SMOOTHNESS).
    smoothness: float | None = optional()
    #: Without a probe judge (``convert``): factored and fallback render_rmse on the same held-out samples, pooled
    #: and per channel, and how those samples were made (split and seed).
    held_out: dict | None = optional()
    #: Scattered data chosen on held-out samples: the kept settings fitted again on all samples (the fit the
    #: asset holds; :func:`usdbrdf.factor.lobes.refit_on_all_samples`): ``samples``, ``kept``, the choice's
    #: held-out render_rmse (which ``holdout_errors`` and ``held_out`` report) and the refit's on those samples.
    refit: dict | None = optional()
    output: str | None = optional()  # the .npz written (``usdbrdf fit`` only)

    @classmethod
    def of(cls, brdf, fac, wall_seconds: float) -> FitReport:
        """The report of factorization ``fac`` fitted to measurement ``brdf`` in ``wall_seconds``."""
        diag = fac.diagnostics
        errors = diag.get("errors", {})
        auto = diag.get("auto")
        return cls(
            source=brdf.source.path, layout=fac.layout.name, resolution=fac.layout.resolution,
            samples=brdf.count, valid_samples=brdf.valid_count,
            log_rmse=errors.get("log_rmse"), cos_nrmse=errors.get("cos_nrmse"), rel_rmse=errors.get("rel_rmse"),
            render_rmse=errors.get("render_rmse"), fit_seconds=diag.get("fit_seconds"), wall_seconds=wall_seconds,
            iterations=diag.get("iterations"), converged=diag.get("converged"), texture_bytes=fac.texture_bytes(),
            holdout_errors=diag.get("holdout_errors"),
            fit_samples=diag.get("samples_method") if "holdout_errors" in diag else None,
            refine=RefineReport.from_diagnostics(diag["refine"]) if diag.get("refine") else None,
            judge=diag.get("judge"), held_out=diag.get("held_out"),
            candidates=(auto.get("candidates", auto) if isinstance(auto, dict) else auto),
            selected_by=auto.get("error") if isinstance(auto, dict) else None,
            smoothness=(fac.settings or {}).get("smoothness"),
            refit=({k: v for k, v in diag["refit"].items() if k != "choice_held_out"} if diag.get("refit") else None),
        )


@dataclass
class PreviewReport(Report):
    """The fitted UsdPreviewSurface fallback (``preview`` of ``convert --json``)."""

    model: str
    inputs: dict
    alpha: float
    errors: dict = field(default_factory=dict)

    @classmethod
    def of(cls, ggx) -> PreviewReport:
        """The report of a :class:`usdbrdf.ggx_fit.GgxFit` (``model="preview"``: as Storm shades it)."""
        return cls(model=ggx.model_name, inputs=ggx.preview_surface_inputs(), alpha=ggx.alpha,
                   errors=dict(ggx.errors))

    def to_dict(self) -> dict:
        return {"model": self.model, "inputs": dict(self.inputs), "alpha": self.alpha, **self.errors}


@dataclass
class OpenPbrReport(Report):
    """The fitted OpenPBR Surface fallback (``openpbr`` of ``convert --json``): its inputs, errors and fit time."""

    inputs: dict
    errors: dict = field(default_factory=dict)
    fit_seconds: float | None = None

    @classmethod
    def of(cls, fit) -> OpenPbrReport:
        """The report of a :class:`usdbrdf.openpbr_fit.OpenPbrFit`."""
        return cls(inputs=fit.params.inputs(), errors=dict(fit.errors),
                   fit_seconds=fit.diagnostics.get("fit_seconds"))

    def to_dict(self) -> dict:
        return {"inputs": dict(self.inputs), "fit_seconds": self.fit_seconds, **self.errors}


@dataclass
class ConvertReport(Report):
    """``usdbrdf convert --json``: the asset written, its fit and its fallback."""

    asset: dict  # usdbrdf.usd.write_material_asset's summary: layer, material, textures, ...
    fit: FitReport
    preview: PreviewReport
    color_space: str
    #: The OpenPBR fallback (None when ``--fallbacks`` leaves it out) and the fallbacks written.
    openpbr: OpenPbrReport | None = optional()
    fallbacks: list | None = optional()
    #: With ``--keep-fallback``, where the factorization was refused: why; the asset then keeps its fallbacks only.
    fallback_only: str | None = optional()
    usdz: str | None = optional()
    seconds: float | None = None


@dataclass
class StormReport(Report):
    """``storm`` of a verify report: Hydra Storm's renders against the reference and against moderngl."""

    stage: str
    seconds: float
    flip_factored: float
    flip_factored_vs_moderngl: float
    flip_fallback: float
    flip_fallback_vs_moderngl: float
    #: The OpenPBR fallback through Storm's MaterialX path (when a material has one; against moderngl's
    #: MaterialX GLSL where that pass is drawn).
    flip_openpbr: float | None = optional()
    flip_openpbr_vs_moderngl: float | None = optional()
    #: With ``--frames``: median ms of one warm Storm frame (draw, read back, write) of each render.
    factored_ms: float | None = optional()
    fallback_ms: float | None = optional()
    openpbr_ms: float | None = optional()


@dataclass
class MaterialReport(Report):
    """One entry of a verify report's ``materials``: a material of the scene and, if factored, its scores.

    ``flip`` and ``psnr`` hold one value per image (``factored``, ``fallback``, ``tabulated``); the JSON
    spells them ``flip_<image>`` and ``psnr_<image>``.
    """

    path: str
    factored: bool
    preview: dict
    layout: str | None = optional()
    resolution: int | None = optional()
    texture_bytes: int | None = optional()
    texture_bytes_half: int | None = optional()
    #: The material's OpenPBR fallback inputs (None: it has none).
    openpbr: dict | None = optional()
    source: dict | None = optional()
    table: dict | None = optional()
    pixels: int | None = optional()
    flip: dict[str, float] = field(default_factory=dict)
    psnr: dict[str, float | None] = field(default_factory=dict)
    gpu_cpu_max_rel_diff: float | None = optional()
    fallback_gpu_cpu_max_rel_diff: float | None = optional()
    #: MaterialX's GLSL of the OpenPBR fallback (the ``openpbr`` pass) against usdbrdf.openpbr on the CPU.
    openpbr_gpu_cpu_max_rel_diff: float | None = optional()
    generic_max_rel_diff: float | None = optional()
    #: Under a DomeLight: mean relative standard error of the Monte Carlo reference on this material's pixels.
    dome_rel_stderr: float | None = optional()
    passed: bool | None = optional()

    @property
    def verified(self) -> bool:
        """A factored material with pixels on screen: it was scored."""
        return self.factored and (self.pixels or 0) > 0

    def to_dict(self) -> dict:
        out = super().to_dict()
        flip, psnr = out.pop("flip"), out.pop("psnr")
        scores = {}
        for kind in flip:
            scores[f"flip_{kind}"] = flip[kind]
            scores[f"psnr_{kind}"] = psnr.get(kind)
        # the scores sit after ``pixels``, before the GPU-vs-CPU checks
        keys = list(out)
        at = keys.index("pixels") + 1 if "pixels" in out else len(keys)
        return {**{k: out[k] for k in keys[:at]}, **scores, **{k: out[k] for k in keys[at:]}}


@dataclass
class VerifyReport(Report):
    """``verify``'s report.json: FLIP and PSNR of each real-time image against the reference, and shader cost."""

    scene: str
    default_scene: bool
    size: int
    image_size: list[int]
    flip_mode: str
    max_flip: float | None
    passed: bool
    #: One value per image of a registered pass (:mod:`usdbrdf.verify.passes`; None where not drawn), over the
    #: factored materials' pixels; the JSON spells them ``flip_<image>`` … then ``psnr_<image>`` …, here.
    flip: dict[str, float | None]
    psnr: dict[str, float | None]
    gpu_cpu_max_rel_diff: float
    fallback_gpu_cpu_max_rel_diff: float
    gpu_cpu_rel_floor: float
    generic_max_rel_diff: float
    texture_bytes: int
    tabulated_bytes: int | None
    timing: dict  # frames, renderer, one ``*_ms`` per timed pass (usdbrdf.verify.passes), by_lights, bytes
    materials: list[MaterialReport]
    lights: list[dict]
    camera: dict
    triangles: int
    coverage: float
    notes: list[str]
    exposure: float
    flip_storm_factored: float | None = optional()
    flip_storm_fallback: float | None = optional()
    flip_storm_openpbr: float | None = optional()
    storm: StormReport | None = optional()
    #: With a DomeLight: the dome read (name, texture, size, radiance), Storm's maps as built, the reference's
    #: Monte Carlo (rounds, samples a pixel, relative standard error, FLIP between two halves of its samples),
    #: and ``flip_<image>``: each image under the dome alone against the dome's reference.
    dome: dict | None = optional()
    outputs: dict | None = optional()
    seconds: float | None = None

    def __getattr__(self, name: str):
        """``flip_<image>`` and ``psnr_<image>`` read as the JSON spells them (``report.flip_factored``)."""
        kind, _, image = name.partition("_")
        if kind in ("flip", "psnr") and image:
            scores = self.__dict__.get(kind)
            if scores is not None and image in scores:
                return scores[image]
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def to_dict(self) -> dict:
        out = super().to_dict()
        keys = list(out)
        at = keys.index("flip")
        flip, psnr = out.pop("flip"), out.pop("psnr")
        scores = {**{f"flip_{k}": v for k, v in flip.items()}, **{f"psnr_{k}": v for k, v in psnr.items()}}
        rest = [k for k in keys if k not in ("flip", "psnr")]
        return {**{k: out[k] for k in rest[:at]}, **scores, **{k: out[k] for k in rest[at:]}}


@dataclass
class BatchReport(Report):
    """``usdbrdf batch --json``: one row per input (``results``: status, and the asset or the error)."""

    output_dir: str
    cache_dir: str
    executor: str
    inputs: int
    converted: int
    reused: int
    failed: int
    results: list[dict]  # keys by status: README, `usdbrdf batch`
    seconds: float
    #: Inputs written with their fallbacks only (``--keep-fallback``; status ``fallback``).
    fallback: int = 0


@dataclass
class SceneReport(Report):
    """``usdbrdf scene``'s report.json: one row per used material (``materials``), the layer written."""

    usdbrdf: str
    scene: str
    output_dir: str
    layer: str
    cache_dir: str
    settings: dict
    converted: int
    reused: int
    skipped: int
    failed: int
    texture_bytes: int
    materials: list[dict]  # keys by status: README, `usdbrdf scene`
    removed_material_folders: list[str]
    layer_sha256: str
    verify: dict | None = optional()  # with --verify: where verify's report is, passed, per-material FLIP
    seconds: float | None = None
    #: Materials overridden with their fallbacks only (``--keep-fallback``; status ``fallback``).
    fallback: int = 0
