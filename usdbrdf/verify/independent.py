"""An independent judge of the verifier's dome reference: Mitsuba 3 rendering the measurement file itself.

Mitsuba 3 (``pip install mitsuba``; not a dependency of the package) reads an RGL ``.bsdf`` with its own
``measured`` BSDF and a lat-long EXR with its ``envmap`` emitter. :func:`render_mitsuba` draws the verifier's
very triangles (:func:`write_obj`: its UV sphere with its per-corner normals) through a camera built from the
verifier's, with the ``direct`` integrator (emitter and BSDF sampling, MIS) and the emitters hidden, so that its
image and :func:`usdbrdf.verify.dome_reference.shade_dome` of the same file under the same sky can be compared
pixel for pixel. Mitsuba's envmap and Storm's DomeLight read a lat-long image alike (+Y the pole, the image
centre towards +Z; checked by the sun's highlight), so no rotation is applied. Used by
``benchmarks/bench_mitsuba_dome.py`` and the test suite.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["write_obj", "render_mitsuba"]


def write_obj(mesh, path: Path) -> Path:
    """The verifier's unindexed triangles (``mesh.positions``, ``mesh.normals``) with per-corner normals as an OBJ."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.positions]
    lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.normals]
    lines += [f"f {3 * k + 1}//{3 * k + 1} {3 * k + 2}//{3 * k + 2} {3 * k + 3}//{3 * k + 3}"
              for k in range(len(mesh.positions) // 3)]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Path(path)


def render_mitsuba(bsdf_file: Path, obj: Path, camera, size: int, spp: int, environment: Path,
                   seed: int = 0) -> np.ndarray:
    """(size, size, 3) linear radiance of ``obj`` with Mitsuba's ``measured`` BSDF of ``bsdf_file`` under the
    ``environment`` lat-long EXR, seen by the verifier's ``camera`` (square image, box filter)."""
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    eye = [float(x) for x in camera.eye]
    fov = math.degrees(2.0 * math.atan(1.0 / float(np.asarray(camera.projection)[1, 1])))
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct", "hide_emitters": True},
        "sensor": {"type": "perspective", "fov": fov, "fov_axis": "y",
                   "to_world": mi.ScalarTransform4f().look_at(origin=eye, target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "stratified", "sample_count": spp}},
        "ball": {"type": "obj", "filename": str(obj), "face_normals": False,
                 "bsdf": {"type": "measured", "filename": str(bsdf_file)}},
        "env": {"type": "envmap", "filename": str(environment)},
    })
    return np.asarray(mi.render(scene, seed=mi.UInt32(seed)), dtype=np.float64)[..., :3]
