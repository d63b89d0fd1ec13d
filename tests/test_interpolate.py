"""k-NN inverse-distance interpolation of scattered samples against analytic functions."""

from __future__ import annotations

import numpy as np
import pytest

from usdbrdf.errors import InputError
from usdbrdf.geometry import half_vector, rotate_about_z, uniform_hemisphere
from usdbrdf.interpolate import KernelInterpolator, ScatteredInterpolator, choose_interpolant, with_interpolator
from usdbrdf.samples import MeasuredBrdf


def f_isotropic(wi, wo):
    """Smooth, isotropic and reciprocal: depends on h·n, cosines and wi·wo only."""
    h = half_vector(wi, wo)
    return np.stack([
        0.2 + 0.6 * h[:, 2] ** 4 + 0.2 * wi[:, 2] * wo[:, 2],
        0.1 + 0.5 * h[:, 2] ** 2 + 0.1 * (wi * wo).sum(axis=1),
    ], axis=-1)


def f_anisotropic(wi, wo):
    """Smooth, depends on azimuths (h.x, wo.y)."""
    h = half_vector(wi, wo)
    return (0.3 + 0.4 * h[:, 0] ** 2 + 0.3 * wi[:, 2] * wo[:, 2] + 0.2 * wo[:, 1])[:, None]


def _brdf(f, n, isotropic, seed=1, channels=None):
    rng = np.random.default_rng(seed)
    wi, wo = uniform_hemisphere(n, rng), uniform_hemisphere(n, rng)
    values = f(wi, wo)
    if channels is None:
        channels = ("Y",) if values.shape[1] == 1 else tuple(f"c{i}" for i in range(values.shape[1]))
    return MeasuredBrdf(wi, wo, values, np.ones(n), np.ones(n, bool), channels=channels, isotropic=isotropic)


def _queries(n=4000, seed=99):
    rng = np.random.default_rng(seed)
    return uniform_hemisphere(n, rng), uniform_hemisphere(n, rng)


@pytest.mark.parametrize(
    "f, isotropic, mean_bound, p99_bound",
    [
        # measured with these seeds: iso mean 1.1 %, p99 4.4 %; aniso mean 2.1 %, p99 13 %
        (f_isotropic, True, 0.02, 0.08),
        (f_anisotropic, False, 0.04, 0.20),
    ],
)
def test_error_at_new_pairs_is_small(f, isotropic, mean_bound, p99_bound):
    brdf = _brdf(f, 20_000, isotropic)
    interp = ScatteredInterpolator(brdf, k=8)
    qi, qo = _queries()
    truth = f(qi, qo)
    rel = np.abs(interp(qi, qo) - truth) / truth
    assert rel.mean() < mean_bound
    assert np.quantile(rel, 0.99) < p99_bound


def test_error_falls_with_density():
    qi, qo = _queries(2000)
    truth = f_isotropic(qi, qo)
    errs = [np.abs(ScatteredInterpolator(_brdf(f_isotropic, n, True))(qi, qo) - truth).mean() for n in (2000, 30_000)]
    assert errs[1] < 0.6 * errs[0]


@pytest.mark.parametrize("isotropic", [True, False])
def test_exact_at_sample_points(isotropic):
    brdf = _brdf(f_isotropic, 3000, isotropic)
    assert np.array_equal(ScatteredInterpolator(brdf)(brdf.wi, brdf.wo), brdf.values)


def test_isotropic_embedding_symmetries():
    interp = ScatteredInterpolator(_brdf(f_isotropic, 5000, True))
    qi, qo = _queries(500)
    base = interp(qi, qo)
    turned = interp(rotate_about_z(qi, 0.7), rotate_about_z(qo, 0.7))  # common azimuth rotation
    assert np.allclose(turned, base, rtol=1e-6)
    assert np.allclose(interp(qo, qi), base, rtol=1e-6)  # reciprocity (φ_d folded by π)


def test_uses_only_valid_samples_and_clamps_negative():
    rng = np.random.default_rng(5)
    n = 400
    wi, wo = uniform_hemisphere(n, rng), uniform_hemisphere(n, rng)
    values = np.full((n, 1), -0.01)  # pure negative noise
    valid = np.ones(n, bool)
    valid[::2] = False
    values[~valid] = np.nan
    brdf = MeasuredBrdf(wi, wo, values, np.ones(n), valid, channels=("Y",), isotropic=False)
    out = ScatteredInterpolator(brdf)(*_queries(100))
    assert np.all(np.isfinite(out)) and np.all(out == 0.0)


