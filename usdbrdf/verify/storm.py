"""The Storm pass of ``usdbrdf verify --storm``: the verifier's scene, rendered through Hydra Storm.

Storm comes from bpy on PyPI (OpenUSD 25.08 with imaging), whose ``pxr`` clashes
with usd-core's, so it runs in its own environment and process:
``bash scripts/setup.sh --storm`` creates ``.venv-storm``, and
:func:`storm_python` finds its interpreter (``USDBRDF_STORM_PYTHON`` names
another). :func:`write_storm_stage` writes what the verifier drew as a USD
stage — its triangles as meshes with their normals (and ``primvars:st``), the camera, the lights as
normalized ``SphereLight`` / ``DistantLight`` (read back by
:mod:`usdbrdf.verify.scene` as the same lights) and its DomeLight (the
environment written beside the stage as ``dome.exr``), each mesh bound to a
reference of its material in the verified layer — and :func:`render_storm`
renders it with ``storm_render.py`` (beside this file) once per surface:
the factored node (the asset's inline glslfx), the OpenPBR fallback through
Storm's MaterialX path (``outputs:glslfx:surface`` blocked) and the
UsdPreviewSurface fallback (the ``mtlx`` surface blocked too).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import frame_from_normal

__all__ = ["storm_python", "write_storm_stage", "render_storm", "STORM_SCRIPT", "STORM_TIMEOUT_S", "STORM_SURFACES"]

#: The renderer script, run by path with the Storm environment's interpreter (usdbrdf is not installed there).
STORM_SCRIPT = Path(__file__).with_name("storm_render.py")
#: Longest one Storm render may take (llvmpipe: 1–4 s a frame, plus shader compilation and start-up).
STORM_TIMEOUT_S = 600


def storm_python() -> Path:
    """The Storm environment's interpreter: ``USDBRDF_STORM_PYTHON``, else ``.venv-storm`` of the checkout
    this package runs from, else of the current folder; one clear error when there is none."""
    named = os.environ.get("USDBRDF_STORM_PYTHON")
    if named:
        path = Path(named)
        if not path.is_file():
            raise InputError(f"USDBRDF_STORM_PYTHON={named}: no such interpreter")
        return path
    for root in (Path(__file__).resolve().parents[2], Path.cwd()):
        path = root / ".venv-storm" / "bin" / "python"
        if path.is_file():
            return path
    raise InputError("no Storm environment for --storm: run `bash scripts/setup.sh --storm` (creates .venv-storm) "
                     "or set USDBRDF_STORM_PYTHON to a Python with bpy 5.0.1 and PyOpenGL")


def _camera_attrs(camera) -> dict:
    """Focal length, apertures and clipping range (mm, scene units) of a symmetric perspective matrix."""
    p = np.asarray(camera.projection, dtype=np.float64)
    focal = 50.0
    vertical = 2.0 * focal / p[1, 1]  # p[1,1] = 1 / tan(fov_y / 2)
    horizontal = 2.0 * focal / p[0, 0]  # p[0,0] = 1 / tan(fov_x / 2)
    near = p[2, 3] / (p[2, 2] - 1.0)
    far = p[2, 3] / (p[2, 2] + 1.0)
    return {"focal": focal, "horizontal": float(horizontal), "vertical": float(vertical), "near": float(near),
            "far": float(far)}


def write_storm_stage(scene, path: Path) -> Path:
    """``path``: the verifier's :class:`~usdbrdf.verify.scene.Scene` as a USD stage Storm renders alike."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    looks = {}
    layer = os.path.relpath(Path(scene.layer).resolve(), path.resolve().parent)
    for k, mpath in enumerate(scene.materials):
        look = stage.DefinePrim(f"/World/Looks/M{k}")
        look.GetReferences().AddReference(Path(layer).as_posix(), mpath)
        looks[mpath] = UsdShade.Material(look)
    for k, mesh in enumerate(scene.meshes):
        prim = UsdGeom.Mesh.Define(stage, f"/World/Geom/G{k}")
        n = len(mesh.positions)
        prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.positions, dtype=np.float32)))
        prim.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.normals, dtype=np.float32)))
        prim.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n // 3, 3, dtype=np.int32)))
        prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.arange(n, dtype=np.int32)))
        prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        prim.CreateDoubleSidedAttr(bool(mesh.double_sided))
        if mesh.st is not None:  # what a textured UsdPreviewSurface reads
            UsdGeom.PrimvarsAPI(prim).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                    UsdGeom.Tokens.vertex).Set(
                Vt.Vec2fArray.FromNumpy(np.asarray(mesh.st, dtype=np.float32)))
        if mesh.material in looks:
            UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(looks[mesh.material])
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    attrs = _camera_attrs(scene.camera)
    to_world = np.linalg.inv(np.asarray(scene.camera.view, dtype=np.float64))
    cam.AddTransformOp().Set(Gf.Matrix4d(to_world.T.tolist()))  # Gf matrices act on row vectors
    cam.CreateFocalLengthAttr(attrs["focal"])
    cam.CreateHorizontalApertureAttr(attrs["horizontal"])
    cam.CreateVerticalApertureAttr(attrs["vertical"])
    cam.CreateClippingRangeAttr(Gf.Vec2f(attrs["near"], attrs["far"]))
    def set_radiance(lux, rgb) -> None:
        """Intensity = the peak channel, colour = the rest (a normalized light's I or E, or a dome's radiance)."""
        rgb = np.asarray(rgb, dtype=np.float64)
        peak = float(rgb.max())
        lux.CreateIntensityAttr(peak)
        lux.CreateColorAttr(Gf.Vec3f(*map(float, rgb / peak)) if peak > 0 else Gf.Vec3f(0.0, 0.0, 0.0))

    scale = max(1.0, float(np.linalg.norm(scene.camera.eye)))
    for k, light in enumerate(scene.lights):
        if light.is_point:
            lux = UsdLux.SphereLight.Define(stage, f"/World/Lights/L{k}")
            lux.CreateRadiusAttr(1e-3 * scale)  # a point; normalized, its radius does not change its intensity
            lux.CreateTreatAsPointAttr(True)
            lux.AddTranslateOp().Set(Gf.Vec3d(*map(float, light.position)))
        else:
            lux = UsdLux.DistantLight.Define(stage, f"/World/Lights/L{k}")
            # the light shines along its −Z: a right-handed frame whose +Z is −direction
            x, y, z = frame_from_normal(-np.asarray(light.direction, dtype=np.float64))
            m = np.eye(4)
            m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
            lux.AddTransformOp().Set(Gf.Matrix4d(m.T.tolist()))
        lux.CreateNormalizeAttr(True)  # intensity is then I (point) or E (distant) itself
        set_radiance(lux, light.intensity)
    if scene.dome is not None:
        from ..dome import write_environment

        dome = scene.dome
        env_file = path.parent / "dome.exr"  # the environment as the verifier read it, beside the stage
        write_environment(env_file, dome.environment)
        lux = UsdLux.DomeLight.Define(stage, "/World/Lights/Dome")
        lux.CreateTextureFileAttr(Sdf.AssetPath(f"./{env_file.name}"))
        lux.CreateTextureFormatAttr("latlong")
        to_world = np.eye(4)
        to_world[:3, :3] = np.linalg.inv(np.asarray(dome.to_dome, dtype=np.float64))
        lux.AddTransformOp().Set(Gf.Matrix4d(to_world.T.tolist()))
        set_radiance(lux, dome.radiance)
    stage.GetRootLayer().Save()
    return path


