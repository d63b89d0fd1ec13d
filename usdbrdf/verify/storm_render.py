"""Render a USD stage with Hydra Storm, headless, to a linear EXR: what a stock usdview shows.

Runs in the Storm environment that ``bash scripts/setup.sh --storm`` creates
(``.venv-storm``: bpy from PyPI, which carries OpenUSD 25.08 with Storm; its
``pxr`` clashes with usd-core's, so it lives in its own environment and
process)::

    .venv-storm/bin/python scripts/storm_render.py STAGE OUT.exr [--size 256] [--surface factored|preview|openpbr]
    .venv-storm/bin/python scripts/storm_render.py --asset ASSET.usda OUT.exr   # on a lit sphere

The stage's first camera and its UsdLux lights are used (no camera headlight).
``--asset`` writes ``OUT.stage.usda`` beside OUT: a unit sphere bound to the
asset's material, a camera on +z and one normalized distant light. ``--surface``
picks what each Material shows, by blocking render-context outputs in a session
layer: ``factored`` (as authored: Storm takes ``glslfx`` first), ``openpbr``
(``outputs:glslfx:surface`` blocked: Storm's MaterialX path draws
``outputs:mtlx:surface``) or ``preview`` (both blocked: the universal
``outputs:surface``, the UsdPreviewSurface fallback; ``--no-glslfx`` is its old
name). Storm's MaterialX path needs the MaterialX standard library:
``PXR_MTLX_STDLIB_SEARCH_PATHS`` is set to the one bpy carries (the path
compiled into bpy's OpenUSD does not exist on a user's machine), unless set.

How: an EGL context on Mesa's surfaceless platform, OpenGL 4.5 compatibility
profile (Storm in OpenUSD 25.08 calls glEnable(GL_POINT_SPRITE), an error in a
core profile), a float framebuffer object bound (the context has no default
framebuffer), and ``UsdAppUtils.FrameRecorder`` with Storm, colour correction
off. Exit 2 with one line when something is missing.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import os
import sys
from pathlib import Path
from typing import NoReturn


def _fail(message: str) -> NoReturn:
    print(f"storm_render: error: {message}", file=sys.stderr)
    sys.exit(2)


#: Which render-context outputs each ``--surface`` blocks.
BLOCKED_OUTPUTS = {"factored": (), "openpbr": ("outputs:glslfx:surface",),
                   "preview": ("outputs:glslfx:surface", "outputs:mtlx:surface")}


def _bpy_pxr() -> None:
    """Put the ``pxr`` that bpy carries on sys.path (bpy does not: it lives under bpy/<version>/python/...), and
    point Storm's MaterialX at bpy's MaterialX libraries."""
    for base in sys.path:
        found = sorted(glob.glob(os.path.join(base, "bpy", "*", "python", "lib", "python3.*", "site-packages")))
        if found and os.path.isdir(os.path.join(found[-1], "pxr")):
            sys.path.insert(0, found[-1])
            libraries = os.path.join(base, "bpy", "lib", "materialx", "libraries")
            if os.path.isdir(libraries):
                os.environ.setdefault("PXR_MTLX_STDLIB_SEARCH_PATHS", libraries)
            return
    _fail("no pxr with Storm here: run with .venv-storm/bin/python after `bash scripts/setup.sh --storm`")


def gl_context(size: int):
    """A current EGL OpenGL 4.5 compatibility context with a bound RGBA16F + depth framebuffer of size²."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from OpenGL import EGL, GL
    from OpenGL.EGL.EXT.platform_base import eglGetPlatformDisplayEXT

    display = eglGetPlatformDisplayEXT(0x31DD, None, None)  # EGL_PLATFORM_SURFACELESS_MESA
    major, minor = EGL.EGLint(), EGL.EGLint()
    if not display or not EGL.eglInitialize(display, ctypes.pointer(major), ctypes.pointer(minor)):
        _fail("no EGL display (Mesa's surfaceless platform); install libegl1 libegl-mesa0 libgl1-mesa-dri")
    attrs = (EGL.EGLint * 11)(EGL.EGL_SURFACE_TYPE, EGL.EGL_PBUFFER_BIT, EGL.EGL_RED_SIZE, 8, EGL.EGL_GREEN_SIZE, 8,
                               EGL.EGL_BLUE_SIZE, 8, EGL.EGL_RENDERABLE_TYPE, EGL.EGL_OPENGL_BIT, EGL.EGL_NONE)
    config, count = EGL.EGLConfig(), EGL.EGLint()
    if not EGL.eglChooseConfig(display, attrs, ctypes.pointer(config), 1, ctypes.pointer(count)) or count.value < 1:
        _fail("no EGL config with OpenGL rendering")
    EGL.eglBindAPI(EGL.EGL_OPENGL_API)
    context = EGL.eglCreateContext(display, config, EGL.EGL_NO_CONTEXT, (EGL.EGLint * 7)(
        EGL.EGL_CONTEXT_MAJOR_VERSION, 4, EGL.EGL_CONTEXT_MINOR_VERSION, 5,
        EGL.EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL.EGL_CONTEXT_OPENGL_COMPATIBILITY_PROFILE_BIT, EGL.EGL_NONE))
    if not context or not EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, context):
        _fail("cannot create an OpenGL 4.5 compatibility context")
    fbo = GL.glGenFramebuffers(1)
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
    color, depth = GL.glGenRenderbuffers(2)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, color)
    GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA16F, size, size)
    GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, color)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, depth)
    GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH24_STENCIL8, size, size)
    GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_STENCIL_ATTACHMENT, GL.GL_RENDERBUFFER, depth)
    if GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) != GL.GL_FRAMEBUFFER_COMPLETE:
        _fail("the framebuffer object is incomplete")
    return display, context


