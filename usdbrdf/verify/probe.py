"""A small render of the verifier's default scene on the CPU, without OpenGL: the probe that judges fits.

The verifier's judge is HDR-FLIP of a render against the measurement's
reference render (:mod:`usdbrdf.verify.run`). Ranked by a BRDF-space
number, fits that render alike can swap places, so ``convert --layout auto``
and the refinement's acceptance ask this probe instead: the default look-dev
scene of :func:`usdbrdf.verify.scene.default_scene` — a unit sphere (Y up),
the framing camera (30° field of view, the sphere filling 90 % of it) and the
default key/fill/rim rig (:func:`usdbrdf.verify.scene.default_lights`) —
ray-traced analytically at :data:`PROBE_SIZE`² pixels (no mesh, no GPU), the
measurement shaded once, each candidate shaded with
:func:`usdbrdf.verify.reference.shade` and compared with
:func:`usdbrdf.verify.compare.flip`. The tangent is the UV sphere's dP/dφ,
as in the mesh.

It ranks like the verifier's FLIP at 256² (the same view and lights, fewer
pixels); it is not the verifier's number, which ``usdbrdf verify`` reports.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from . import compare
from .reference import shade
from .render import GBuffer
from .scene import default_lights

__all__ = ["Probe", "PROBE_SIZE", "PROBE_EXPOSURES", "probe_judge", "sphere_gbuffer"]

#: Pixels per side of the probe render.
PROBE_SIZE = 128
#: Exposures of the probe's HDR-FLIP (:func:`usdbrdf.verify.compare.flip`), fewer than FLIP's own one per stop:
#: they rank fits alike at less than half the time (docs/tuning.md).
PROBE_EXPOSURES = 8


def _default_camera():
    """The camera :func:`usdbrdf.verify.scene.default_scene` frames the unit sphere with (Y up)."""
    from .scene import DrawMesh, _framing_camera, uv_sphere

    p, n, t = uv_sphere(1.0)
    return _framing_camera([DrawMesh("sphere", p, n, t, None)], "Y")


def sphere_gbuffer(size: int = PROBE_SIZE) -> tuple[GBuffer, np.ndarray]:
    """(G-buffer, eye) of the unit sphere seen by the default framing camera, ray-traced at ``size``²."""
    camera = _default_camera()
    eye = np.asarray(camera.eye, dtype=np.float64)
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(c, -c, indexing="xy")  # NDC at pixel centres; row 0 = top of the image
    far = np.stack([x, y, np.ones_like(x), np.ones_like(x)], axis=-1) @ np.linalg.inv(camera.view_projection).T
    d = far[..., :3] / far[..., 3:] - eye
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = np.einsum("ijk,k->ij", d, eye)  # ray eye + s d against |p| = 1
    disc = b * b - (eye @ eye - 1.0)
    hit = disc > 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    p = eye + s[..., None] * d
    n = np.where(hit[..., None], p, 0.0)
    phi = np.arctan2(n[..., 0], n[..., 2])  # the UV sphere's azimuth; its tangent dP/dφ as uv_sphere has it
    t = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], axis=-1)
    material = np.where(hit, 0, -1)
    return GBuffer(np.where(hit[..., None], p, 0.0), n, np.where(hit[..., None], t, 0.0), material), eye


class Probe:
    """The reference render of one measurement, and :meth:`flip` of any other evaluation against it."""

    def __init__(self, evaluate: Callable, size: int = PROBE_SIZE):
        self.gbuf, self.eye = sphere_gbuffer(size)
        self.mask = self.gbuf.covered
        self.lights = default_lights(1.0, "Y")
        self.reference = self.render(evaluate)

    def render(self, evaluate: Callable) -> np.ndarray:
        """(size, size, 3) linear radiance of ``evaluate`` (local (wi, wo) → (N, C) values) in the probe scene."""
        img = np.zeros(self.mask.shape + (3,))
        img[self.mask] = shade(evaluate, self.gbuf, self.mask, self.lights, self.eye)
        return img

    def flip(self, evaluate: Callable) -> float:
        """Mean HDR-FLIP over the sphere of ``evaluate``'s render against the reference."""
        return compare.flip(self.reference, self.render(evaluate), self.mask, exposures=PROBE_EXPOSURES)[1]


def probe_judge(brdf, size: int = PROBE_SIZE) -> Callable:
    """A ``judge`` for :func:`usdbrdf.factor.lobes.fit_material` and ``auto_material``: the probe FLIP of a
    factorization against ``brdf`` (given an IDW evaluator if it has none, as the verifier does)."""
    from ..interpolate import with_interpolator

    probe = Probe(with_interpolator(brdf).evaluate, size)

    def judge(fact) -> float:
        return probe.flip(fact.evaluate)

    judge.name = f"HDR-FLIP of a {size}² probe render of the default scene (usdbrdf.verify.probe)"
    return judge
