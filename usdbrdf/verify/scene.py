"""A USD stage as the verifier draws it: triangle meshes in world space, point/distant lights, a camera, bindings.

Everything is flattened to what one rasteriser and one CPU reference need, so
both read the very same numbers:

* :class:`DrawMesh` — unindexed triangles (three corners each) in world space
  with per-corner normal and tangent, and the bound Material's path.
  ``UsdGeom.Mesh`` polygons are fan-triangulated; ``UsdGeom.Sphere`` is a UV
  sphere (:func:`uv_sphere`). World transforms come from ``UsdGeom.XformCache``
  (normals by the inverse transpose).
* Tangents: the mesh's ``tangents`` primvar if present; else dP/du of the
  ``st`` primvar (per triangle, accumulated per vertex); else, for the sphere,
  the analytic dP/dφ (along the parallels). Whatever remains is completed by
  :func:`usdbrdf.geometry.frame_from_normal`. The renderer and the reference
  then Gram-Schmidt the interpolated tangent against the interpolated normal
  per pixel, identically.
* :class:`Light` — the paper's lighting model (DESIGN.md §2, eq. 2):
  L_o = Σ_l f(w_o, w_l) max(0, n·w_l) E_l with E_l = I_l / r_l² for a point
  light and E_l = I_l for a distant one. ``UsdLux.SphereLight`` (and other
  positional lights) become point lights at their world position,
  ``DistantLight`` a direction (its −Z axis). The light's radiance is
  L = intensity · 2^exposure · color, and I = L × the light's emitting area
  seen broadside (π r² for a sphere or disk, width · height for a rect, 2 r ·
  length for a cylinder) or, for a distant light, E = L × the solid angle of
  its disc, 2π (1 − cos(angle / 2)) — unless ``normalize`` is on, which
  divides that area out (I = L, E = L). This is how Hydra Storm reads them
  (OpenUSD 25.08, measured on a Lambert sphere: a DistantLight of intensity 10
  gives E = 10 normalized and 6.7·10⁻⁴ (angle 0.53°) not; a SphereLight of
  radius 0.1 at 4 units gives E = 10 / 16 normalized and π 0.1² times that
  not), so one stage lights both renderers alike. Area lights become isotropic
  point lights here (their cosine emission is not modelled).
* :class:`Camera` — ``UsdGeom.Camera`` through ``Gf.Camera`` (view and
  projection matrices, the aperture's aspect ratio: the image is ``size`` wide
  and ``int(size / aspect)`` high, as Storm's frame recorder makes it), or a
  square camera that frames the geometry.

A stage with no geometry (a material asset written by ``usdbrdf convert``)
gets :func:`default_scene`: a unit UV sphere bound to the (first) factored
material, a camera on the +Z axis and :func:`default_lights`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..geometry import frame_from_normal, normalize

#: Largest verifier image side: a 4096² float RGBA image is 256 MiB, and a render keeps several.
MAX_VERIFY_SIZE = 4096

__all__ = [
    "Light",
    "DomeLight",
    "dome_from_file",
    "Camera",
    "DrawMesh",
    "Scene",
    "load_scene",
    "default_scene",
    "default_lights",
    "parse_lights",
    "uv_sphere",
    "look_at",
    "perspective",
]


@dataclass(frozen=True)
class Light:
    """A point light (``position``) or a distant light (``direction``, pointing from the light into the scene).

    ``intensity`` is RGB: radiant intensity I for a point light (irradiance
    I / r² at distance r), irradiance at normal incidence for a distant one.
    """

    intensity: tuple
    position: tuple | None = None
    direction: tuple | None = None
    name: str = ""

    def __post_init__(self):
        if (self.position is None) == (self.direction is None):
            raise InputError(f"light {self.name or '(unnamed)'}: give a position (point light) or a direction "
                             "(distant light), exactly one")

    @property
    def is_point(self) -> bool:
        return self.position is not None

    def as_dict(self) -> dict:
        d = {"name": self.name, "intensity": list(self.intensity)}
        if self.position is not None:  # is_point
            d["position"] = list(self.position)
        elif self.direction is not None:
            d["direction"] = list(self.direction)
        return d


@dataclass(frozen=True, eq=False)
class DomeLight:
    """A DomeLight as Storm lights with it: radiance from world direction w is
    ``radiance`` × ``environment.radiance(to_dome @ w)`` (:mod:`usdbrdf.dome`'s lat-long convention).

    ``radiance`` is intensity · 2^exposure · color (``normalize`` does not apply
    to a dome); ``to_dome`` the 3×3 rotation from world into the dome's frame
    (the inverse of the light's local-to-world transform); ``texture`` the
    resolved image file (None: a constant white dome, as UsdLux defines it; Storm itself then binds no dome
    maps and draws UsdPreviewSurface black).
    """

    radiance: tuple
    environment: Any
    to_dome: np.ndarray
    texture: str | None = None
    name: str = ""

    def as_dict(self) -> dict:
        return {"name": self.name, "dome": True, "intensity": list(self.radiance), "texture": self.texture,
                "environment_size": list(self.environment.shape[::-1]),
                "to_dome": [[float(x) for x in row] for row in np.asarray(self.to_dome)]}


def dome_from_file(path, intensity: float = 1.0) -> DomeLight:
    """A DomeLight of ``intensity`` with the lat-long image ``path`` in the world's frame (``verify --dome``)."""
    from ..dome import Environment

    if not (isinstance(intensity, (int, float)) and math.isfinite(intensity) and intensity >= 0):
        raise InputError(f"dome intensity must be a finite number >= 0, got {intensity!r}")
    env = Environment.read(path)
    return DomeLight((float(intensity),) * 3, env, np.eye(3), texture=str(Path(path).resolve()), name="dome")


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: ``view`` and ``projection`` are 4×4 numpy matrices for column vectors (OpenGL convention)."""

    view: np.ndarray
    projection: np.ndarray
    eye: np.ndarray
    name: str = ""
    #: Image width over height (the aperture's, for a stage camera).
    aspect: float = 1.0

    @property
    def view_projection(self) -> np.ndarray:
        return self.projection @ self.view

    def image_size(self, width: int) -> tuple[int, int]:
        """(width, height) in pixels of an image ``width`` wide: the height truncated, as UsdAppUtils'
        FrameRecorder computes it, so the verifier's images and Storm's have the same pixels."""
        return int(width), max(1, int(width / self.aspect))


@dataclass
class DrawMesh:
    """Unindexed world-space triangles: ``positions``, ``normals``, ``tangents`` (3T, 3) float64; ``material`` path;
    ``double_sided``: the gprim's ``doubleSided`` (its back faces are shaded with the normal turned, as Storm
    does; a single-sided one is not culled there, only unlit from behind). Each triangle winds counter-clockwise
    seen from its front."""

    name: str
    positions: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    material: str | None
    double_sided: bool = False
    #: ``primvars:st`` per corner (3T, 2), None where the gprim has none (a textured material reads (0, 0)).
    st: np.ndarray | None = None

    @property
    def triangle_count(self) -> int:
        return len(self.positions) // 3


@dataclass
class Scene:
    """What the verifier renders: meshes, lights, camera, and the stage's root layer path."""

    meshes: list
    lights: list
    camera: Camera
    layer: Path
    stage: Any = None  # the Usd.Stage it was read from
    default: bool = False
    notes: list = field(default_factory=list)
    #: The DomeLight lighting the scene (None: none); :class:`DomeLight`.
    dome: Any = None

    @property
    def materials(self) -> list[str]:
        """Bound material paths (None for unbound meshes left out), in first-use order."""
        out = []
        for m in self.meshes:
            if m.material is not None and m.material not in out:
                out.append(m.material)
        return out


# --- matrices -------------------------------------------------------------------------------


def look_at(eye, target, up) -> np.ndarray:
    """OpenGL view matrix (camera looks along −Z) for column vectors."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    f = normalize(target - eye)
    s = normalize(np.cross(f, up))
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL projection matrix (vertical field of view in radians)."""
    f = 1.0 / math.tan(fov_y / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def _gf_to_np(matrix) -> np.ndarray:
    """A Gf matrix (row vectors, v · M) as a numpy matrix for column vectors (M_np · v)."""
    return np.array([[matrix[i][j] for j in range(4)] for i in range(4)], dtype=np.float64).T


def _up_vector(up_axis: str) -> np.ndarray:
    return np.array([0.0, 0.0, 1.0]) if up_axis == "Z" else np.array([0.0, 1.0, 0.0])


# --- geometry -------------------------------------------------------------------------------


def uv_sphere(radius: float = 1.0, segments: int = 96, rings: int = 48, up_axis: str = "Y"):
    """Unindexed UV-sphere triangles: (positions, normals, tangents), each (3T, 3).

    Parameterised by azimuth φ ∈ [0, 2π) (u) around the up axis and polar angle
    θ ∈ [0, π] (v); the tangent is the unit dP/dφ, which is defined even at
    the poles (the analytic direction along the parallel), so the frame is
    consistent everywhere the normal is.
    """
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    theta = np.linspace(0.0, math.pi, rings + 1)
    th, ph = np.meshgrid(theta, phi, indexing="ij")  # (rings+1, segments+1)
    # Y-up: pole on +Y; the parallels run in the XZ plane.
    n = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], axis=-1)
    t = np.stack([np.cos(ph), np.zeros_like(ph), -np.sin(ph)], axis=-1)
    if up_axis == "Z":
        n = n[..., [2, 0, 1]]
        t = t[..., [2, 0, 1]]
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b, c, d = (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)
    quads = []
    for tri in ((a, b, c), (a, c, d)):
        quads.append(np.stack([np.stack(v, -1) for v in tri], axis=-2))  # (rings, seg, 3, 2)
    corners = np.concatenate([q.reshape(-1, 3, 2) for q in quads], axis=0).reshape(-1, 2)
    nn = n[corners[:, 0], corners[:, 1]]
    tt = t[corners[:, 0], corners[:, 1]]
    tri = corners.reshape(-1, 3, 2)
    # drop the degenerate triangles at the poles (two corners on the pole)
    pole = lambda k: (tri[:, k, 0] == 0) | (tri[:, k, 0] == rings)  # noqa: E731
    degenerate = (pole(0) & pole(1)) | (pole(1) & pole(2)) | (pole(0) & pole(2))
    keep = np.repeat(~degenerate, 3)
    return radius * nn[keep], nn[keep], tt[keep]