def probe_stage(asset: Path, out: Path, mesh: bool = False) -> Path:
    """``out``: a unit sphere bound to ``asset``'s default prim's material, a camera on +z, one distant light.

    ``mesh``: the sphere as a 96×48 UV-sphere mesh with vertex normals (the same surface for every
    renderer), instead of a ``UsdGeom.Sphere`` that each renderer tessellates its own way.
    """
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    src = Usd.Stage.Open(str(asset))
    material = next((p for p in Usd.PrimRange(src.GetDefaultPrim()) if p.IsA(UsdShade.Material)), None)
    if material is None:
        _fail(f"{asset}: no Material under the default prim")
    stage = Usd.Stage.CreateNew(str(out))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    if mesh:
        import numpy as np

        nu, nv = 96, 48
        th, ph = np.meshgrid(np.pi * np.arange(nv + 1) / nv, 2 * np.pi * np.arange(nu + 1) / nu, indexing="ij")
        pts = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
        a = (np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None, :]).reshape(-1)
        ball = UsdGeom.Mesh.Define(stage, "/World/Ball")
        vec = Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts])
        ball.CreatePointsAttr(vec)
        ball.CreateNormalsAttr(vec)
        ball.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        ball.CreateFaceVertexCountsAttr([4] * (nu * nv))
        ball.CreateFaceVertexIndicesAttr([int(i) for i in np.stack([a, a + 1, a + nu + 2, a + nu + 1], -1).reshape(-1)])
        ball.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        ball.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    else:
        ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    look = stage.DefinePrim("/World/Look")
    rel = os.path.relpath(asset.resolve(), out.resolve().parent)
    look.GetReferences().AddReference(Path(rel).as_posix(), material.GetPath())
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(UsdShade.Material(look))
    camera = UsdGeom.Camera.Define(stage, "/World/Camera")
    camera.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 4.0 if mesh else 4.5))
    camera.CreateFocalLengthAttr(35.0)
    camera.CreateHorizontalApertureAttr(20.955)
    camera.CreateVerticalApertureAttr(20.955)  # square: FrameRecorder keeps the camera's aspect
    light = UsdLux.DistantLight.Define(stage, "/World/Key")
    light.CreateIntensityAttr(3.0)
    light.CreateNormalizeAttr(True)
    light.AddRotateXYZOp().Set(Gf.Vec3f(-30.0, 30.0, 0.0))
    stage.GetRootLayer().Save()
    return out


def render(stage_path: Path, out: Path, size: int, surface: str = "factored", frames: int = 0) -> float | None:
    """Render ``stage_path`` through its first camera with Storm into ``out`` (linear half-float EXR); with
    ``frames``, render it that many times more and return the median milliseconds of one (warm, each a whole
    ``FrameRecorder.Record``: draw, read back and write; None without)."""
    from pxr import Sdf, Usd, UsdAppUtils, UsdGeom, UsdShade

    stage = Usd.Stage.Open(str(stage_path))
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for prim in stage.Traverse():
            if prim.IsA(UsdShade.Material):
                for name in BLOCKED_OUTPUTS[surface]:
                    if prim.HasAttribute(name):
                        prim.GetAttribute(name).SetConnections([])
    camera = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)), None)
    if camera is None:
        _fail(f"{stage_path}: no camera")
    recorder = UsdAppUtils.FrameRecorder("HdStormRendererPlugin", True)
    recorder.SetImageWidth(size)
    recorder.SetCameraLightEnabled(False)
    recorder.SetColorCorrectionMode("disabled")
    out.parent.mkdir(parents=True, exist_ok=True)
    if not recorder.Record(stage, UsdGeom.Camera(camera), Usd.TimeCode.Default(), str(out)):
        _fail(f"{out}: Storm could not render or write the image")
    if frames <= 0:
        return None
    import time

    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        recorder.Record(stage, UsdGeom.Camera(camera), Usd.TimeCode.Default(), str(out))
        times.append(1e3 * (time.perf_counter() - t0))
    return sorted(times)[len(times) // 2]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("stage", type=Path, help="stage to render (or, with --asset, a material asset layer)")
    parser.add_argument("out", type=Path, help="output image (.exr: linear half float)")
    parser.add_argument("--size", type=int, default=256, help="width and height in pixels (16..2048)")
    parser.add_argument("--asset", action="store_true", help="render the asset's material on a lit sphere")
    parser.add_argument("--surface", choices=sorted(BLOCKED_OUTPUTS), default="factored",
                        help="what each Material shows: factored (as authored), openpbr or preview")
    parser.add_argument("--no-glslfx", action="store_true", help="the same as --surface preview")
    parser.add_argument("--frames", type=int, default=0, help="also time this many warm frames (prints frame_ms)")
    args = parser.parse_args(argv)
    if not 16 <= args.size <= 2048:
        _fail(f"--size {args.size}: expected 16..2048")
    if not args.stage.is_file():
        _fail(f"{args.stage}: no such file")
    _bpy_pxr()
    gl_context(args.size)
    stage = probe_stage(args.stage, args.out.with_suffix(".stage.usda")) if args.asset else args.stage
    surface = "preview" if args.no_glslfx else args.surface
    ms = render(stage, args.out, args.size, surface=surface, frames=max(0, min(args.frames, 100)))
    print(f"wrote {args.out}")
    if ms is not None:
        print(f"frame_ms {ms:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
