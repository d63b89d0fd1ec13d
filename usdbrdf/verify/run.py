"""`verify`: render an asset or scene on the GPU and measure it against the original measurement.

For a scene with materials M (each a factored material, or any other material drawn with its
UsdPreviewSurface in every image), :func:`verify` runs six stages, each a function with a typed result:

1. :func:`load` (:class:`Loaded`): the scene, and per material its factorization, measurement, preview and
   table.
2. :func:`render_passes` (:class:`Rendered`): the G-buffer (raw world position, normal, tangent, material
   index), then every registered pass (:mod:`usdbrdf.verify.passes`) that draws a material of the scene,
   keyed by its image name; the checks' images; each pass's median ms per frame, side by side in one run.
3. :func:`evaluate_reference` (:class:`Reference`): on the CPU from the same G-buffer, the original
   measurement (the reference; under a dome plus its Monte Carlo integral) and the CPU twins of the
   factored and preview passes.
4. :func:`compare_passes` (:class:`Compared`): FLIP and PSNR of every image against the reference, per
   material (the pixels a pass draws itself) and for the factored materials together; the GPU-vs-CPU
   checks (``gpu_cpu_max_rel_diff``; the generic GLSL against the specialised: ``generic_max_rel_diff``).
5. :func:`build_report` (:class:`~usdbrdf.reports.VerifyReport`): the report, keys from the pass names.
6. :func:`write_outputs`: the folder at once (images, FLIP maps, contact sheet, report.json; Storm's
   renders with ``storm``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_dir, check_output_dir
from ..errors import InputError
from . import compare
from ..reports import MaterialReport, StormReport, VerifyReport
from .passes import PASSES, image_passes
from .reference import DEFAULT_TABLE_SHAPE, PreviewGgx, load_measurement, resolve_source, shade, table_bytes, tabulate
from .render import GBuffer, MaterialGpu, Renderer
from .dome_reference import DEFAULT_DOME_ROUNDS, shade_dome
from .scene import MAX_VERIFY_SIZE, Scene, default_lights, load_scene

#: Most Monte Carlo rounds a pixel of the dome reference (each three samples).
MAX_DOME_ROUNDS = 4096

__all__ = ["verify", "VerifyOptions", "load", "render_passes", "evaluate_reference", "compare_passes",
           "build_report", "write_outputs", "Loaded", "Rendered", "Reference", "Compared"]


def _material_name(path: str | None) -> str:
    return path.rsplit("/", 1)[-1] if path else "unbound"


def _no_progress(stage: str, fraction: float) -> None:
    pass


def verify(
    path: str | Path,
    out_dir: str | Path | None = None,
    size: int = 512,
    lights=None,
    max_flip: float | None = None,
    frames: int = 10,
    table_shape=DEFAULT_TABLE_SHAPE,
    flip_mode: str = "HDR",
    source: str | Path | None = None,
    progress=None,
    write_images: bool = True,
    storm: bool = False,
    light_counts=(),
    dome=None,
    dome_rounds: int = DEFAULT_DOME_ROUNDS,
    truth: str | Path | None = None,
) -> VerifyReport:
    """Verify every factored material of a layer (a material asset or a scene); returns its report.

    ``path``: a USD layer or an asset folder (a layer without geometry gets the default sphere scene,
    :func:`usdbrdf.verify.scene.default_scene`); ``out_dir``: where images, the contact sheet and report.json
    go (None: nothing written); ``progress(stage, fraction)``: optional callback. The other options are
    :class:`VerifyOptions`' (each documented there), checked before any work. The stages are the module
    docstring's.
    """
    opts = VerifyOptions.checked(out_dir, size=size, lights=lights, max_flip=max_flip, frames=frames,
                                 table_shape=table_shape, flip_mode=flip_mode, source=source,
                                 write_images=write_images, storm=storm, light_counts=light_counts, dome=dome,
                                 dome_rounds=dome_rounds, truth=truth)
    progress = progress or _no_progress
    t_start = time.perf_counter()
    loaded = load(path, opts, progress)
    rendered = render_passes(loaded, opts, progress)
    reference = evaluate_reference(loaded, rendered, opts, progress)
    compared = compare_passes(loaded, rendered, reference, opts, progress)
    report = build_report(loaded, rendered, reference, compared, opts)
    if out_dir is not None:
        write_outputs(Path(out_dir), report, loaded, rendered, reference, compared, opts, progress, t_start)
    else:
        report.seconds = time.perf_counter() - t_start
    return report


@dataclass(frozen=True)
class VerifyOptions:
    """The options of :func:`verify`, checked once by :meth:`checked` (InputError naming the option).

    ``size``: image width in pixels, the height following the camera's aspect ratio
    (:meth:`usdbrdf.verify.scene.Camera.image_size`). ``lights``: :class:`~usdbrdf.verify.scene.Light`\\ s
    replacing the stage's. ``max_flip``: a material whose mean factored FLIP exceeds it fails
    (``report.passed``). ``frames``: repeated frames per pass for the timings (0: none); ``light_counts``:
    also time every pass with the scene's lights repeated to each count (1..:data:`usdbrdf.verify.gl.MAX_LIGHTS`,
    ``timing["by_lights"]``). ``table_shape``: (n_theta_h, n_theta_d, n_phi_d) of the tabulated pass (None:
    not drawn). ``flip_mode``: ``HDR`` (linear radiance) or ``LDR`` (tone-mapped sRGB). ``source``: a
    measurement file replacing the recorded one (one factored material only; its hash must be the recorded
    one). ``truth``: a denser measurement of the same material that the reference is rendered from instead
    (one factored material; not hash-checked, said in ``notes`` and the material's ``source.truth``): how a
    conversion of sparse samples is judged against a dense measurement. ``storm``: also render through
    Hydra Storm (:mod:`usdbrdf.verify.storm`; needs an output folder): the report gains ``storm``.
    ``dome``: a :class:`~usdbrdf.verify.scene.DomeLight` lighting the scene in place of the stage's (alone
    unless ``lights`` are given); under a dome the reference adds the Monte Carlo integral of
    :mod:`usdbrdf.verify.dome_reference` (``dome_rounds`` rounds of three samples a pixel), every pass draws the
    dome from Storm's maps of it (:mod:`usdbrdf.verify.dome_gl`), the tabulated pass is not drawn, and the
    GPU-vs-CPU checks are made with the dome off (under the scene's point lights, or the default rig).
    """

    size: int = 512
    lights: Any = None
    max_flip: float | None = None
    frames: int = 10
    table_shape: Any = DEFAULT_TABLE_SHAPE
    flip_mode: str = "HDR"
    source: Any = None
    write_images: bool = True
    storm: bool = False
    light_counts: tuple = ()
    dome: Any = None
    dome_rounds: int = DEFAULT_DOME_ROUNDS
    truth: Any = None
    #: The Storm environment's interpreter (found by :meth:`checked` when ``storm``).
    storm_python: Any = None

    @classmethod
    def checked(cls, out_dir, **given) -> "VerifyOptions":
        """The options, each checked; refused before any work (a Storm environment too, with ``storm``)."""
        from .gl import MAX_LIGHTS

        opts = cls(**given)
        light_counts = tuple(int(n) for n in opts.light_counts or ())
        bad = [n for n in light_counts if not 1 <= n <= MAX_LIGHTS]
        if bad:
            raise InputError(f"light counts must lie in 1..{MAX_LIGHTS}, got {bad}")
        flip_mode = str(opts.flip_mode).upper()
        if flip_mode not in ("HDR", "LDR"):
            raise InputError(f"flip mode must be HDR or LDR, got {opts.flip_mode!r}")
        m = opts.max_flip
        if m is not None and not (isinstance(m, (int, float)) and math.isfinite(m) and m >= 0):
            raise InputError(f"max_flip must be a finite number >= 0, got {m!r}")
        if not isinstance(opts.size, int) or not 16 <= opts.size <= MAX_VERIFY_SIZE:
            raise InputError(f"size must be an integer in [16, {MAX_VERIFY_SIZE}], got {opts.size!r}")
        if out_dir is not None:
            check_output_dir(out_dir)  # refused before any work, not after it
        storm_py = None
        if opts.storm:
            from .storm import storm_python

            if out_dir is None:
                raise InputError("--storm needs an output folder (--out): its stage and images are written there")
            storm_py = storm_python()  # no Storm environment: refused before any work
        if opts.truth is not None and opts.source is not None:
            raise InputError("--truth and --source both name the measurement: pass one")
        if opts.truth is not None and not Path(opts.truth).is_file():
            raise InputError(f"{opts.truth}: --truth is not a file")
        r = opts.dome_rounds
        if not isinstance(r, int) or not 2 <= r <= MAX_DOME_ROUNDS:
            raise InputError(f"dome rounds must be an integer in [2, {MAX_DOME_ROUNDS}], got {r!r}")
        return cls(**{**given, "light_counts": light_counts, "flip_mode": flip_mode, "storm_python": storm_py})


# --- 1. load ------------------------------------------------------------------------------------


@dataclass
class LoadedMaterial:
    """One material of the scene: its report entry, GPU resources, and (factored) factorization and measurement."""

    path: str | None
    entry: MaterialReport
    gpu: MaterialGpu
    preview: PreviewGgx
    factorization: Any = None
    measurement: Any = None

    def truth(self, preview):
        """What the reference evaluates: the measurement, or for a plain material ``preview``, its preview at the
        pixels drawn (:meth:`PreviewGgx.on_pixels`)."""
        return self.measurement.evaluate if self.factorization is not None else preview


@dataclass
class Loaded:
    """Stage 1: the scene and its materials in G-buffer index order."""

    scene: Scene
    materials: list[LoadedMaterial]
    table_shape: Any

    @property
    def factored(self) -> list[LoadedMaterial]:
        return [m for m in self.materials if m.factorization is not None]

    def mask(self, gbuf: GBuffer, which) -> np.ndarray:
        """Pixels of the materials in ``which`` (LoadedMaterial list)."""
        return np.isin(gbuf.material, [k for k, m in enumerate(self.materials) if m in which])


def load(path, opts: VerifyOptions, progress=_no_progress) -> Loaded:
    """Read the scene and each material's factorization, measurement, UsdPreviewSurface and table."""
    from pxr import UsdShade

    import usdbrdf.usd as uu
    from ..usd.mtlx import read_openpbr

    scene = load_scene(path, lights=opts.lights, dome=opts.dome)
    stage, table_shape = scene.stage, opts.table_shape
    if scene.dome is not None and table_shape is not None:
        table_shape = None
        scene.notes.append("the tabulated pass draws point lights only: not drawn under a DomeLight")
    paths = scene.materials + ([None] if any(m.material is None for m in scene.meshes) else [])
    factored = [p for p in paths if p is not None and stage.GetPrimAtPath(p).HasAPI(uu.SCHEMA_NAME)]
    if not factored:
        raise InputError(f"{scene.layer}: no geometry is bound to a factored material (UsdBrdfFactoredMaterialAPI)")
    for option, value in (("--source", opts.source), ("--truth", opts.truth)):
        if value is not None and len(factored) > 1:
            raise InputError(f"{option} names one measurement, but the scene has several factored materials")
    materials = []
    for mpath in paths:
        prim = stage.GetPrimAtPath(mpath) if mpath is not None else None
        preview = PreviewGgx.from_material(UsdShade.Material(prim)) if prim else PreviewGgx.from_inputs({})
        unread = (PreviewGgx.unread_inputs(UsdShade.Material(prim)) if prim else []) + list(preview.unreadable)
        if unread:
            scene.notes.append(f"{mpath}: UsdPreviewSurface inputs connected to other shaders are drawn at their "
                               f"defaults, not as Storm shades them ({'; '.join(unread)})")
        network = read_openpbr(UsdShade.Material(prim)) if prim else None
        openpbr = network if scene.dome is None else None  # what the moderngl OpenPBR pass draws
        if network is not None and openpbr is None:
            note = ("the moderngl OpenPBR pass draws point and distant lights only (MaterialX's environment "
                    "lighting is not wired to the dome's maps): not drawn under a DomeLight")
            if note not in scene.notes:
                scene.notes.append(note)
        entry = MaterialReport(path=mpath or "(unbound: UsdPreviewSurface defaults)", factored=mpath in factored,
                               preview=preview.inputs, openpbr=network.inputs() if network is not None else None)
        fac = brdf = table = dome_table = None
        if mpath in factored:
            stage_name = f"material {_material_name(mpath)}"
            progress(stage_name, 0.0)
            fac = uu.read_material_asset(scene.layer, material=mpath)
            if opts.truth is not None:
                from ..samples import file_sha256

                src, digest = Path(opts.truth), file_sha256(opts.truth)
                scene.notes.append(f"{mpath}: the reference is rendered from --truth {src.name}, not from the "
                                   "measurement the asset was converted from")
            else:
                src, digest = resolve_source(prim, opts.source)
            brdf = load_measurement(src, fac.color_space)
            entry.layout, entry.resolution = fac.layout.name, fac.layout.resolution
            entry.texture_bytes, entry.texture_bytes_half = fac.texture_bytes("float"), fac.texture_bytes("half")
            entry.source = {
                "path": str(src), "sha256": digest, "format": brdf.source.format,
                "evaluator": brdf.source.extra.get("evaluator", f"{brdf.source.format} format evaluator"),
                "isotropic": bool(brdf.isotropic),
            }
            if opts.truth is not None:
                entry.source["truth"] = True
            if table_shape is not None and brdf.isotropic:
                progress(stage_name, 0.3)
                t0 = time.perf_counter()
                table = tabulate(brdf.evaluate, table_shape)
                entry.table = {"shape": list(table_shape), "bytes": table_bytes(table_shape),
                               "seconds": time.perf_counter() - t0}
            dome_table = uu.read_dome_table(scene.layer, material=mpath)
            if dome_table is None and scene.dome is not None:
                scene.notes.append(f"{mpath}: the asset has no dome table (written by an older usdbrdf): its "
                                   "factored node draws the dome black; convert it again")
            progress(stage_name, 1.0)
        materials.append(LoadedMaterial(mpath, entry, MaterialGpu(fac, preview, table, dome_table, openpbr),
                                        preview, fac, brdf))
    return Loaded(scene, materials, table_shape)


# --- 2. render ----------------------------------------------------------------------------------


@dataclass
class Rendered:
    """Stage 2: the G-buffer and every drawn pass's image (by image name), the checks' images (by pass name,
    under ``check_lights``), the images under the dome alone, and the timings."""

    gbuf: GBuffer
    images: dict[str, np.ndarray]
    checks: dict[str, np.ndarray]
    check_lights: list
    dome_only: dict[str, np.ndarray]
    timing: dict
    dome_levels: Any = None
    #: The passes that drew a material of the scene themselves, by image name.
    drawn: dict = field(default_factory=dict)


#: The passes the GPU-vs-CPU checks draw (under point lights): the factored and preview passes have CPU
#: twins, the generic program must equal the specialised one.
CHECKED_PASSES = ("factored", "preview", "generic", "openpbr")


def render_passes(loaded: Loaded, opts: VerifyOptions, progress=_no_progress) -> Rendered:
    """Draw the G-buffer and every registered pass that draws a material of the scene; time them."""
    scene = loaded.scene
    gpu = {k: m.gpu for k, m in enumerate(loaded.materials)}
    progress("GPU passes", 0.0)
    renderer = Renderer(scene, {m.path: m.gpu for m in loaded.materials}, opts.size)
    try:
        gbuf = renderer.gbuffer()
        drawn = [rp for rp in PASSES.values() if rp.applies(gpu.values())]
        frames_of = {rp.name: renderer.render(rp.name) for rp in drawn}
        images = {rp.image: frames_of[rp.name] for rp in drawn if rp.image is not None}
        checked = [n for n in CHECKED_PASSES if n in frames_of]
        check_lights, checks, dome_only = scene.lights, {n: frames_of[n] for n in checked}, {}
        if scene.dome is not None:
            # the dome alone (for the dome's own scores), then the point lights alone (for the GPU-vs-CPU checks)
            if scene.lights:
                renderer.set_lights([])
                dome_only = {rp.image: renderer.render(rp.name) for rp in drawn if rp.image is not None}
            else:
                dome_only = dict(images)
            check_lights = scene.lights or default_lights(1.0)
            renderer.set_lights(check_lights)
            renderer.set_dome(False)
            checks = {name: renderer.render(name) for name in checked}
            renderer.set_dome(True)
            renderer.set_lights(scene.lights)
        progress("GPU passes", 0.5)
        timing: dict[str, Any] = {"frames": int(opts.frames)}
        if opts.frames > 0:
            def time_passes() -> dict:
                ms = renderer.time([rp.name for rp in drawn if rp.timing_key is not None], opts.frames)
                return {rp.timing_key: ms.get(rp.name) for rp in PASSES.values() if rp.timing_key is not None}

            timing.update(time_passes())
            if opts.light_counts:
                # the scene's lights repeated to n: what a shader costs per light, same pixels, same run
                timing["by_lights"] = {}
                for n in opts.light_counts:
                    renderer.set_lights([scene.lights[k % len(scene.lights)] for k in range(n)])
                    timing["by_lights"][str(n)] = time_passes()
                renderer.set_lights(scene.lights)
        timing["renderer"] = renderer.ctx.info.get("GL_RENDERER", "")
        levels = renderer.dome_maps.levels if renderer.dome_maps is not None else None
        progress("GPU passes", 1.0)
    finally:
        renderer.release()
        renderer.ctx.release()
    return Rendered(gbuf, images, checks, check_lights, dome_only, timing, levels,
                    {rp.image: rp for rp in drawn if rp.image is not None})


# --- 3. reference -------------------------------------------------------------------------------


@dataclass
class Reference:
    """Stage 3: the reference image, the CPU twins of the checked passes (by pass name), and under a dome its
    Monte Carlo part, the two independent halves of it and its standard error."""

    radiance: np.ndarray
    cpu: dict[str, np.ndarray]
    dome: np.ndarray | None = None
    dome_halves: Any = None
    dome_stderr: np.ndarray | None = None


def _note_textures(notes: list, mat: LoadedMaterial, gbuf: GBuffer, mask: np.ndarray) -> None:
    """Note what a textured plain material's image leaves to chance: a texture drawn smaller than its texels (more
    than one texel a pixel at a tenth of its pixels or more: Storm filters a mip chain there, the verifier the
    top level) and a ``mirror`` wrap (drawn by OpenGL's rule, which Storm's differs from beyond [0, 1])."""
    seen = set()
    for name, (texture, _) in mat.preview.textures.items():
        if texture.file in seen:
            continue
        seen.add(texture.file)
        what = f"{mat.path}: its texture {Path(texture.file).name}"
        if "mirror" in texture.wrap:
            notes.append(f"{what} wraps by mirror, drawn by OpenGL's rule; Storm's mirror differs beyond st in "
                         "[0, 1] (usdbrdf.verify.uv_texture)")
        if gbuf.st is None or mask.sum() < 4:
            continue
        w, h = texture.size
        inner = mask & np.roll(mask, 1, 0) & np.roll(mask, 1, 1)
        step = np.stack([np.abs(np.diff(gbuf.st, axis=a, prepend=0.0)) for a in (0, 1)]).max(axis=3)  # (2, H, W)
        smooth = inner & (step.max(axis=0) < 0.25)  # a seam (st jumping between faces) is no footprint
        texels = (step * (max(w, h))).max(axis=0)
        if smooth.any() and float(np.mean(texels[smooth] > 1.0)) >= 0.1:
            notes.append(f"{what} is drawn smaller than its texels; Storm filters it through a mip chain, the "
                         "verifier through its top level (the same on average, not in detail)")


def evaluate_reference(loaded: Loaded, rendered: Rendered, opts: VerifyOptions, progress=_no_progress) -> Reference:
    """Shade the measurement (and the CPU twins) from the G-buffer, material by material."""
    scene, gbuf = loaded.scene, rendered.gbuf
    shape = gbuf.covered.shape + (3,)
    reference = np.zeros(shape)
    cpu = {"factored": np.zeros(shape), "preview": np.zeros(shape), "openpbr": np.zeros(shape)}
    dome = np.zeros(shape) if scene.dome is not None else None
    halves = [np.zeros(shape), np.zeros(shape)] if scene.dome is not None else None
    stderr = np.zeros(shape) if scene.dome is not None else None
    eye = scene.camera.eye
    for k, mat in enumerate(loaded.materials):
        mask = gbuf.material == k
        mat.entry.pixels = int(mask.sum())
        if not mask.any():
            continue
        stage_name = f"reference {_material_name(mat.path)}"
        progress(stage_name, 0.0)
        st = gbuf.st[mask] if gbuf.st is not None else np.zeros((int(mask.sum()), 2))
        plain = mat.preview.on_pixels(st)
        truth = mat.truth(plain)
        _note_textures(scene.notes, mat, gbuf, mask)
        reference[mask] = shade(truth, gbuf, mask, scene.lights, eye)
        if dome is not None and halves is not None and stderr is not None:
            variance = np.zeros((int(mask.sum()), 3))
            for half in (0, 1):  # two independent halves of the samples: their FLIP is the reference's noise
                est = shade_dome(truth, gbuf, mask, scene.dome, eye, mat.preview.alpha,
                                 rounds=opts.dome_rounds // 2, seed=2 * k + half)
                halves[half][mask] = est.radiance
                variance += (est.stderr / 2.0) ** 2  # of the mean of the two halves
                progress(stage_name, 0.35 * (half + 1))
            dome[mask] = 0.5 * (halves[0][mask] + halves[1][mask])
            stderr[mask] = np.sqrt(variance)
            reference[mask] += dome[mask]
            mat.entry.dome_rel_stderr = _rel_stderr(stderr[mask], dome[mask])
        progress(stage_name, 0.7)
        own = mat.factorization.evaluate if mat.factorization is not None else plain
        cpu["factored"][mask] = shade(own, gbuf, mask, rendered.check_lights, eye)
        if mat.factorization is not None:
            cpu["preview"][mask] = shade(mat.preview.evaluate, gbuf, mask, rendered.check_lights, eye)
        if "openpbr" in rendered.checks:  # a material without OpenPBR is drawn by the preview pass there
            openpbr = mat.gpu.openpbr.evaluate if mat.gpu.openpbr is not None else plain
            cpu["openpbr"][mask] = shade(openpbr, gbuf, mask, rendered.check_lights, eye)
        progress(stage_name, 1.0)
    return Reference(reference, cpu, dome, halves, stderr)


# --- 4. compare ---------------------------------------------------------------------------------


@dataclass
class Compared:
    """Stage 4: the exposure, each image's FLIP map against the reference (by image name), the report's
    scores over the factored pixels (``flip``, ``psnr``: every image pass, None where not drawn) and the
    dome's own scores."""

    exposure: float
    maps: dict[str, np.ndarray]
    factored_mask: np.ndarray
    flip: dict[str, float | None]
    psnr: dict[str, float | None]
    dome: dict | None = None


def compare_passes(loaded: Loaded, rendered: Rendered, ref: Reference, opts: VerifyOptions,
                   progress=_no_progress) -> Compared:
    """FLIP and PSNR of every image, per material (on the pixels its pass draws itself) and over the factored
    materials; the GPU-vs-CPU checks; the dome's scores."""
    progress("compare", 0.0)
    gbuf, images, mode = rendered.gbuf, rendered.images, opts.flip_mode
    covered = gbuf.covered
    exposure = _exposure(ref.radiance, covered)
    maps = {kind: compare.flip(ref.radiance, img, covered, mode, exposure)[0] for kind, img in images.items()}
    for k, mat in enumerate(loaded.materials):
        mask = gbuf.material == k
        if mat.factorization is None or not mask.any():
            continue
        for kind, rp in image_passes().items():
            if kind in rendered.drawn and rp.can_draw(mat.gpu):
                mat.entry.flip[kind] = float(maps[kind][mask].mean())
                mat.entry.psnr[kind] = compare.psnr(ref.radiance, images[kind], mask)
        checks = rendered.checks
        mat.entry.gpu_cpu_max_rel_diff = compare.max_rel_diff(checks["factored"], ref.cpu["factored"], mask)
        mat.entry.fallback_gpu_cpu_max_rel_diff = compare.max_rel_diff(checks["preview"], ref.cpu["preview"], mask)
        mat.entry.generic_max_rel_diff = compare.max_rel_diff(checks["generic"], checks["factored"], mask)
        if "openpbr" in checks and mat.gpu.openpbr is not None:
            mat.entry.openpbr_gpu_cpu_max_rel_diff = compare.max_rel_diff(checks["openpbr"], ref.cpu["openpbr"],
                                                                          mask)
        mat.entry.passed = opts.max_flip is None or mat.entry.flip["factored"] <= opts.max_flip
    if not any(m.entry.verified for m in loaded.materials):
        raise InputError(f"{loaded.scene.layer}: no factored material is visible from the camera")
    fmask = loaded.mask(gbuf, loaded.factored)
    flip, psnr = {}, {}
    for kind, rp in image_passes().items():
        own = loaded.mask(gbuf, [m for m in loaded.factored if rp.can_draw(m.gpu)]) if kind in images else None
        scored = own is not None and bool(own.any())
        flip[kind] = float(maps[kind][own].mean()) if scored else None
        psnr[kind] = compare.psnr(ref.radiance, images[kind], own) if scored else None
    dome = None
    if ref.dome is not None and ref.dome_stderr is not None and ref.dome_halves is not None:
        dome_exposure = _exposure(ref.dome, covered)
        halves = ref.dome_halves
        dome = {
            **loaded.scene.dome.as_dict(),
            "maps": {"levels": rendered.dome_levels},
            "reference": {"method": "Monte Carlo, balance heuristic: cosine, GGX (the fallback's alpha), environment",
                          "rounds": int(opts.dome_rounds // 2 * 2),
                          "samples_per_pixel": int(opts.dome_rounds // 2 * 2 * 3),
                          "rel_stderr": _rel_stderr(ref.dome_stderr[fmask], ref.dome[fmask]),
                          "noise_flip": float(compare.flip(halves[0], halves[1], fmask, mode, dome_exposure)[1])},
        }
        for kind, img in rendered.dome_only.items():
            dome[f"flip_{kind}"] = float(compare.flip(ref.dome, img, fmask, mode, dome_exposure)[1])
    progress("compare", 1.0)
    return Compared(exposure, maps, fmask, flip, psnr, dome)


# --- 5. report ----------------------------------------------------------------------------------


def build_report(loaded: Loaded, rendered: Rendered, ref: Reference, compared: Compared,
                 opts: VerifyOptions) -> VerifyReport:
    """The report of stages 1–4 (report.json's keys; the pass-derived ones from :mod:`.passes`)."""
    materials = [m.entry for m in loaded.materials]
    verified = [e for e in materials if e.verified]
    texture_bytes = int(sum(e.texture_bytes or 0 for e in verified))
    tabulated_bytes = int(sum(e.table["bytes"] for e in verified if e.table is not None)) or None
    timing = rendered.timing
    timing["factored_texture_bytes"] = texture_bytes
    timing["tabulated_bytes"] = tabulated_bytes
    timing["fallback_bytes"] = 0
    scene, covered = loaded.scene, rendered.gbuf.covered
    return VerifyReport(
        scene=str(scene.layer),
        default_scene=scene.default,
        size=opts.size,
        image_size=[int(covered.shape[1]), int(covered.shape[0])],
        flip_mode=opts.flip_mode,
        max_flip=opts.max_flip,
        passed=all(bool(e.passed) for e in verified),
        flip=compared.flip,
        psnr=compared.psnr,
        gpu_cpu_max_rel_diff=max(e.gpu_cpu_max_rel_diff or 0.0 for e in verified),
        fallback_gpu_cpu_max_rel_diff=max(e.fallback_gpu_cpu_max_rel_diff or 0.0 for e in verified),
        gpu_cpu_rel_floor=compare.REL_DIFF_FLOOR,
        generic_max_rel_diff=max(e.generic_max_rel_diff or 0.0 for e in verified),
        texture_bytes=texture_bytes,
        tabulated_bytes=tabulated_bytes,
        timing=timing,
        materials=materials,
        lights=[light.as_dict() for light in scene.lights],
        camera={"name": scene.camera.name, "eye": [float(x) for x in scene.camera.eye]},
        triangles=int(sum(m.triangle_count for m in scene.meshes)),
        coverage=float(covered.mean()),
        notes=scene.notes,
        exposure=compared.exposure,
        dome=compared.dome,
    )


# --- 6. write -----------------------------------------------------------------------------------


def write_outputs(out_dir: Path, report: VerifyReport, loaded: Loaded, rendered: Rendered, ref: Reference,
                  compared: Compared, opts: VerifyOptions, progress=_no_progress, t_start: float | None = None) -> None:
    """Write the folder whole (never a report beside older images): Storm's renders (``storm``, which fill
    ``report.storm``), every image with its FLIP map and the contact sheet (``write_images``), and report.json
    (its ``seconds`` counted from ``t_start``)."""
    from .report import write_report

    progress("write outputs", 0.0)
    images, maps = dict(rendered.images), dict(compared.maps)
    with atomic_dir(out_dir) as tmp:
        if opts.storm:
            progress("Storm", 0.0)
            storm_images, storm_maps = _storm_pass(tmp, loaded.scene, opts.size, opts.storm_python, ref.radiance,
                                                   images, rendered.gbuf.covered, compared.factored_mask,
                                                   opts.flip_mode, compared.exposure, report,
                                                   storm_frames=min(int(opts.frames), 10),
                                                   openpbr=any(m.entry.openpbr for m in loaded.materials))
            images.update(storm_images)
            maps.update(storm_maps)
            progress("Storm", 1.0)
        if opts.write_images:
            report.outputs = _write_images(tmp, ref.radiance, images, maps, rendered.gbuf.covered,
                                           compared.exposure, report)
        report.seconds = time.perf_counter() - t_start if t_start is not None else None
        write_report(tmp / "report.json", report.to_dict())
    progress("write outputs", 1.0)


def _storm_pass(tmp: Path, scene, size: int, python, reference, images, covered, fmask, flip_mode, exposure,
                report: VerifyReport, storm_frames: int = 0, openpbr: bool = False) -> tuple[dict, dict]:
    """Render ``scene`` through Storm into ``tmp/storm`` (factored node, UsdPreviewSurface fallback and, with
    ``openpbr``, the OpenPBR fallback through Storm's MaterialX path); fills ``report.storm`` and the
    ``flip_storm_*`` fields; returns the images and their FLIP maps against the reference, each keyed
    ``storm_factored``, ``storm_fallback`` (and ``storm_openpbr``)."""
    from .report import read_exr
    from .storm import render_storm, write_storm_stage

    t0 = time.perf_counter()
    stage = write_storm_stage(scene, tmp / "storm" / "scene.usda")
    out, frame_ms = {}, {}
    surfaces = [("storm_factored", "factored"), ("storm_fallback", "preview")]
    if openpbr:
        surfaces.append(("storm_openpbr", "openpbr"))
    for kind, surface in surfaces:
        exr, frame_ms[kind.removeprefix("storm_") + "_ms"] = render_storm(
            stage, tmp / "storm" / f"{kind}.exr", size, surface=surface, python=python, frames=storm_frames)
        img = read_exr(exr)
        if img.shape[:2] != reference.shape[:2]:
            raise InputError(f"Storm rendered {img.shape[1]}×{img.shape[0]} pixels, expected "
                             f"{reference.shape[1]}×{reference.shape[0]}")
        out[kind] = img
    seconds = time.perf_counter() - t0
    maps, scores = {}, {}
    for kind, img in out.items():
        short = kind.removeprefix("storm_")
        maps[kind] = compare.flip(reference, img, covered, flip_mode, exposure)[0]
        scores[f"flip_{short}"] = float(maps[kind][fmask].mean())  # as the moderngl images' means are taken
        if short in images:  # (the moderngl OpenPBR pass is not drawn under a dome)
            scores[f"flip_{short}_vs_moderngl"] = float(compare.flip(images[short], img, fmask, flip_mode,
                                                                     exposure)[1])
    if openpbr and any(light.is_point for light in scene.lights):
        scene.notes.append("Storm's MaterialX path attenuates point and sphere lights as I / (d + 1)^2 (MaterialX's "
                           "point light, as Storm binds it), not I / d^2 as USD and the reference: "
                           "flip_storm_openpbr includes that; --lights distant lights every renderer alike")
    report.storm = StormReport(stage="storm/scene.usda", seconds=seconds, **scores, **frame_ms)
    report.flip_storm_factored = report.storm.flip_factored
    report.flip_storm_fallback = report.storm.flip_fallback
    report.flip_storm_openpbr = report.storm.flip_openpbr
    return out, maps


def _rel_stderr(stderr, value) -> float:
    """Mean over pixels of the luminance standard error over the luminance (pixels above 1e-6 of the peak)."""
    lum = np.array([0.2126, 0.7152, 0.0722])
    v, e = value @ lum, stderr @ lum
    keep = v > 1e-6 * max(float(v.max(initial=0.0)), 1e-300)
    return float((e[keep] / v[keep]).mean()) if keep.any() else 0.0


def _exposure(reference, covered):
    from .report import exposure_for

    return exposure_for(reference, covered)



def _bytes_caption(timing: dict, image: str) -> str:
    """``, N KiB`` (or MiB) of what a pass's image costs in memory, where the timings record it."""
    nbytes = timing.get(f"{image}_texture_bytes", timing.get(f"{image}_bytes"))
    if not nbytes:
        return ""
    return f", {nbytes / 2**20:.1f} MiB" if nbytes >= 2**20 else f", {nbytes / 1024:.0f} KiB"


def _write_images(out: Path, reference, images, maps, covered, exposure, report: VerifyReport) -> dict:
    """Every image as EXR and tone-mapped PNG, each FLIP map as PNG, and the contact sheet; returns the
    report's ``outputs``."""
    from .report import contact_sheet, error_map_rgb, write_exr, write_png

    out.mkdir(parents=True, exist_ok=True)
    files = {}
    for kind, img in {"reference": reference, **images}.items():
        write_exr(out / f"{kind}.exr", img)
        write_png(out / f"{kind}.png", compare.tone_map(img, exposure))
        files[kind] = {"exr": f"{kind}.exr", "png": f"{kind}.png"}
    for kind, err in maps.items():
        write_png(out / f"flip_{kind}.png", error_map_rgb(np.where(covered, err, 0.0)))
        files[kind]["flip_png"] = f"flip_{kind}.png"
    t = report.timing

    def ms(key: str | None) -> str:
        v = t.get(key) if key is not None else None
        return f", {v:.1f} ms" if v is not None else ""  # not timed (--frames 0): nothing to say

    panels: list[tuple[str, np.ndarray | None]] = [("reference (measurement, CPU)", compare.tone_map(reference, exposure))]
    shown = {kind: rp for kind, rp in image_passes().items() if kind in images and report.flip.get(kind) is not None}
    for kind, rp in shown.items():
        panels.append((f"{rp.label or kind}  FLIP {report.flip[kind]:.4f}\nPSNR {report.psnr[kind]:.1f} dB"
                       f"{ms(rp.timing_key)}{_bytes_caption(t, kind)}", compare.tone_map(images[kind], exposure)))
    storm_kinds = [(kind, label) for kind, label in (("factored", "factored node"), ("fallback", "UsdPreviewSurface"),
                                                     ("openpbr", "OpenPBR (MaterialX)"))
                   if f"storm_{kind}" in images]
    if report.storm is not None:
        st = report.storm.to_dict()
        for kind, label in storm_kinds:
            against = st.get(f"flip_{kind}_vs_moderngl")
            panels.append((f"Hydra Storm, {label}  FLIP {st[f'flip_{kind}']:.4f}\n"
                           + (f"{against:.4f} against moderngl" if against is not None else "moderngl not drawn"),
                           compare.tone_map(images[f"storm_{kind}"], exposure)))
    panels.append(("", None))  # the FLIP maps start the next row, under their images
    for kind in shown:
        panels.append((f"FLIP {kind}", error_map_rgb(np.where(covered, maps[kind], 0.0))))
    for kind, _ in storm_kinds:
        panels.append((f"FLIP Storm {kind}", error_map_rgb(np.where(covered, maps[f"storm_{kind}"], 0.0))))
    names = ", ".join(_material_name(m.path) for m in report.materials if m.factored)
    title = (f"{names} — {report.flip_mode}-FLIP on object pixels; GPU vs CPU max rel. diff "
             f"{report.gpu_cpu_max_rel_diff:.1e}; {report.image_size[0]}×{report.image_size[1]} px, {t.get('renderer', '')}")
    contact_sheet(out / "contact_sheet.png", panels, title, columns=1 + len(shown) + len(storm_kinds))
    files["contact_sheet"] = "contact_sheet.png"
    files["report"] = "report.json"
    return files