def test_k_larger_than_sample_count_and_single_sample():
    brdf = _brdf(f_anisotropic, 3, False)
    interp = ScatteredInterpolator(brdf, k=8)
    assert interp.k == 3
    out = interp(*_queries(10))
    assert np.all(out >= brdf.values.min() - 1e-12) and np.all(out <= brdf.values.max() + 1e-12)
    one = ScatteredInterpolator(brdf.subset(np.array([True, False, False])), k=8)
    assert np.all(one(*_queries(5)) == brdf.values[0, 0])


def test_below_horizon_is_zero():
    interp = ScatteredInterpolator(_brdf(f_isotropic, 500, True))
    out = interp(np.array([[0.0, 0.6, -0.8], [0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    assert np.all(out[0] == 0.0) and np.all(out[1] > 0.0)


def test_with_interpolator():
    brdf = _brdf(f_isotropic, 2000, True)
    assert not brdf.can_evaluate
    ready = with_interpolator(brdf)
    assert ready is not brdf and ready.can_evaluate and not brdf.can_evaluate
    assert np.array_equal(ready.wi, brdf.wi)
    assert "chosen by held-out render_rmse" in ready.source.extra["evaluator"]
    qi, qo = _queries(200)
    truth = f_isotropic(qi, qo)
    assert (np.abs(ready.evaluate(qi, qo) - truth) / truth).mean() < 0.05
    assert with_interpolator(ready) is ready  # an evaluator already there is kept


def test_no_valid_samples():
    brdf = _brdf(f_isotropic, 10, True)
    empty = MeasuredBrdf(brdf.wi, brdf.wo, np.full_like(brdf.values, np.nan), brdf.weights,
                         np.zeros(10, bool), channels=brdf.channels)
    with pytest.raises(InputError, match="no valid samples"):
        ScatteredInterpolator(empty)


@pytest.mark.parametrize("stretch", [1.0, 3.0, 10.0])
def test_kernel_reproduces_a_constant_and_stays_within_the_neighbours(stretch):
    """Nadaraya–Watson is a weighted mean: a constant comes back exactly, and no estimate leaves the range of
    the samples (closed-form properties, independent of the bandwidth)."""
    flat = _brdf(lambda wi, wo: np.full((len(wi), 2), 0.37), 500, True)
    qi, qo = _queries(300)
    np.testing.assert_allclose(KernelInterpolator(flat, 0.05, stretch)(qi, qo), 0.37, rtol=1e-12)
    brdf = _brdf(f_isotropic, 800, True)
    out = KernelInterpolator(brdf, 0.05, stretch)(qi, qo)
    lo, hi = brdf.values.min(axis=0), brdf.values.max(axis=0)
    assert np.all(out >= lo * (1 - 1e-12)) and np.all(out <= hi * (1 + 1e-12))


def test_kernel_is_smooth_where_idw_creases():
    """Along a path of queries, IDW's estimate jumps where the neighbour set changes; the kernel's changes
    by no more than the function does (largest step between neighbouring queries, sparse samples)."""
    brdf = _brdf(f_isotropic, 300, True, seed=4)
    t = np.linspace(0.05, 1.3, 400)
    wi = np.stack([np.sin(t), np.zeros_like(t), np.cos(t)], axis=-1)
    wo = np.repeat([[0.0, 0.0, 1.0]], len(t), axis=0)
    truth_step = np.abs(np.diff(f_isotropic(wi, wo)[:, 0])).max()
    idw_step = np.abs(np.diff(ScatteredInterpolator(brdf)(wi, wo)[:, 0])).max()
    kernel_step = np.abs(np.diff(KernelInterpolator(brdf, 0.16)(wi, wo)[:, 0])).max()
    assert kernel_step < 3 * truth_step < idw_step


def test_the_chosen_interpolant_is_closer_to_a_dense_truth_than_idw(shared_data):
    """A sparse in-plane goniometer run of a glossy RGL paint: the interpolant chosen on held-out samples is
    closer to the file's own dense evaluation, at pairs no sample holds, than IDW is."""
    from usdbrdf.bench.sparse import build_sparse, sparse_case
    from usdbrdf.factor.sampling import render_pairs
    from usdbrdf.metrics import render_rmse, render_weights

    sparse, truth = build_sparse(sparse_case("vch_plane8"), shared_data)
    chosen, choice = choose_interpolant(sparse)
    assert choice["chosen"] != "idw" and set(choice["held_out_render_rmse"]) >= {"idw", choice["chosen"]}
    wi, wo, measure = render_pairs(6000, 5, 0.5)
    f = truth.evaluate(wi, wo)
    w = render_weights(wi, wo, measure)
    assert render_rmse(chosen(wi, wo), f, wi, w) < render_rmse(ScatteredInterpolator(sparse)(wi, wo), f, wi, w)

