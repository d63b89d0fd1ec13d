"""The GPU passes: G-buffer, factored (real-time), UsdPreviewSurface fallback and tabulated reference shader.

:class:`Renderer` owns the context, the vertex buffers of the scene's meshes
and one float framebuffer per pass. Images come back as float64 (H, W, C)
arrays with the TOP row first (image-file order): the one row flip between
GL's bottom-up framebuffer and files happens in :meth:`Renderer._read`.
Timings (:meth:`Renderer.time`) are the median of repeated frames, each
ended by ``ctx.finish()`` so the GPU (llvmpipe here) has really drawn it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from ..dome import DOME_TABLE_ROWS
from . import gl as _gl
from .passes import PASSES, get_pass

if TYPE_CHECKING:
    import moderngl

    from ..openpbr import OpenPbr

__all__ = ["MaterialGpu", "Renderer", "GBuffer"]


@dataclass
class MaterialGpu:
    """What one material needs on the GPU: a factorization (or None), preview parameters, a table (or None)."""

    factorization: object | None
    preview: object
    table: np.ndarray | None = None
    #: The asset's dome table (:mod:`usdbrdf.dome`; zeros for an asset without one).
    dome_table: np.ndarray | None = None
    #: The material's OpenPBR fallback (None: it has none, or it is not drawn).
    openpbr: OpenPbr | None = None
    _textures: list = field(default_factory=list)
    _table_tex: object = None
    _dome_tex: object = None
    #: The preview's textures on the GPU (usdbrdf.verify.uv_texture), by input name.
    _uv_textures: dict = field(default_factory=dict)


@dataclass
class GBuffer:
    """Per-pixel raw interpolated world position, normal, tangent (H, W, 3), material index (H, W; −1 = empty)
    and texture coordinates ``primvars:st`` (H, W, 2; zeros where a gprim has none; None: not drawn)."""

    position: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    material: np.ndarray
    st: np.ndarray | None = None

    @property
    def covered(self) -> np.ndarray:
        return self.material >= 0


def _set_lights(prog, lights, eye) -> None:
    """Light a program with its own uniforms: the verifier's (``u_light_*``, :func:`usdbrdf.verify.gl.set_lights`)
    or MaterialX's (``u_lightData``, :func:`usdbrdf.verify.mtlx_gl.set_openpbr_lights`); the G-buffer has none."""
    if "u_numActiveLightSources" in prog:
        from .mtlx_gl import set_openpbr_lights

        set_openpbr_lights(prog, lights, eye)
    elif "u_light_count" in prog:
        _gl.set_lights(prog, lights, eye)