#: What :func:`render_storm` can make each Material show (``storm_render.py --surface``).
STORM_SURFACES = ("factored", "openpbr", "preview")


def render_storm(stage: Path, out: Path, size: int, surface: str = "factored", python: Path | None = None,
                 frames: int = 0) -> tuple[Path, float | None]:
    """Render ``stage`` through Storm into ``out`` (linear EXR), each Material showing ``surface`` (one of
    :data:`STORM_SURFACES`); one clear error when Storm fails. Returns ``out`` and, with ``frames``, the median
    ms of that many warm Storm frames (else None)."""
    if surface not in STORM_SURFACES:
        raise ValueError(f"surface must be one of {STORM_SURFACES}, got {surface!r}")
    python = python or storm_python()
    cmd = [str(python), str(STORM_SCRIPT), str(stage), str(out), "--size", str(int(size)), "--surface", surface]
    if frames > 0:
        cmd += ["--frames", str(int(frames))]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=STORM_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        raise InputError(f"Storm did not finish {stage} within {STORM_TIMEOUT_S} s") from exc
    if proc.returncode != 0 or not Path(out).is_file():
        lines = [line for line in (proc.stderr or proc.stdout).strip().splitlines() if line.strip()]
        raise InputError(f"Storm could not render {stage}: {lines[-1] if lines else f'exit {proc.returncode}'}")
    frame_ms = next((float(line.split()[1]) for line in proc.stdout.splitlines() if line.startswith("frame_ms ")),
                    None)
    return Path(out), frame_ms
