"""The unit-square parameterization of directions and the marginal-conditional warp (:class:`Marginal2D`)
that maps the square to micro-normals: the VNDF warp of RGL/EPFL files (Dupuy & Jakob 2018)."""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["theta2u", "u2theta", "phi2u", "u2phi", "Marginal2D"]


# --- unit-square parameterization of directions ----------------------------------------


def theta2u(theta):
    """u_θ = sqrt(θ · 2/π): elevation (radians) to the unit interval."""
    return np.sqrt(np.maximum(theta, 0.0) * (2.0 / math.pi))


def u2theta(u):
    """θ = u² · π/2, the inverse of :func:`theta2u`."""
    return np.square(u) * (math.pi / 2.0)


def phi2u(phi):
    """u_φ = (φ + π)/(2π): azimuth (radians) to the unit interval."""
    return (phi + math.pi) / (2.0 * math.pi)


def u2phi(u):
    """φ = (2u − 1)π, the inverse of :func:`phi2u`."""
    return (2.0 * u - 1.0) * math.pi


# --- the marginal-conditional warp -----------------------------------------------------


def _interval(values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index i of the grid interval [values[i], values[i+1]] holding x, clamped to [0, n − 2]."""
    return np.clip(np.searchsorted(values, x, side="right") - 1, 0, len(values) - 2)


class Marginal2D:
    """A bilinear function on a regular grid over [0, 1]², depending linearly on parameters.

    ``data`` has shape (P_1, …, P_D, [C,] H, W): one H×W table per point of a
    D-dimensional parameter grid (``param_values``, each increasing), with an
    optional channel axis evaluated all at once (``channels=True``). Grid node
    (y, x) sits at (x/(W − 1), y/(H − 1)); points are (x, y) pairs, x along W.

    With ``normalize=True`` each table becomes a probability density on the
    unit square (integral 1) with marginal (over rows, y) and conditional
    (over columns, x) CDFs, and :meth:`sample` and :meth:`invert` map the unit
    square onto the density and back (the inversion method, solving the
    quadratic that a linear density gives in each cell). With
    ``normalize=False`` only :meth:`eval` is available and returns the plain
    bilinear interpolant. Between parameter grid points every table, density
    and CDF is interpolated linearly (clamped at the grid's ends), which keeps
    sample/invert/eval consistent with each other. This is the scheme of the
    reference implementation's ``Marginal2D``, in float64.
    """

    def __init__(self, data, param_values=(), *, normalize: bool = True, channels: bool = False):
        data = np.asarray(data, dtype=np.float64)
        self.param_values = [np.asarray(v, dtype=np.float64).ravel() for v in param_values]
        d = len(self.param_values)
        self.param_res = tuple(len(v) for v in self.param_values)
        extra = 1 if channels else 0
        if data.ndim != d + extra + 2 or data.shape[:d] != self.param_res:
            raise ValueError(f"data of shape {data.shape} does not match parameter resolution {self.param_res}")
        self.height, self.width = data.shape[-2:]
        if self.height < 2 or self.width < 2:
            raise ValueError(f"a bilinear table needs at least 2×2 nodes, got {self.height}×{self.width}")
        if channels and normalize:
            raise ValueError("channels are only supported for plain interpolation (normalize=False)")
        self.normalize = normalize
        self.channels = channels
        slices = math.prod(self.param_res)
        # strides over the flattened parameter grid (C order), 0 for a single value
        self._dims = []
        stride = 1
        for k in range(d - 1, -1, -1):
            if self.param_res[k] > 1:
                self._dims.insert(0, (k, stride))
            stride *= self.param_res[k]
        n = self.height * self.width
        if channels:
            c = data.shape[d]
            self.num_channels = c
            # (slices, H*W, C): one gather gives all channels
            self._data = np.moveaxis(data.reshape(slices, c, n), 1, 2).copy()
            return
        tables = data.reshape(slices, self.height, self.width)
        if not normalize:
            self._data = tables.reshape(slices, n)
            return
        cond = np.zeros_like(tables)
        cond[:, :, 1:] = np.cumsum(0.5 * (tables[:, :, :-1] + tables[:, :, 1:]), axis=2)
        marg = np.zeros((slices, self.height))
        marg[:, 1:] = np.cumsum(0.5 * (cond[:, :-1, -1] + cond[:, 1:, -1]), axis=1)
        total = marg[:, -1]
        if not np.all(total > 0) or not np.all(np.isfinite(total)):
            bad = int(np.flatnonzero(~(total > 0) | ~np.isfinite(total))[0])
            raise ValueError(f"table {np.unravel_index(bad, self.param_res)} has no positive mass to normalize")
        scale = 1.0 / total
        self._data = (tables * scale[:, None, None]).reshape(slices, n)
        self._cond = (cond * scale[:, None, None]).reshape(slices, n)
        self._marg = marg * scale[:, None]
        self._cells = float((self.width - 1) * (self.height - 1))

    # --- parameter interpolation ---------------------------------------------------------

    def _corners(self, params, count: int):
        """[(slice index (M,), weight (M,)), …] of the multilinear blend at ``params`` (M, D)."""
        if len(self.param_values) == 0:
            return [(np.zeros(count, dtype=np.intp), np.ones(count))]
        params = np.broadcast_to(np.asarray(params, dtype=np.float64), (count, len(self.param_values)))
        base = np.zeros(count, dtype=np.intp)
        per_dim = []
        for k, stride in self._dims:
            values = self.param_values[k]
            x = params[:, k]
            i = _interval(values, x)
            w1 = np.clip((x - values[i]) / (values[i + 1] - values[i]), 0.0, 1.0)
            w1 = np.where(np.isnan(w1), 0.0, w1)
            base += i * stride
            per_dim.append((stride, w1))
        corners = []
        for bits in itertools.product((0, 1), repeat=len(per_dim)):
            idx = base.copy()
            weight = np.ones(count)
            for bit, (stride, w1) in zip(bits, per_dim):
                if bit:
                    idx += stride
                    weight = weight * w1
                else:
                    weight = weight * (1.0 - w1)
            corners.append((idx, weight))
        return corners

    @staticmethod
    def _lookup(table, corners, index) -> np.ndarray:
        """Blend of table[slice, index] over the corners; index is (M,) or (M, K)."""
        out = None
        for slc, w in corners:
            if index.ndim == 1:
                v = table[slc, index]
                wv = w[:, None] if v.ndim == 2 else w
            else:
                v = table[slc[:, None], index]
                wv = w[:, None]
            out = wv * v if out is None else out + wv * v
        assert out is not None, "_corners() always returns at least one corner"
        return out

    def _cell(self, u):
        u = np.clip(np.nan_to_num(np.asarray(u, dtype=np.float64)), 0.0, 1.0)
        pos = u * np.array([self.width - 1, self.height - 1], dtype=np.float64)
        cell = np.minimum(np.floor(pos), [self.width - 2, self.height - 2]).astype(np.intp)
        frac = pos - cell
        return cell[:, 0], cell[:, 1], frac[:, 0], frac[:, 1]

    # --- evaluation ----------------------------------------------------------------------

    def _cell_corners(self, u, params):
        """Where points u (M, 2) fall and the table values at their cells' four corners.

        Returns (corners, iy, i00, fx, fy, (v00, v10, v01, v11)): the parameter
        corners, the cell row, the flat index of the lower-left corner, the
        fractions inside the cell, and the corner values.
        """
        corners = self._corners(params, len(u))
        ix, iy, fx, fy = self._cell(u)
        w = self.width
        i00 = iy * w + ix
        values = tuple(self._lookup(self._data, corners, i00 + k) for k in (0, 1, w, w + 1))
        return corners, iy, i00, fx, fy, values

    def eval(self, u, params=None):
        """The bilinear interpolant at points u (M, 2) and parameters (M, D): (M,) or (M, C).

        For a normalized table this is the probability density on the unit square.
        """
        u = np.atleast_2d(u)
        _, _, _, fx, fy, (v00, v10, v01, v11) = self._cell_corners(u, params)
        if self.channels:
            fx, fy = fx[:, None], fy[:, None]
        value = (1 - fy) * ((1 - fx) * v00 + fx * v10) + fy * ((1 - fx) * v01 + fx * v11)
        return value * self._cells if self.normalize else value

    def invert(self, u, params=None):
        """The unit-square point that :meth:`sample` maps to u (M, 2), and the density there."""
        if not self.normalize:
            raise ValueError("invert() needs a normalized table")
        u = np.atleast_2d(u)
        corners, iy, i00, fx, fy, (v00, v10, v01, v11) = self._cell_corners(u, params)
        w = self.width
        c0 = (1 - fy) * v00 + fy * v01
        c1 = (1 - fy) * v10 + fy * v11
        pdf = (1 - fx) * c0 + fx * c1
        # x: conditional CDF of the row interpolated at fy, up to fx inside the cell
        x = fx * (c0 + 0.5 * fx * (c1 - c0))
        x += (1 - fy) * self._lookup(self._cond, corners, i00) + fy * self._lookup(self._cond, corners, i00 + w)
        r0 = self._lookup(self._cond, corners, iy * w + (w - 1))
        r1 = self._lookup(self._cond, corners, (iy + 1) * w + (w - 1))
        row_total = (1 - fy) * r0 + fy * r1
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(row_total > 0, x / row_total, 0.0)
        # y: marginal CDF up to fy inside the row band
        y = fy * (r0 + 0.5 * fy * (r1 - r0)) + self._lookup(self._marg, corners, iy)
        return np.stack([x, y], axis=-1), pdf * self._cells

    def sample(self, u, params=None):
        """Warp unit-square points u (M, 2) onto the density: (points (M, 2), density (M,)).

        u is clamped to [1e-12, 1 − 1e-12] (as the reference clamps to float32's
        open interval) so that the ends of the square map into cells with mass.
        """
        if not self.normalize:
            raise ValueError("sample() needs a normalized table")
        u = np.clip(np.atleast_2d(np.asarray(u, dtype=np.float64)), 1e-12, 1.0 - 1e-12)
        m = len(u)
        corners = self._corners(params, m)
        h, w = self.height, self.width
        # row: the marginal CDF blended over the parameter corners, searched per point
        marg = self._lookup(self._marg, corners, np.broadcast_to(np.arange(h), (m, h)))
        row = np.clip(np.sum(marg < u[:, 1:2], axis=1) - 1, 0, h - 2)
        ry = u[:, 1] - marg[np.arange(m), row]
        r0 = self._lookup(self._cond, corners, row * w + (w - 1))
        r1 = self._lookup(self._cond, corners, (row + 1) * w + (w - 1))
        t = _solve_linear_density(r0, r1, ry)
        # column: the conditional CDF interpolated between the two rows at t
        cols = np.arange(w)
        cond = (1 - t)[:, None] * self._lookup(self._cond, corners, row[:, None] * w + cols) + t[:, None] * self._lookup(
            self._cond, corners, (row[:, None] + 1) * w + cols
        )
        rx = u[:, 0] * ((1 - t) * r0 + t * r1)
        col = np.clip(np.sum(cond < rx[:, None], axis=1) - 1, 0, w - 2)
        rx = rx - cond[np.arange(m), col]
        i00 = row * w + col
        v00 = self._lookup(self._data, corners, i00)
        v10 = self._lookup(self._data, corners, i00 + 1)
        v01 = self._lookup(self._data, corners, i00 + w)
        v11 = self._lookup(self._data, corners, i00 + w + 1)
        c0 = (1 - t) * v00 + t * v01
        c1 = (1 - t) * v10 + t * v11
        s = _solve_linear_density(c0, c1, rx)
        point = np.stack([(col + s) / (w - 1), (row + t) / (h - 1)], axis=-1)
        return point, ((1 - s) * c0 + s * c1) * self._cells


def _solve_linear_density(a, b, y):
    """t in [0, 1] with a t + (b − a) t²/2 = y: where the integral of a linear density a→b reaches y.

    Written as 2y / (a + sqrt(a² + 2y(b − a))), which has no cancellation and
    needs no special case for a ≈ b.
    """
    disc = np.sqrt(np.maximum(a * a + 2.0 * y * (b - a), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(a + disc > 0, 2.0 * y / (a + disc), 0.0)
    return np.clip(t, 0.0, 1.0)