class Renderer:
    """Draws a :class:`usdbrdf.verify.scene.Scene` headlessly, ``size`` pixels wide and as high as the camera's
    aspect makes it (:meth:`usdbrdf.verify.scene.Camera.image_size`): the G-buffer and every
    registered shading pass (:data:`usdbrdf.verify.passes.PASSES`)."""

    def __init__(self, scene, materials: dict, size: int, ctx=None):
        import moderngl

        self.ctx = ctx or _gl.create_context()
        self.scene = scene
        self.size = int(size)
        self.width, self.height = scene.camera.image_size(self.size)
        self.materials = materials  # path -> MaterialGpu
        self.order = list(materials)  # material index = position in this list
        ctx = self.ctx
        self.buffers = []
        for mesh in scene.meshes:
            st = mesh.st if mesh.st is not None else np.zeros((len(mesh.positions), 2))
            data = np.concatenate([mesh.positions, mesh.normals, mesh.tangents, st], axis=1).astype("f4")
            self.buffers.append(ctx.buffer(np.ascontiguousarray(data).tobytes()))
        self.dome = scene.dome
        self.dome_maps = None
        if self.dome is not None:
            from .dome_gl import build_dome_maps

            self.dome_maps = build_dome_maps(ctx, self.dome.environment)
        for mat in materials.values():
            if mat.factorization is not None:
                mat._textures = _gl.upload_factor_textures(ctx, mat.factorization)
                table = mat.dome_table if mat.dome_table is not None else np.zeros((DOME_TABLE_ROWS, 2, 3))
                mat._dome_tex = _gl.upload_dome_table(ctx, table)
            if mat.table is not None:
                mat._table_tex = _gl.upload_table(ctx, mat.table)
            for name, (texture, _) in getattr(mat.preview, "textures", {}).items():
                mat._uv_textures[name] = _gl.upload_uv_texture(ctx, texture)
        # (pass name, material path or None) -> (program, [vertex array per mesh])
        self.programs: dict[tuple[str, str | None], tuple[moderngl.Program, list]] = {
            ("gbuffer", None): self._program(_gl.program(ctx, "gbuffer"))
        }
        for rp in PASSES.values():
            if rp.per_material:
                for path, mat in materials.items():
                    if rp.can_draw(mat):
                        self.programs[(rp.name, path)] = self._program(rp.compile(ctx, mat))
            elif rp.fallback is None or rp.applies(materials.values()):  # a pass no material needs: not compiled
                self.programs[(rp.name, None)] = self._program(rp.compile(ctx, None))
        wh = (self.width, self.height)
        self.depth = ctx.depth_renderbuffer(wh)
        self.color = ctx.texture(wh, 4, dtype="f4")
        self.fbo = ctx.framebuffer(color_attachments=[self.color], depth_attachment=self.depth)
        self.gtex = [ctx.texture(wh, 4, dtype="f4") for _ in range(3)]
        self.gdepth = ctx.depth_renderbuffer(wh)
        self.gfbo = ctx.framebuffer(color_attachments=self.gtex, depth_attachment=self.gdepth)
        self._moderngl = moderngl

    def _program(self, prog):
        """``prog`` with the camera and lights set, and its vertex array per mesh."""
        vp = np.ascontiguousarray(self.scene.camera.view_projection.T, dtype="f4")  # column-major for GL
        prog["u_view_proj"].write(vp.tobytes())
        _set_lights(prog, self.scene.lights, self.scene.camera.eye)
        _gl.set_dome(prog, self.dome, self.dome_maps)
        layout = (("in_pos", "3f", "12x"), ("in_nrm", "3f", "12x"), ("in_tan", "3f", "12x"), ("in_st", "2f", "8x"))
        attrs = [a for a, _, _ in layout if a in prog]
        fmt = " ".join(used if a in attrs else skipped for a, used, skipped in layout)
        return prog, [self.ctx.vertex_array(prog, [(buf, fmt, *attrs)]) for buf in self.buffers]

    def set_lights(self, lights) -> None:
        """Light every shading program with ``lights`` (the scene's own are set at construction)."""
        for prog, _ in self.programs.values():
            _set_lights(prog, lights, self.scene.camera.eye)

    def set_dome(self, on: bool) -> None:
        """Switch the scene's DomeLight on or off in every shading program (on at construction)."""
        for prog, _ in self.programs.values():
            _gl.set_dome(prog, self.dome if on else None, self.dome_maps)

    # --- drawing ------------------------------------------------------------------------

    def _drawn_by(self, name: str, path: str | None):
        """The pass that draws material ``path`` when ``name`` is asked for (following fallbacks) and its
        program's key."""
        rp = get_pass(name)
        while not rp.can_draw(self.materials.get(path)):
            if rp.fallback is None:
                raise ValueError(f"render pass {rp.name!r} cannot draw {path!r} and has no fallback")
            rp = get_pass(rp.fallback)
        return rp, (rp.name, path if rp.per_material else None)

    def _draw(self, kind: str) -> None:
        ctx = self.ctx
        ctx.enable(self._moderngl.DEPTH_TEST)
        if kind == "gbuffer":
            self.gfbo.use()
            self.gfbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            prog, vaos = self.programs[("gbuffer", None)]
            for mesh, vao in zip(self.scene.meshes, vaos):
                cast("moderngl.Uniform", prog["u_material_id"]).value = float(self._index(mesh.material) + 1)
                if "u_double_sided" in prog:
                    cast("moderngl.Uniform", prog["u_double_sided"]).value = int(mesh.double_sided)
                vao.render(self._moderngl.TRIANGLES)
            return
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if self.dome_maps is not None:
            for name, unit in _gl.DOME_MAP_UNITS.items():
                getattr(self.dome_maps, name.removeprefix("u_dome_")).use(unit)
        for k, mesh in enumerate(self.scene.meshes):
            rp, key = self._drawn_by(kind, mesh.material)
            prog, vaos = self.programs[key]
            rp.bind(prog, self.materials.get(mesh.material))
            if "u_double_sided" in prog:
                cast("moderngl.Uniform", prog["u_double_sided"]).value = int(mesh.double_sided)
            vaos[k].render(self._moderngl.TRIANGLES)

    def _index(self, material) -> int:
        return self.order.index(material) if material in self.materials else -1

    def _read(self, fbo, attachment: int = 0) -> np.ndarray:
        raw = fbo.read(components=4, dtype="f4", attachment=attachment)
        return np.frombuffer(raw, dtype="f4").reshape(self.height, self.width, 4)[::-1].astype(np.float64)

    def render(self, kind: str) -> np.ndarray:
        """One frame of a registered pass (:data:`usdbrdf.verify.passes.PASSES`): linear radiance (H, W, 3)."""
        self._draw(kind)
        return self._read(self.fbo)[..., :3]

    def gbuffer(self) -> GBuffer:
        """The G-buffer pass, read back."""
        self._draw("gbuffer")
        pos, nrm, tan = (self._read(self.gfbo, k) for k in range(3))
        material = np.rint(pos[..., 3]).astype(np.int64) - 1
        return GBuffer(pos[..., :3], nrm[..., :3], tan[..., :3], material, np.stack([nrm[..., 3], tan[..., 3]], -1))

    def time(self, kinds, frames: int = 10, warmup: int = 2) -> dict:
        """Median milliseconds per frame of each pass in ``kinds`` (draw + finish, no readback), same context.

        The passes take turns frame by frame, so a machine that slows down during the run slows them alike
        and their ratios stay fair.
        """
        times = {kind: [] for kind in kinds}
        for k in range(warmup + frames):
            for kind in kinds:
                t0 = time.perf_counter()
                self._draw(kind)
                self.ctx.finish()
                if k >= warmup:
                    times[kind].append(1e3 * (time.perf_counter() - t0))
        return {kind: float(np.median(t)) for kind, t in times.items()}

    def release(self) -> None:
        """Free the GL objects (the context too when this renderer made it)."""
        for mat in self.materials.values():
            for tex in mat._textures:
                tex.release()
            if mat._table_tex is not None:
                mat._table_tex.release()
            if mat._dome_tex is not None:
                mat._dome_tex.release()
            for tex in mat._uv_textures.values():
                tex.release()
        if self.dome_maps is not None:
            self.dome_maps.release()
        for prog, vaos in self.programs.values():
            for vao in vaos:
                vao.release()
            prog.release()
        for obj in self.buffers + self.gtex + [
            self.color, self.depth, self.fbo, self.gdepth, self.gfbo
        ]:
            obj.release()