#: Storm's tessellation of a ``UsdGeom.Sphere`` (OpenUSD's implicit-surface scene index: GeomUtil's sphere mesh
#: with 10 radial and 10 axial segments, pole on the local Z axis, a Catmull–Clark cage Storm draws unrefined at
#: its default complexity).
STORM_SPHERE_RADIAL = 10
STORM_SPHERE_AXIAL = 10


def storm_sphere(radius: float = 1.0, radial: int = STORM_SPHERE_RADIAL, axial: int = STORM_SPHERE_AXIAL):
    """Unindexed triangles (positions, normals, tangents) of a ``UsdGeom.Sphere`` as Storm draws it: GeomUtil's
    sphere mesh (a pole at −Z, ``axial − 1`` rings of ``radial`` points at latitudes (k / axial − ½) π, the
    first point of each ring on +X, a pole at +Z; triangle fans at the poles, quads between the rings) with
    Hydra's smooth normals of that cage (:func:`_hd_smooth_normals`) and the tangent along the parallels."""
    phi = 2.0 * math.pi * np.arange(radial) / radial
    lat = (np.arange(1, axial) / axial - 0.5) * math.pi
    ring = np.stack([np.cos(lat)[:, None] * np.cos(phi)[None, :], np.cos(lat)[:, None] * np.sin(phi)[None, :],
                     np.repeat(np.sin(lat)[:, None], radial, axis=1)], axis=-1).reshape(-1, 3)
    points = radius * np.concatenate([[[0.0, 0.0, -1.0]], ring, [[0.0, 0.0, 1.0]]])
    top = len(points) - 1
    faces = [[0, 1 + (i + 1) % radial, 1 + i] for i in range(radial)]  # outward (right-handed) winding
    for k in range(axial - 2):
        a, b = 1 + k * radial, 1 + (k + 1) * radial
        faces += [[a + i, a + (i + 1) % radial, b + (i + 1) % radial, b + i] for i in range(radial)]
    faces += [[top, 1 + (axial - 2) * radial + i, 1 + (axial - 2) * radial + (i + 1) % radial] for i in range(radial)]
    counts = np.array([len(f) for f in faces])
    indices = np.array([v for f in faces for v in f])
    normals = _hd_smooth_normals(points, counts, indices)
    tris = np.array([(f[0], f[j], f[j + 1]) for f in faces for j in range(1, len(f) - 1)])
    tangent = np.stack([-points[:, 1], points[:, 0], np.zeros(len(points))], axis=-1)  # d/dφ, 0 at the poles
    return points[tris].reshape(-1, 3), normals[tris].reshape(-1, 3), tangent[tris].reshape(-1, 3)


