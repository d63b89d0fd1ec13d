"""The asset in Hydra Storm (scripts/storm_render.py in .venv-storm): the factored node compiles and shades
exactly like Storm's own Lambert, and a stock Storm needs no plugin for it.

Skipped where the Storm environment is missing (``bash scripts/setup.sh --storm`` creates it).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

import usdbrdf.usd as uu
from usdbrdf.factor import Factorization, get_layout

REPO = Path(__file__).resolve().parents[1]
STORM_PY = REPO / ".venv-storm" / "bin" / "python"
SCRIPT = REPO / "scripts" / "storm_render.py"
ALBEDO = np.array([0.8, 0.5, 0.2])


def _storm(*args) -> subprocess.CompletedProcess:
    if not STORM_PY.is_file():
        pytest.skip("no Storm environment (.venv-storm): bash scripts/setup.sh --storm")
    return subprocess.run([str(STORM_PY), str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=300)


def _read(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    return np.asarray(oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT))[..., :3].astype(np.float64)


def test_factored_lambert_in_storm_matches_storms_own_lambert(tmp_path):
    """A constant factorization albedo/π (pgp with unit textures) and a UsdPreviewSurface with that diffuse
    colour and no specular are the same BRDF: Storm must draw them the same (within half-float rounding)."""
    r = 8
    fac = Factorization(get_layout("pgp", r), {"p": np.ones((r, r, 3)), "g": np.ones((r, r, 3))}, ALBEDO / np.pi)
    preview = {"diffuseColor": tuple(ALBEDO), "specularColor": (0.0, 0.0, 0.0), "useSpecularWorkflow": 1,
               "roughness": 1.0, "metallic": 0.0}
    uu.write_material_asset(fac, tmp_path / "lam", "lam", preview=preview)
    layer = tmp_path / "lam" / "lam.usda"
    for name, extra in (("factored", ()), ("fallback", ("--no-glslfx",))):
        proc = _storm("--asset", layer, tmp_path / f"{name}.exr", "--size", "128", *extra)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Failed to compile" not in proc.stderr and "Invalid info:id" not in proc.stderr, proc.stderr[-2000:]
    factored, fallback = _read(tmp_path / "factored.exr"), _read(tmp_path / "fallback.exr")
    lit = fallback.mean(axis=-1) > 0.05 * fallback.mean(axis=-1).max()
    assert lit.mean() > 0.15  # the sphere is there and lit
    ratio = factored[lit] / fallback[lit]
    assert np.median(ratio) == pytest.approx(1.0, abs=0.005)
    assert np.percentile(np.abs(ratio - 1.0), 99) < 0.01  # no speckle: every lit pixel, not just the mean
    # colour: the channel ratios of the albedo survive
    mean = factored[lit].mean(axis=0)
    np.testing.assert_allclose(mean / mean[0], ALBEDO / ALBEDO[0], rtol=0.02)
