"""The moderngl verifier: render a material asset or a scene headlessly and measure it against the measurement.

* :func:`verify` (:mod:`~usdbrdf.verify.run`) — the whole check (G-buffer, real-time, fallback and
  tabulated passes; CPU reference from the G-buffer; FLIP, PSNR, GPU-vs-CPU
  agreement, timings; images and report.json);
* :mod:`~usdbrdf.verify.scene` — stage → meshes, lights, camera, bindings;
* :mod:`~usdbrdf.verify.gl` — context and GLSL programs;
* :mod:`~usdbrdf.verify.passes` — the shading passes as a registry;
* :mod:`~usdbrdf.verify.render` — the GPU passes drawn and timed;
* :mod:`~usdbrdf.verify.reference` — CPU evaluation per pixel;
* :mod:`~usdbrdf.verify.compare` — FLIP, PSNR, relative difference;
* :mod:`~usdbrdf.verify.report` — images, contact sheet, report.json.
"""

from __future__ import annotations

from .run import verify
from .scene import Camera, DrawMesh, Light, Scene, default_lights, load_scene, parse_lights

__all__ = ["verify", "load_scene", "parse_lights", "default_lights", "Light", "Camera", "DrawMesh", "Scene"]