def _value(attr, time, default):
    """An attribute's value at ``time``, or ``default`` where it has none (an attribute the prim lacks)."""
    value = attr.Get(time)
    return default if value is None else value


def _revolve(profile, segments: int = 96):
    """Unindexed triangles of profile strips turned about +Z: ``profile`` is a list of strips, each a list of
    (r, z, n_r, n_z) samples (position and outward normal in the (r, z) half-plane), walked with the solid on
    the left so the triangles face outward; the tangent is dP/dφ (along the parallels, as on the UV sphere)."""
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    c, s = np.cos(phi), np.sin(phi)
    out_p, out_n, out_t = [], [], []
    for strip in profile:
        prof = np.asarray(strip, dtype=np.float64)
        r, z, nr, nz = prof[:, 0:1], prof[:, 1:2], prof[:, 2:3], prof[:, 3:4]
        pts = np.stack([r * c, r * s, np.broadcast_to(z, r.shape[:1] + phi.shape)], axis=-1)  # (K, S+1, 3)
        nrm = np.stack([nr * c, nr * s, np.broadcast_to(nz, r.shape[:1] + phi.shape)], axis=-1)
        tan = np.broadcast_to(np.stack([-s, c, np.zeros_like(c)], axis=-1), pts.shape)
        k, j = np.meshgrid(np.arange(len(prof) - 1), np.arange(segments), indexing="ij")
        for tri in (((k, j), (k, j + 1), (k + 1, j + 1)), ((k, j), (k + 1, j + 1), (k + 1, j))):
            idx = [(a.ravel(), b.ravel()) for a, b in tri]
            corners_p = np.stack([pts[a, b] for a, b in idx], axis=1)  # (T, 3, 3)
            area = np.linalg.norm(np.cross(corners_p[:, 1] - corners_p[:, 0], corners_p[:, 2] - corners_p[:, 0]), axis=-1)
            keep = area > 1e-12
            out_p.append(corners_p[keep].reshape(-1, 3))
            out_n.append(np.stack([nrm[a, b] for a, b in idx], axis=1)[keep].reshape(-1, 3))
            out_t.append(np.stack([tan[a, b] for a, b in idx], axis=1)[keep].reshape(-1, 3))
    return np.concatenate(out_p), normalize(np.concatenate(out_n)), np.concatenate(out_t)


def _disk(radius: float, z: float, up: bool, rings: int = 8):
    """A profile strip: the flat cap of radius ``radius`` at height ``z``, facing +Z (``up``) or −Z."""
    rs = np.linspace(radius, 0.0, rings + 1) if up else np.linspace(0.0, radius, rings + 1)
    return [(r, z, 0.0, 1.0 if up else -1.0) for r in rs]


def _axis_to(points, normals, tangents, axis: str):
    """A shape built about +Z turned so that its axis is ``axis`` (a cyclic permutation: handedness kept)."""
    perm = {"Z": [0, 1, 2], "X": [2, 0, 1], "Y": [1, 2, 0]}[axis]
    return points[:, perm], normals[:, perm], tangents[:, perm]


