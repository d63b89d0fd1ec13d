"""Image comparison: NVIDIA FLIP, PSNR and the GPU-versus-CPU agreement, one definition each.

* :func:`flip` — ``flip_evaluator.evaluate(reference, test, "HDR" | "LDR")``
  on linear radiance (HDR) or on the tone-mapped sRGB images (LDR); the mean
  is taken over the ``mask`` pixels (the object), because the empty
  background has zero error and would dilute the mean by the coverage.
* :func:`psnr` — 10 log10(peak² / MSE) over the ``mask`` pixels and all
  channels, peak = the reference's maximum there.
* :func:`max_rel_diff` — max |a − b| / |b| over pixels and channels where the
  CPU value b exceeds ``floor`` × max(b) (relative difference is meaningless
  near zero, e.g. at the terminator).
"""

from __future__ import annotations

import numpy as np

__all__ = ["flip", "psnr", "max_rel_diff", "REL_DIFF_FLOOR", "tone_map"]

#: Fraction of the image's maximum below which :func:`max_rel_diff` ignores a value.
REL_DIFF_FLOOR = 1e-3


def tone_map(img: np.ndarray, exposure: float) -> np.ndarray:
    """Linear radiance × ``exposure`` → sRGB-encoded values in [0, 1] (clipped)."""
    x = np.clip(np.asarray(img, dtype=np.float64) * exposure, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def flip(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None, mode: str = "HDR",
         exposure: float = 1.0, exposures: int | None = None) -> tuple[np.ndarray, float]:
    """(error map (H, W) in [0, 1], mean over ``mask``) of FLIP; LDR mode tone-maps with ``exposure`` first.
    HDR mode uses it only for a black reference (:func:`_degenerate_exposures`).

    HDR mode takes the per-pixel maximum of LDR-FLIP over exposures bracketing
    the range FLIP derives from the reference, one per stop (14–18 on the
    bench's renders). ``exposures`` sets their number instead, spread over the
    same range: the fit's probe judge uses fewer (:data:`usdbrdf.verify.probe.PROBE_EXPOSURES`);
    ``usdbrdf verify`` always uses FLIP's own count.
    """
    import flip_evaluator

    mode = mode.upper()
    if mode == "LDR":
        ref, tst = tone_map(reference, exposure), tone_map(test, exposure)
    else:
        ref, tst = np.maximum(reference, 0.0), np.maximum(test, 0.0)
    parameters = {}
    if mode == "HDR" and exposures is not None:
        if not (isinstance(exposures, (int, np.integer)) and exposures >= 2):
            raise ValueError(f"exposures must be an integer >= 2, got {exposures!r}")
        parameters["numExposures"] = int(exposures)
    if mode == "HDR":
        explicit = _degenerate_exposures(ref, tst, exposure if exposure > 0 and np.isfinite(exposure) else 1.0)
        if explicit is None:  # both images black: no error anywhere
            return np.zeros(ref.shape[:2]), 0.0
        parameters.update(explicit)
    err, _, _ = flip_evaluator.evaluate(
        np.ascontiguousarray(ref, dtype=np.float32), np.ascontiguousarray(tst, dtype=np.float32), mode,
        applyMagma=False, computeMeanError=False, parameters=parameters,
    )
    err = np.asarray(err, dtype=np.float64)
    if err.ndim == 3:
        err = err[..., 0]
    m = np.ones(err.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    return err, float(err[m].mean()) if m.any() else 0.0


#: Luminance weights and the ACES curve's input at output 0.85 (pre-exposure 0.6 folded in): how FLIP derives
#: its HDR exposure range from the reference (Andersson et al. 2021, "Visualizing errors in rendered HDR images").
_FLIP_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
_ACES = (0.6 * 0.6 * 2.51, 0.6 * 0.03, 0.0, 0.6 * 0.6 * 2.43, 0.6 * 0.59, 0.14)


def _aces_input(t: float) -> float:
    k0, k1, k2, k3, k4, k5 = _ACES
    c0 = (k1 - k4 * t) / (k0 - k3 * t)
    c1 = (k2 - k5 * t) / (k0 - k3 * t)
    return -0.5 * c0 + float(np.sqrt((0.5 * c0) ** 2 - c1))


def _degenerate_exposures(ref: np.ndarray, tst: np.ndarray, exposure: float) -> dict | None:
    """FLIP's HDR exposure range runs from log2(x / max Y) to log2(x / median Y) of the reference; where that
    is empty (a black or flat reference) FLIP's library ends the process. Returns {} where FLIP's own range
    is sound, None where both images are black, else an explicit range of three stops around the
    reference's maximum, or, for a black reference, around 1 / ``exposure`` (the caller's scale of a
    visible radiance): a black reference then scores what a viewer would see of the test, not its noise."""
    tiny = float(np.finfo(np.float32).tiny)
    lum = _FLIP_LUMINANCE.astype(np.float32)
    y_ref = np.asarray(ref, dtype=np.float32) @ lum
    hi = float(y_ref.max(initial=0.0))
    if hi > tiny and np.isfinite(hi) and float(np.median(y_ref)) < hi:
        return {}
    if hi <= tiny and not float((np.asarray(tst, dtype=np.float32) @ lum).max(initial=0.0)) > tiny:
        return None
    anchor = hi if hi > tiny else 1.0 / exposure
    start = float(np.log2(_aces_input(0.85) / anchor))
    return {"startExposure": start - 1.0, "stopExposure": start + 1.0, "numExposures": 3}


def psnr(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR in dB over the ``mask`` pixels (peak = the reference's maximum there); inf for identical images."""
    m = np.ones(reference.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    r, t = reference[m], test[m]
    if r.size == 0:
        return float("nan")
    mse = float(np.mean((r - t) ** 2))
    peak = float(np.max(r))
    if mse == 0.0:
        return float("inf")
    if peak <= 0.0:
        return float("-inf")
    return float(10.0 * np.log10(peak * peak / mse))


def max_rel_diff(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, floor: float = REL_DIFF_FLOOR) -> float:
    """max |a − b| / |b| where b > floor · max(b) (over ``mask`` pixels, all channels); 0 when nothing qualifies."""
    m = np.ones(b.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    av, bv = a[m], b[m]
    if bv.size == 0:
        return 0.0
    keep = bv > floor * float(np.max(bv))
    if not keep.any():
        return 0.0
    return float(np.max(np.abs(av[keep] - bv[keep]) / np.abs(bv[keep])))
