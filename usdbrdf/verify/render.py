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

import numpy as np

from . import gl as _gl

__all__ = ["MaterialGpu", "Renderer", "GBuffer"]


@dataclass
class MaterialGpu:
    """What one material needs on the GPU: a factorization (or None), preview parameters, a table (or None)."""

    factorization: object | None
    preview: object
    table: np.ndarray | None = None
    _textures: list = field(default_factory=list)
    _table_tex: object = None


@dataclass
class GBuffer:
    """Per-pixel raw interpolated world position, normal, tangent (H, W, 3) and material index (H, W; −1 = empty)."""

    position: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    material: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        return self.material >= 0


class Renderer:
    """Draws a :class:`usdbrdf.verify.scene.Scene` headlessly at ``size`` × ``size``."""

    def __init__(self, scene, materials: dict, size: int, ctx=None):
        import moderngl

        self.ctx = ctx or _gl.create_context()
        self.scene = scene
        self.size = int(size)
        self.materials = materials  # path -> MaterialGpu
        self.order = list(materials)  # material index = position in this list
        ctx = self.ctx
        self.programs = {k: _gl.program(ctx, k) for k in _gl.PROGRAMS}
        vp = np.ascontiguousarray(scene.camera.view_projection.T, dtype="f4")  # column-major for GL
        for prog in self.programs.values():
            prog["u_view_proj"].write(vp.tobytes())
            if "u_light_count" in prog:
                _gl.set_lights(prog, scene.lights, scene.camera.eye)
        self.buffers, self.vaos = [], {k: [] for k in _gl.PROGRAMS}
        for mesh in scene.meshes:
            data = np.concatenate([mesh.positions, mesh.normals, mesh.tangents], axis=1).astype("f4")
            buf = ctx.buffer(np.ascontiguousarray(data).tobytes())
            self.buffers.append(buf)
            for k, prog in self.programs.items():
                attrs = [a for a in ("in_pos", "in_nrm", "in_tan") if a in prog]
                fmt = " ".join("3f" if a in attrs else "12x" for a in ("in_pos", "in_nrm", "in_tan"))
                self.vaos[k].append(ctx.vertex_array(prog, [(buf, fmt, *attrs)]))
        self.unrolled = {}  # material path -> (program, [vao per mesh])
        for path, mat in materials.items():
            if mat.factorization is not None:
                mat._textures = _gl.upload_factor_textures(ctx, mat.factorization)
                prog = _gl.unrolled_program(ctx, mat.factorization)
                prog["u_view_proj"].write(vp.tobytes())
                _gl.set_lights(prog, scene.lights, scene.camera.eye)
                self.unrolled[path] = (prog, [ctx.vertex_array(prog, [(b, "3f 3f 3f", "in_pos", "in_nrm", "in_tan")])
                                              for b in self.buffers])
            if mat.table is not None:
                mat._table_tex = _gl.upload_table(ctx, mat.table)
        s = self.size
        self.depth = ctx.depth_renderbuffer((s, s))
        self.color = ctx.texture((s, s), 4, dtype="f4")
        self.fbo = ctx.framebuffer(color_attachments=[self.color], depth_attachment=self.depth)
        self.gtex = [ctx.texture((s, s), 4, dtype="f4") for _ in range(3)]
        self.gdepth = ctx.depth_renderbuffer((s, s))
        self.gfbo = ctx.framebuffer(color_attachments=self.gtex, depth_attachment=self.gdepth)
        self._moderngl = moderngl

    # --- drawing ------------------------------------------------------------------------

    def _bind_material(self, kind: str, prog, mat: MaterialGpu) -> str:
        """Set the material's uniforms for ``kind``; returns the kind actually drawn (fallback when not factored)."""
        from ..usd import MAX_TEXTURES, glsl_uniforms

        if kind in ("factored", "unrolled") and mat.factorization is None:
            kind = "preview"
        if kind == "tabulated" and mat._table_tex is None:
            kind = "preview"
        prog = self.programs[kind] if kind != "unrolled" else prog
        if kind in ("factored", "unrolled"):
            for slot in range(MAX_TEXTURES):  # unused slots get texture 0, so no sampler reads an unbound unit
                mat._textures[slot if slot < len(mat._textures) else 0].use(slot)
                if f"usdbrdf_tex{slot}" in prog:
                    prog[f"usdbrdf_tex{slot}"].value = slot
            for name, value in glsl_uniforms(mat.factorization).items():
                if name in prog:
                    uniform = prog[name]
                    if isinstance(value, list):
                        # a program specialised to its layout keeps only the array elements it reads
                        n = max(1, int(getattr(uniform, "array_length", len(value))))
                        value = value[:n] if n > 1 else value[0]
                    uniform.value = value
        elif kind == "preview":
            p = mat.preview
            prog["u_diffuse"].value = tuple(float(x) for x in p.diffuse)
            prog["u_f0"].value = tuple(float(x) for x in p.f0)
            prog["u_f90"].value = tuple(float(x) for x in p.f90)
            prog["u_alpha"].value = float(p.alpha)
        elif kind == "tabulated":
            mat._table_tex.use(4)
            prog["u_table"].value = 4
        return kind

    def _draw(self, kind: str) -> None:
        ctx = self.ctx
        ctx.enable(self._moderngl.DEPTH_TEST)
        if kind == "gbuffer":
            self.gfbo.use()
            self.gfbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            prog = self.programs["gbuffer"]
            for mesh, vao in zip(self.scene.meshes, self.vaos["gbuffer"]):
                prog["u_material_id"].value = float(self._index(mesh.material) + 1)
                vao.render(self._moderngl.TRIANGLES)
            return
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for k, mesh in enumerate(self.scene.meshes):
            mat = self.materials.get(mesh.material)
            unrolled = self.unrolled.get(mesh.material) if kind == "unrolled" else None
            prog = unrolled[0] if unrolled else self.programs["preview" if kind == "unrolled" else kind]
            drawn = self._bind_material(kind, prog, mat)
            vao = unrolled[1][k] if drawn == "unrolled" else self.vaos[drawn][k]
            vao.render(self._moderngl.TRIANGLES)

    def _index(self, material) -> int:
        return self.order.index(material) if material in self.materials else -1

    def _read(self, fbo, attachment: int = 0) -> np.ndarray:
        s = self.size
        raw = fbo.read(components=4, dtype="f4", attachment=attachment)
        return np.frombuffer(raw, dtype="f4").reshape(s, s, 4)[::-1].astype(np.float64)

    def render(self, kind: str) -> np.ndarray:
        """One frame of ``"factored"``, ``"unrolled"``, ``"preview"`` or ``"tabulated"``: linear radiance (H, W, 3)."""
        self._draw(kind)
        return self._read(self.fbo)[..., :3]

    def gbuffer(self) -> GBuffer:
        """The G-buffer pass, read back."""
        self._draw("gbuffer")
        pos, nrm, tan = (self._read(self.gfbo, k) for k in range(3))
        material = np.rint(pos[..., 3]).astype(np.int64) - 1
        return GBuffer(pos[..., :3], nrm[..., :3], tan[..., :3], material)

    def time(self, kind: str, frames: int = 10, warmup: int = 2) -> float:
        """Median milliseconds per frame of ``kind`` (draw + finish, no readback), same context, same run."""
        times = []
        for k in range(warmup + frames):
            t0 = time.perf_counter()
            self._draw(kind)
            self.ctx.finish()
            if k >= warmup:
                times.append(1e3 * (time.perf_counter() - t0))
        return float(np.median(times))

    def release(self) -> None:
        """Free the GL objects (the context too when this renderer made it)."""
        for mat in self.materials.values():
            for tex in mat._textures:
                tex.release()
            if mat._table_tex is not None:
                mat._table_tex.release()
        for vaos in self.vaos.values():
            for vao in vaos:
                vao.release()
        for prog, vaos in self.unrolled.values():
            for vao in vaos:
                vao.release()
            prog.release()
        for obj in self.buffers + list(self.programs.values()) + self.gtex + [
            self.color, self.depth, self.fbo, self.gdepth, self.gfbo
        ]:
            obj.release()