def gprim_triangles(prim, time, segments: int = 96, rings: int = 48):
    """(positions, normals, tangents) in the prim's own space for a UsdGeom Cube, Cylinder, Cone, Capsule or
    Plane (the schema's attributes and defaults), or None for another type."""
    from pxr import UsdGeom

    get = lambda attr, default: _value(attr, time, default)  # noqa: E731

    if prim.IsA(UsdGeom.Cube):
        h = 0.5 * float(get(UsdGeom.Cube(prim).GetSizeAttr(), 2.0))
        p, n, t = [], [], []
        for axis in range(3):
            for sign in (1.0, -1.0):
                nrm = np.zeros(3)
                nrm[axis] = sign
                u = np.zeros(3)
                u[(axis + 1) % 3] = 1.0
                v = np.cross(nrm, u)
                quad = [h * (nrm + a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                for tri in ((0, 1, 2), (0, 2, 3)):
                    p += [quad[k] for k in tri]
                    n += [nrm] * 3
                    t += [u] * 3
        return np.array(p), np.array(n), np.array(t)
    if prim.IsA(UsdGeom.Plane):
        plane = UsdGeom.Plane(prim)
        w, l = 0.5 * float(get(plane.GetWidthAttr(), 2.0)), 0.5 * float(get(plane.GetLengthAttr(), 2.0))
        quad = np.array([(-w, -l, 0.0), (w, -l, 0.0), (w, l, 0.0), (-w, l, 0.0)])
        p = quad[[0, 1, 2, 0, 2, 3]]
        n, t = np.tile([0.0, 0.0, 1.0], (6, 1)), np.tile([1.0, 0.0, 0.0], (6, 1))
        return _axis_to(p, n, t, str(get(plane.GetAxisAttr(), "Z")))
    if prim.IsA(UsdGeom.Cylinder) or prim.IsA(UsdGeom.Cone) or prim.IsA(UsdGeom.Capsule):
        schema = (UsdGeom.Cylinder if prim.IsA(UsdGeom.Cylinder) else
                  UsdGeom.Cone if prim.IsA(UsdGeom.Cone) else UsdGeom.Capsule)(prim)
        capsule = prim.IsA(UsdGeom.Capsule)
        r = float(get(schema.GetRadiusAttr(), 0.5 if capsule else 1.0))
        half = 0.5 * float(get(schema.GetHeightAttr(), 1.0 if capsule else 2.0))
        zs = np.linspace(-half, half, max(2, rings // 4) + 1)
        if prim.IsA(UsdGeom.Cone):
            slope = math.hypot(2.0 * half, r)
            side = [(r * (1.0 - k), -half + 2.0 * half * k, 2.0 * half / slope, r / slope)
                    for k in np.linspace(0.0, 1.0, max(2, rings // 4) + 1)]
            profile = [_disk(r, -half, False), side]
        elif capsule:
            a = np.linspace(-0.5 * math.pi, 0.5 * math.pi, rings + 1)
            bottom = [(r * math.cos(x), -half + r * math.sin(x), math.cos(x), math.sin(x)) for x in a if x <= 0.0]
            top = [(r * math.cos(x), half + r * math.sin(x), math.cos(x), math.sin(x)) for x in a if x >= 0.0]
            profile = [bottom, [(r, z, 1.0, 0.0) for z in zs], top]
        else:
            profile = [_disk(r, -half, False), [(r, z, 1.0, 0.0) for z in zs], _disk(r, half, True)]
        return _axis_to(*_revolve(profile, segments), str(get(schema.GetAxisAttr(), "Z")))
    return None


def _transform(points, normals, tangents, matrix: np.ndarray):
    """Apply a 4×4 column-vector transform: points affinely, tangents linearly, normals by the inverse transpose."""
    m3 = matrix[:3, :3]
    p = points @ m3.T + matrix[:3, 3]
    t = tangents @ m3.T
    n = normals @ np.linalg.inv(m3)  # (M^-T n)^T = n^T M^-1
    return p, normalize(n), normalize(t)


def _hd_smooth_normals(points: np.ndarray, counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Vertex normals as Hydra computes them for a mesh without usable normals (``Hd_SmoothNormals``): at every
    corner of every face the cross product of its two edges, (next − curr) × (prev − curr), summed per vertex."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    k = np.repeat(counts, counts)  # each corner's face size
    j = np.arange(len(indices)) - np.repeat(starts, counts)  # the corner's place in its face
    base = np.repeat(starts, counts)
    nxt = indices[base + (j + 1) % k]
    prv = indices[base + (j - 1) % k]
    cur = indices
    cross = np.cross(points[nxt] - points[cur], points[prv] - points[cur])
    out = np.zeros_like(points)
    np.add.at(out, cur, cross)
    return normalize(out)


def _flat_normals(points: np.ndarray, tris_p: np.ndarray) -> np.ndarray:
    """(T, 3, 3) per-corner normals of each triangle's own plane: a polygonal mesh without normals, as Storm draws it."""
    p0, p1, p2 = points[tris_p[:, 0]], points[tris_p[:, 1]], points[tris_p[:, 2]]
    n = normalize(np.cross(p1 - p0, p2 - p0))
    return np.repeat(n[:, None, :], 3, axis=1)


#: Subdivision schemes Storm refines (and shades with its own smooth normals, whatever normals are authored).
SUBDIVIDED_SCHEMES = ("catmullClark", "loop")


def _smooth_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of an indexed triangle list."""
    p0, p1, p2 = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    fn = np.cross(p1 - p0, p2 - p0)
    out = np.zeros_like(points)
    for k in range(3):
        np.add.at(out, tris[:, k], fn)
    return normalize(out)


def _tangents_from_uv(points: np.ndarray, uv: np.ndarray, tris_p: np.ndarray, tris_uv: np.ndarray) -> np.ndarray:
    """dP/du per triangle from texture coordinates, accumulated per corner index of ``tris_uv``; zero where undefined."""
    p0, p1, p2 = (points[tris_p[:, k]] for k in range(3))
    u0, u1, u2 = (uv[tris_uv[:, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    d1, d2 = u1 - u0, u2 - u0
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-20
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    t = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv[:, None]
    out = np.zeros((len(uv), 3))
    for k in range(3):
        np.add.at(out, tris_uv[:, k], t)
    return out


def _primvar(prim, name):
    """(values, indices or None, interpolation) of a primvar, or None."""
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
    if not pv or not pv.HasValue():
        return None
    values = pv.Get()
    if values is None:
        return None
    idx = pv.GetIndices() if pv.IsIndexed() else None
    return np.asarray(values, dtype=np.float64), (np.asarray(idx) if idx is not None else None), str(pv.GetInterpolation())


def _per_corner(values, indices, interpolation, face_counts, face_indices, what: str, prim) -> np.ndarray:
    """Expand a primvar to one value per face-vertex (the polygon corners in order)."""
    if indices is not None:
        values = values[indices]
    nfv = len(face_indices)
    if interpolation in ("vertex", "varying"):
        return values[face_indices]
    if interpolation == "faceVarying":
        if len(values) != nfv:
            raise InputError(f"{prim.GetPath()}: {what} has {len(values)} faceVarying values, expected {nfv}")
        return values
    if interpolation == "uniform":
        return np.repeat(values, face_counts, axis=0)
    if interpolation == "constant":
        return np.repeat(values[:1], nfv, axis=0)
    raise InputError(f"{prim.GetPath()}: {what} has unsupported interpolation {interpolation!r}")


def _mesh_triangles(prim, time):
    """(positions, normals, tangents) per triangle corner of a UsdGeom.Mesh, in its local space, (T,) the face
    of each triangle (its GeomSubsets name faces) and ``primvars:st`` per corner (None where it has none)."""
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    points = np.asarray(mesh.GetPointsAttr().Get(time) or [], dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(time) or [], dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(time) or [], dtype=np.int64)
    if len(points) == 0 or len(counts) == 0:
        return None
    if counts.sum() != len(indices) or (len(indices) and (indices.min() < 0 or indices.max() >= len(points))):
        raise InputError(f"{prim.GetPath()}: inconsistent faceVertexCounts / faceVertexIndices")
    # fan triangulation: for a face with corners c0..c{k-1}: (c0, c_j, c_{j+1})
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fan, faces = [], []
    for f, (s, k) in enumerate(zip(starts, counts)):
        for j in range(1, k - 1):
            fan.append((s, s + j, s + j + 1))
            faces.append(f)
    if not fan:
        return None
    corners = np.asarray(fan, dtype=np.int64)  # (T, 3) face-vertex indices
    if mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded:
        corners = corners[:, ::-1]
    tris_p = indices[corners]

    # Normals as Storm shades them: a subdivision surface (the default scheme, catmullClark, or loop) with
    # Hydra's smooth normals of its cage, authored normals ignored (as UsdGeomMesh says they are); a polygonal
    # one (none, bilinear) with its authored normals, else flat
    normals = None
    subdivided = str(mesh.GetSubdivisionSchemeAttr().Get(time) or "catmullClark") in SUBDIVIDED_SCHEMES
    pv = _primvar(prim, "normals")
    if subdivided:
        hd = _hd_smooth_normals(points, counts, indices)
        if mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded:
            hd = -hd
        normals = hd[tris_p]
    elif pv is not None:
        normals = _per_corner(*pv, counts, indices, "primvars:normals", prim)[corners]
    else:
        raw = mesh.GetNormalsAttr().Get(time)
        if raw is not None and len(raw):
            interp = str(mesh.GetNormalsInterpolation())
            normals = _per_corner(np.asarray(raw, dtype=np.float64), None, interp, counts, indices, "normals", prim)[corners]
    if normals is None:
        normals = _flat_normals(points, tris_p)
    normals = normalize(normals.reshape(-1, 3))

    tangents = None
    st = _primvar(prim, "st")
    uv = None
    if st is not None and st[0].ndim == 2 and st[0].shape[1] >= 2:
        uv = _per_corner(st[0][:, :2], *st[1:], counts, indices, "primvars:st", prim)[corners].reshape(-1, 2)
    tv = _primvar(prim, "tangents")
    if tv is not None:
        tangents = _per_corner(*tv, counts, indices, "primvars:tangents", prim)[corners][..., :3]
    elif uv is not None and st is not None:  # st read, and of two or more components
        values, idx, interp = st
        if idx is not None:
            values = values[idx]
        if interp in ("vertex", "varying"):
            tan = _tangents_from_uv(points, values[:, :2], tris_p, tris_p)
            tangents = tan[tris_p]
        elif interp == "faceVarying":
            tan = _tangents_from_uv(points, values[:, :2], tris_p, corners)
            tangents = tan[corners]
    tangents = np.zeros_like(normals) if tangents is None else tangents.reshape(-1, 3)
    return points[tris_p].reshape(-1, 3), normals, tangents, np.asarray(faces, dtype=np.int64), uv


def _complete_tangents(normals: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Gram-Schmidt the tangents against the normals; where that leaves nothing, the stable basis of the normal."""
    t = tangents - np.einsum("ij,ij->i", tangents, normals)[:, None] * normals
    length = np.linalg.norm(t, axis=1)
    bad = length < 1e-8
    if bad.any():
        t[bad] = frame_from_normal(normals[bad])[0]
    return normalize(t)


# --- lights ---------------------------------------------------------------------------------


def default_lights(radius: float = 1.0, up_axis: str = "Y") -> list[Light]:
    """The default rig: key, fill and rim point lights around an object of ``radius`` at the origin, camera on +Z.

    Key light up-right-front (bright), fill left-front (dim), rim behind-above
    (grazing highlights): a 2:1 key/fill ratio at the object, and all three
    produce highlights the camera sees for a glossy material.
    """
    r = float(radius)
    rig = [
        ("key", (3.0, 3.0, 4.0), 34.0),
        ("fill", (-4.0, 1.0, 3.0), 13.0),
        ("rim", (0.5, 4.0, -3.0), 12.0),
    ]
    out = []
    for name, pos, power in rig:
        p = np.array(pos) * r
        if up_axis == "Z":
            p = p[[2, 0, 1]]
        out.append(Light(intensity=(power * r * r,) * 3, position=tuple(float(x) for x in p), name=name))
    return out


def distant_rig(radius: float = 1.0, up_axis: str = "Y") -> list[Light]:
    """The default rig (:func:`default_lights`) as distant lights: each from its light's direction, with the
    irradiance that light gives at the object's centre (I / d²). A rig every renderer lights alike whatever its
    point-light falloff (Storm's MaterialX path attenuates point lights as I / (d + 1)², MaterialX's own
    point light, where USD's is I / d²)."""
    out = []
    for light in default_lights(radius, up_axis):
        p = np.asarray(light.position, dtype=np.float64)
        d2 = float(p @ p)
        out.append(Light(intensity=tuple(float(i) / d2 for i in light.intensity),
                         direction=tuple(float(x) for x in -p / math.sqrt(d2)), name=light.name))
    return out


def parse_lights(text: str, radius: float = 1.0, up_axis: str = "Y") -> list[Light] | None:
    """Lights from a command-line value; ``None`` means "use the stage's (or the default rig)".

    ``"default"`` is the default rig, ``"distant"`` the same rig as distant lights (:func:`distant_rig`),
    ``"stage"`` the stage's lights. Otherwise
    ``;``-separated lights ``x,y,z,I`` (point light, grey intensity),
    ``x,y,z,r,g,b`` (point light, RGB) or ``distant:dx,dy,dz,E`` /
    ``distant:dx,dy,dz,r,g,b`` (direction from the light into the scene).
    """
    text = (text or "").strip()
    if text in ("", "stage"):
        return None
    if text == "default":
        return default_lights(radius, up_axis)
    if text == "distant":
        return distant_rig(radius, up_axis)
    out = []
    for k, item in enumerate(p for p in text.split(";") if p.strip()):
        item = item.strip()
        distant = item.startswith("distant:")
        body = item.split(":", 1)[1] if distant else item
        try:
            values = [float(v) for v in body.split(",")]
        except ValueError:
            raise InputError(f"--lights {item!r}: expected numbers, e.g. 3,3,4,30 or distant:0,-1,0,2") from None
        if len(values) not in (4, 6) or not all(math.isfinite(v) for v in values):
            raise InputError(f"--lights {item!r}: expected x,y,z,I or x,y,z,r,g,b (finite numbers)")
        xyz = tuple(values[:3])
        rgb = tuple(values[3:]) * 3 if len(values) == 4 else tuple(values[3:])
        if any(v < 0 for v in rgb):
            raise InputError(f"--lights {item!r}: intensity must be >= 0")
        if distant:
            d = np.asarray(xyz)
            if np.linalg.norm(d) == 0:
                raise InputError(f"--lights {item!r}: a distant light needs a non-zero direction")
            out.append(Light(intensity=rgb, direction=tuple(float(x) for x in d / np.linalg.norm(d)), name=f"light{k}"))
        else:
            out.append(Light(intensity=rgb, position=xyz, name=f"light{k}"))
    if not out:
        raise InputError(f"--lights {text!r}: no light given")
    return out


def _emitting_measure(prim, time) -> float:
    """What a light's radiance is multiplied by without ``normalize`` (module docstring): its broadside area,
    or for a distant light the solid angle of its disc (default radius 0.5, angle 0.53°, as UsdLux has them)."""
    from pxr import UsdLux

    get = lambda attr, default: float(_value(attr, time, default))  # noqa: E731

    if prim.IsA(UsdLux.DistantLight):
        half = math.radians(get(UsdLux.DistantLight(prim).GetAngleAttr(), 0.53)) / 2.0
        return 2.0 * math.pi * (1.0 - math.cos(half))
    if prim.IsA(UsdLux.SphereLight):
        return math.pi * get(UsdLux.SphereLight(prim).GetRadiusAttr(), 0.5) ** 2
    if prim.IsA(UsdLux.DiskLight):
        return math.pi * get(UsdLux.DiskLight(prim).GetRadiusAttr(), 0.5) ** 2
    if prim.IsA(UsdLux.RectLight):
        rect = UsdLux.RectLight(prim)
        return get(rect.GetWidthAttr(), 1.0) * get(rect.GetHeightAttr(), 1.0)
    if prim.IsA(UsdLux.CylinderLight):
        cyl = UsdLux.CylinderLight(prim)
        return 2.0 * get(cyl.GetRadiusAttr(), 0.5) * get(cyl.GetLengthAttr(), 1.0)
    return 1.0


def _stage_dome(prim, xcache, time, notes) -> DomeLight:
    """A UsdLux.DomeLight prim as Storm lights with it (:class:`DomeLight`)."""
    from pxr import UsdLux

    from ..dome import Environment

    api = UsdLux.LightAPI(prim)
    intensity = float(_value(api.GetIntensityAttr(), time, 1.0))
    exposure = float(_value(api.GetExposureAttr(), time, 0.0))
    color = api.GetColorAttr().Get(time)
    color = np.array(color if color is not None else (1.0, 1.0, 1.0), dtype=np.float64)
    rgb = tuple(float(x) for x in intensity * 2.0**exposure * color)
    m = _gf_to_np(xcache.GetLocalToWorldTransform(prim))
    rot = m[:3, :3] / np.maximum(np.linalg.norm(m[:3, :3], axis=0), 1e-300)
    to_dome = np.linalg.inv(rot)
    asset = UsdLux.DomeLight(prim).GetTextureFileAttr().Get(time)
    path = (asset.resolvedPath or "") if asset is not None else ""
    if asset is not None and asset.path and not path:
        raise InputError(f"{prim.GetPath()}: inputs:texture:file {asset.path!r} does not resolve to a file")
    if path:
        env = Environment.read(path)
    else:
        env = Environment.constant()
        notes.append(f"{prim.GetPath()}: no texture file; lit as a constant dome")
    return DomeLight(rgb, env, to_dome, texture=path or None, name=str(prim.GetPath()))


def _stage_lights(stage, xcache, time, notes=None) -> tuple[list[Light], DomeLight | None]:
    """The stage's point and distant lights, and its DomeLight (the first; a second is named in ``notes``)."""
    from pxr import UsdLux

    out = []
    dome = None
    notes = notes if notes is not None else []
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        api = UsdLux.LightAPI(prim)
        intensity = float(api.GetIntensityAttr().Get(time) or 0.0)
        exposure = float(api.GetExposureAttr().Get(time) or 0.0)
        color = api.GetColorAttr().Get(time)
        color = np.array(color if color is not None else (1.0, 1.0, 1.0), dtype=np.float64)
        normalized = bool(api.GetNormalizeAttr().Get(time))
        rgb = tuple(float(x) for x in intensity * 2.0**exposure * color
                    * (1.0 if normalized else _emitting_measure(prim, time)))
        m = _gf_to_np(xcache.GetLocalToWorldTransform(prim))
        if prim.IsA(UsdLux.DistantLight):
            d = normalize(m[:3, :3] @ np.array([0.0, 0.0, -1.0]))
            out.append(Light(intensity=rgb, direction=tuple(float(x) for x in d), name=str(prim.GetPath())))
        elif prim.IsA(UsdLux.DomeLight):
            if dome is None:
                dome = _stage_dome(prim, xcache, time, notes)
            else:
                notes.append(f"{prim.GetPath()}: a second DomeLight is not drawn ({dome.name} is)")
        else:
            out.append(Light(intensity=rgb, position=tuple(float(x) for x in m[:3, 3]), name=str(prim.GetPath())))
    return out, dome


# --- camera ---------------------------------------------------------------------------------


def _framing_camera(meshes, up_axis: str, fov_deg: float = 30.0) -> Camera:
    """Camera on the +Z (Y-up) or −Y (Z-up) side of the geometry's bounding sphere, filling about 80% of the view."""
    pts = np.concatenate([m.positions for m in meshes])
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = float(np.linalg.norm(pts - centre, axis=1).max()) or 1.0
    fov = math.radians(fov_deg)
    dist = radius / math.sin(fov / 2.0) / 0.9
    up = _up_vector(up_axis)
    back = np.array([0.0, -1.0, 0.0]) if up_axis == "Z" else np.array([0.0, 0.0, 1.0])
    eye = centre + dist * back
    view = look_at(eye, centre, up)
    proj = perspective(fov, 1.0, max(dist - 2.0 * radius, 1e-3 * dist), dist + 2.0 * radius)
    return Camera(view, proj, eye, name="framing")


def _stage_camera(stage, time) -> Camera | None:
    from pxr import UsdGeom

    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            cam = UsdGeom.Camera(prim).GetCamera(time)
            frustum = cam.frustum
            size = frustum.GetWindow().GetSize()
            aspect = float(size[0] / size[1]) if size[0] > 0 and size[1] > 0 else 1.0
            view = _gf_to_np(frustum.ComputeViewMatrix())
            proj = _gf_to_np(frustum.ComputeProjectionMatrix())
            eye = np.array(frustum.position, dtype=np.float64)
            return Camera(view, proj, eye, name=str(prim.GetPath()), aspect=aspect)
    return None


# --- loading --------------------------------------------------------------------------------


def _open(path: Path):
    from ..usd.material import open_stage

    return open_stage(path)


def _resolve_layer(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.suffix in (".usda", ".usdc", ".usd", ".usdz"))
        if len(found) != 1:
            raise InputError(f"{path}: expected one USD layer in the folder, found {[p.name for p in found]}")
        path = found[0]
    return path


def default_scene(stage, layer: Path, material: str, lights=None, segments: int = 96, rings: int = 48,
                  dome=None) -> Scene:
    """A unit UV sphere bound to ``material``, a framing camera and the default rig (or ``lights``; with only a
    ``dome``, no other light)."""
    from pxr import UsdGeom

    up = str(UsdGeom.GetStageUpAxis(stage)) if stage is not None else "Y"
    p, n, t = uv_sphere(1.0, segments, rings, up_axis=up)
    mesh = DrawMesh("sphere", p, n, _complete_tangents(n, t), material)
    camera = _framing_camera([mesh], up)
    if lights is None:
        lights = [] if dome is not None else default_lights(1.0, up)
    return Scene([mesh], lights, camera, layer, stage, default=True, dome=dome)


def _drawn(prim, time) -> bool:
    """A visible gprim of default or render purpose (what Storm draws by default)."""
    from pxr import UsdGeom

    if not prim.IsA(UsdGeom.Gprim):
        return False
    img = UsdGeom.Imageable(prim)
    if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
        return False
    return img.ComputePurpose() not in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)


def _draw_gprim(prim, matrix: np.ndarray, time, up: str, segments: int, rings: int, notes: list) -> list:
    """The :class:`DrawMesh` es of one gprim under the world ``matrix`` (:func:`_gprim_pieces`, placed once)."""
    return _place(_gprim_pieces(prim, time, up, segments, rings, notes), matrix, str(prim.GetPath()),
                  _double_sided(prim, time))


def _double_sided(prim, time) -> bool:
    from pxr import UsdGeom

    return bool(UsdGeom.Gprim(prim).GetDoubleSidedAttr().Get(time))


def _gprim_pieces(prim, time, up: str, segments: int, rings: int, notes: list) -> list:
    """One gprim in its local space, tessellated and bound once: (name suffix, positions, normals, tangents,
    material, st or None) per material it shows (a Mesh's materialBind GeomSubsets each bring their own; the faces in none
    keep the prim's). A PointInstancer places the same pieces under every instance's transform."""
    from pxr import UsdGeom, UsdShade

    faces = uv = None
    if prim.IsA(UsdGeom.Mesh):
        tri = _mesh_triangles(prim, time)
        if tri is None:
            return []
        p, n, t, faces, uv = tri
        scheme = str(UsdGeom.Mesh(prim).GetSubdivisionSchemeAttr().Get(time) or "catmullClark")
        if scheme in SUBDIVIDED_SCHEMES:
            _note_once(notes, "subdivision", f"{prim.GetPath()}: a {scheme} subdivision surface is drawn as its "
                       "cage with Hydra's smooth normals, as Storm draws it at its default complexity (usdview's "
                       "low; authored normals are ignored, as Storm ignores them); Storm refines it at higher "
                       "complexity, where silhouettes differ")
    elif prim.IsA(UsdGeom.Sphere):
        radius = float(UsdGeom.Sphere(prim).GetRadiusAttr().Get(time) or 1.0)
        p, n, t = storm_sphere(radius)
    else:
        shape = gprim_triangles(prim, time, segments, rings)
        if shape is None:
            notes.append(f"{prim.GetPath()}: {prim.GetTypeName()} is not drawn (Mesh, Sphere, Cube, Cylinder, "
                         "Cone, Capsule and Plane are)")
            return []
        p, n, t = shape
    binding = UsdShade.MaterialBindingAPI(prim)
    mat, _ = binding.ComputeBoundMaterial(UsdShade.Tokens.preview)  # what Storm binds: preview, else all-purpose
    full, _ = binding.ComputeBoundMaterial(UsdShade.Tokens.full)
    if full and (not mat or full.GetPath() != mat.GetPath()):
        notes.append(f"{prim.GetPath()}: bound for purpose full to {full.GetPath()}, drawn (as Storm draws it) in "
                     f"{mat.GetPath() if mat else 'no material'}; verify a render of the full binding with the "
                     "renderer that reads it")
    material = str(mat.GetPath()) if mat else None
    pieces = []
    rest = np.ones(len(p) // 3, dtype=bool)
    if faces is not None:
        for subset in binding.GetMaterialBindSubsets():
            sub_mat, _ = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(UsdShade.Tokens.preview)
            indices = np.asarray(subset.GetIndicesAttr().Get(time) or [], dtype=np.int64)
            tris = np.isin(faces, indices) & rest
            if not tris.any():
                continue
            rest &= ~tris
            corners = np.repeat(tris, 3)
            pieces.append((f"/{subset.GetPrim().GetName()}", p[corners], n[corners], t[corners],
                           str(sub_mat.GetPath()) if sub_mat else material, uv[corners] if uv is not None else None))
    if rest.any():
        corners = np.repeat(rest, 3)
        pieces.append(("", p[corners], n[corners], t[corners], material, uv[corners] if uv is not None else None))
    return pieces


def _place(pieces: list, matrix: np.ndarray, name: str, double_sided: bool = False) -> list:
    """:class:`DrawMesh` es of :func:`_gprim_pieces` under the world ``matrix``, named ``name`` + their suffix (a
    mirroring ``matrix`` reverses each triangle, so that its front stays the gprim's front)."""
    out = []
    mirrored = float(np.linalg.det(np.asarray(matrix, dtype=np.float64)[:3, :3])) < 0.0
    for suffix, p, n, t, material, uv in pieces:
        wp, wn, wt = _transform(p, n, t, matrix)
        if mirrored:
            order = np.arange(len(wp)).reshape(-1, 3)[:, [0, 2, 1]].reshape(-1)
            wp, wn, wt = wp[order], wn[order], wt[order]
            uv = uv[order] if uv is not None else None
        out.append(DrawMesh(name + suffix, wp, wn, _complete_tangents(wn, wt), material, double_sided, uv))
    return out


def _note_once(notes: list, key: str, text: str) -> None:
    if not any(n.startswith(f"[{key}]") for n in notes):
        notes.append(f"[{key}] {text}")


def _draw_instances(instancer, xcache, time, up: str, segments: int, rings: int, notes: list) -> list:
    """Every instance of a PointInstancer: each prototype's gprims under the instance's transform (Hydra's
    order: the gprim's transform relative to the instancer, then the instance's, then the instancer's)."""
    from pxr import Usd, UsdGeom

    pi = UsdGeom.PointInstancer(instancer)
    prototypes = pi.GetPrototypesRel().GetTargets()
    xforms = pi.ComputeInstanceTransformsAtTime(time, time)
    indices = np.asarray(pi.GetProtoIndicesAttr().Get(time) or [], dtype=np.int64)
    if len(xforms) != len(indices):
        notes.append(f"{instancer.GetPath()}: the instance transforms could not be computed; not drawn")
        return []
    world = _gf_to_np(xcache.GetLocalToWorldTransform(instancer))
    inverse = np.linalg.inv(world)
    stage = instancer.GetStage()
    out = []
    for k, path in enumerate(prototypes):
        root = stage.GetPrimAtPath(path)
        if not root:
            notes.append(f"{instancer.GetPath()}: prototype {path} does not exist")
            continue
        which = np.flatnonzero(indices == k)
        for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies()):
            if not _drawn(prim, time):
                continue
            relative = inverse @ _gf_to_np(xcache.GetLocalToWorldTransform(prim))
            pieces = _gprim_pieces(prim, time, up, segments, rings, notes)  # once, whatever the instance count
            for i in which:
                out += _place(pieces, world @ _gf_to_np(xforms[int(i)]) @ relative,
                              f"{instancer.GetPath()}[{int(i)}]{prim.GetPath()}", _double_sided(prim, time))
    return out


def load_scene(path: str | Path, lights=None, time=None, segments: int = 96, rings: int = 48, dome=None) -> Scene:
    """Open a layer (or an asset folder) and flatten it into a :class:`Scene`.

    ``lights`` (a list of :class:`Light`) replaces the stage's point and distant
    lights; ``dome`` (a :class:`DomeLight`) replaces the stage's DomeLight and,
    without ``lights``, lights the scene alone. A stage without lights gets
    :func:`default_lights` sized to its geometry.
    """
    import usdbrdf.usd  # noqa: F401  (registers the schema before the stage is opened)
    from pxr import Usd, UsdGeom, UsdShade

    from ..usd import find_factored_materials

    layer = _resolve_layer(path)
    stage = _open(layer)
    time = Usd.TimeCode.Default() if time is None else time
    up = str(UsdGeom.GetStageUpAxis(stage))
    xcache = UsdGeom.XformCache(time)
    meshes, notes = [], []
    instancers = []
    walk = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))  # instanceable prims: their proxies
    for prim in walk:
        if prim.IsA(UsdGeom.PointInstancer):
            instancers.append(prim)  # its prototypes are drawn per instance below, not where they are defined
            walk.PruneChildren()
            continue
        if _drawn(prim, time):
            meshes += _draw_gprim(prim, _gf_to_np(xcache.GetLocalToWorldTransform(prim)), time, up, segments,
                                  rings, notes)
    for prim in instancers:
        if UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible:
            meshes += _draw_instances(prim, xcache, time, up, segments, rings, notes)
    if not meshes:
        factored = find_factored_materials(stage)
        if not factored:
            kept = [p for p in stage.Traverse() if p.GetAttribute("usdbrdf:fallbackOnly").Get()]
            if kept:
                reason = kept[0].GetAttribute("usdbrdf:fallbackReason").Get() or "its factorization was refused"
                raise InputError(f"{layer}: {kept[0].GetPath()} keeps its fallbacks only ({reason}); there is no "
                                 "factored material to verify")
            raise InputError(f"{layer}: no geometry and no factored material to verify")
        if len(factored) > 1:
            notes.append(f"no geometry: the default sphere shows {factored[0].GetPath()} only")
        scene = default_scene(stage, layer, str(factored[0].GetPath()), lights, segments, rings, dome=dome)
        scene.notes = notes
        return scene
    camera = _stage_camera(stage, time) or _framing_camera(meshes, up)
    if dome is not None:
        lights = lights if lights is not None else []
    elif lights is None:
        lights, dome = _stage_lights(stage, xcache, time, notes)
        if not lights and dome is None:
            pts = np.concatenate([m.positions for m in meshes])
            centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            radius = float(np.linalg.norm(pts - centre, axis=1).max()) or 1.0
            lights = [
                Light(l.intensity, tuple(float(x) for x in centre + np.asarray(l.position)), name=l.name)
                for l in default_lights(radius, up)
            ]
            notes.append("the stage has no lights: the default rig is used")
    return Scene(meshes, lights, camera, layer, stage, default=False, notes=notes, dome=dome)
