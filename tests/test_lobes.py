"""Sums of factored lobes: the render-weighted error, the new projections, fit_material, auto choice, assets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usdbrdf import geometry as g
from usdbrdf.analytic import Microfacet, as_measurement
from usdbrdf.factor import get_layout, get_projection, registered_layouts
from usdbrdf.factor.lobes import as_stored, auto_material, bound_range, fit_material, held_out_samples
from usdbrdf.factor.sampling import render_pairs
from usdbrdf.metrics import render_eps, render_rmse, render_weights

# --- the metric ---------------------------------------------------------------------------


def test_render_rmse_closed_forms():
    wi, wo = render_pairs(2000, seed=3)[:2]
    f = np.full((2000, 3), 0.2)
    assert render_rmse(f, f, wi) == 0.0
    # twice the truth everywhere, with a negligible ε: |ln 2| on every sample
    assert render_rmse(2 * f, f, wi, eps=1e-300) == pytest.approx(math.log(2.0), rel=1e-12)
    # ε is 10 % of the weighted lower quartile of f cosθ_i: cosθ_i = 0.005, 0.015, …, 0.995 with equal
    # weights puts the quartile at the 25th value, 0.245
    c = (np.arange(100) + 0.5) / 100
    wq = np.stack([np.sqrt(1 - c * c), np.zeros(100), c], axis=-1)
    assert render_eps(np.full((100, 3), 0.2), wq) == pytest.approx(0.1 * 0.2 * 0.245, rel=1e-12)
    # weight on the brighter half only moves the quartile there: the 63rd value (50 + 0.25·50)
    w = np.where(c > 0.5, 1.0, 0.0)
    assert render_eps(np.full((100, 3), 0.2), wq, w) == pytest.approx(0.1 * 0.2 * 0.625, rel=1e-12)
    # dark errors next to ε count little: error 1e-4 of a value 1e-6 against a material of level 0.2
    dark = f.copy()
    dark[:10] = 1e-6
    est = dark.copy()
    est[:10] = 1e-4
    assert render_rmse(est, dark, wi, eps=render_eps(f, wi)) < 0.01


def test_render_pairs_weights_are_unbiased_importance_weights():
    # Σ w cosθ_i cosθ_o estimates ∫∫ cosθ_i cosθ_o dω_i dω_o = π², with or without the specular strategy
    for fraction in (0.0, 0.5):
        wi, wo, w = render_pairs(200_000, seed=1, specular_fraction=fraction)
        assert np.all(wi[:, 2] > 0) and np.all(wo[:, 2] > 0)
        assert np.sum(render_weights(wi, wo, w)) == pytest.approx(math.pi ** 2, rel=0.01)
    # the same for the specular region alone (θ_h < 10°), where the mixture puts its extra samples
    estimates = []
    for fraction, n in ((0.0, 800_000), (0.5, 100_000)):
        wi, wo, w = render_pairs(n, seed=2, specular_fraction=fraction)
        theta_h, _, _, _ = g.rusinkiewicz(wi, wo)
        estimates.append(np.sum(render_weights(wi, wo, w) * (theta_h < math.radians(10.0))))
    assert estimates[1] == pytest.approx(estimates[0], rel=0.05)


# --- projections --------------------------------------------------------------------------


def test_theta_io_is_reciprocal_with_known_values():
    proj = get_projection("theta_io")
    wi = np.array([[0.0, 0.0, 1.0]])
    wo = g.from_spherical(np.array([math.pi / 4]), np.array([0.3]))
    assert np.allclose(proj(wi, wo), [[0.0, 0.5]], atol=1e-12)
    a, b = render_pairs(500, seed=2)[:2]
    assert np.array_equal(proj(a, b), proj(b, a))


@pytest.mark.parametrize("name, expected", [
    ("theta_h_phi_d", lambda phi: [phi / (math.pi / 2)] * 4),  # folded: the four pairs are one
    # |φ_d|: the mirror -φ is the same pair of an isotropic BRDF; φ + π (wi and wo exchanged) is kept apart
    ("theta_h_abs_phi_d", lambda phi: [phi / math.pi] * 2 + [1 - phi / math.pi] * 2),
])
def test_phi_d_projections(name, expected):
    proj = get_projection(name)
    th, tdd = np.full(4, 0.3), np.full(4, 0.5)
    phi = 0.4
    wi, wo = g.from_rusinkiewicz(th, np.zeros(4), tdd, np.array([phi, -phi, phi + math.pi, math.pi - phi]))
    st = proj(wi, wo)
    assert np.allclose(st[:, 0], math.sqrt(0.3 / (math.pi / 2)), atol=1e-9)
    assert np.allclose(st[:, 1], expected(phi), atol=1e-9)
    assert get_layout("d+pgep").is_reciprocal is False


# --- fitting ----------------------------------------------------------------------------------


def _sum_model():
    """Lambert body + GGX lobe: what a pure product cannot hold."""
    return Microfacet(distribution="ggx", alpha_x=0.15, masking="separable", fresnel="schlick", f0=(1.0, 1.0, 1.0),
                      kd=(0.5, 0.35, 0.2))


def _product_model():
    """GGX without Fresnel and with separable masking: exactly p(wo) g(θ_h) p(wi)."""
    return Microfacet(distribution="ggx", alpha_x=0.3, masking="separable", fresnel="schlick", f0=(1.0, 1.0, 1.0), kd=(0.0, 0.0, 0.0))


def _measurement(model):
    wi, wo = render_pairs(16, seed=0)[:2]  # the evaluator is what the fit samples
    return as_measurement(model, wi, wo, source_name=model.name)


@pytest.fixture(scope="module")
def sum_fits():
    brdf = _measurement(_sum_model())
    data = held_out_samples(brdf, samples=30_000, held_out=8_000)
    lobes = fit_material(brdf, "d+pgp", 16, refine=True, refine_samples=4000, refine_maxiter=40, data=data)
    product = fit_material(brdf, "pgp", 16, refine=False, data=data)
    return brdf, data, lobes, product


@pytest.mark.slow
def test_d_pgp_recovers_a_lambert_plus_ggx_sum(sum_fits):
    brdf, _, lobes, product = sum_fits
    held = lobes.diagnostics["holdout_errors"]["render_rmse"]
    # bound: 0.15 render-weighted (ln units, about 15 % of radiance); the pure product is far worse
    assert held < 0.15
    assert product.diagnostics["holdout_errors"]["render_rmse"] > 1.5 * held
    # the diffuse body: d's scale is near kd/π per channel, at normal incidence and exitance
    wi = wo = np.array([[0.0, 0.0, 1.0]])
    lookup = np.asarray(g.bilinear_lookup(lobes.textures["d"], get_projection("theta_io")(wi, wo)))[0]
    body = lookup * lobes.additive_scale["d"]
    assert np.allclose(body, np.array([0.5, 0.35, 0.2]) / math.pi, rtol=0.3)


def _azimuthal_spread(texture, theta_deg: float, azimuths: int = 72) -> float:
    """Largest max/min over azimuth, per channel, of a parabolic map's bilinear lookups at one polar angle."""
    ph = np.linspace(0.0, 2.0 * np.pi, azimuths, endpoint=False)
    w = g.from_spherical(np.full(azimuths, math.radians(theta_deg)), ph)
    v = np.asarray(g.bilinear_lookup(texture, g.parabolic_st(w)))
    return float((v.max(axis=0) / v.min(axis=0)).max())


def test_radial_profile_is_rotation_invariant_and_keeps_radial_maps():
    from usdbrdf.factor.lobes import radial_profile

    n = 32
    uv = 2.0 * g.texel_centers(n) - 1.0
    r2 = (uv * uv).sum(axis=-1)
    radial = np.stack([np.exp(-3.0 * r2), 1.0 + r2, np.full_like(r2, 0.3)], axis=-1)
    # a map that is already a function of r alone comes back (to the ring interpolation's accuracy) where
    # lookups read it: the disk and the texels its rim's bilinear taps reach
    disk = r2 <= 1.1 ** 2
    np.testing.assert_allclose(radial_profile(radial)[disk], radial[disk], rtol=0.03)
    # an azimuthal pattern is removed: cos(2φ) modulation averages out on every ring, in log space
    phi = np.arctan2(uv[..., 1], uv[..., 0])
    lumpy = radial * np.exp(0.3 * np.cos(2.0 * phi))[..., None]
    flat = radial_profile(lumpy)
    np.testing.assert_allclose(flat, radial_profile(radial), rtol=1e-9)
    assert np.array_equal(flat, np.rot90(flat)) or np.allclose(flat, np.rot90(flat), rtol=1e-12)
    assert _azimuthal_spread(lumpy, 45.0) > 1.5 and _azimuthal_spread(flat, 45.0) < 1.01
    # additive maps are averaged linearly: a ring of 1 and 3 becomes 2, not √3
    ring = np.where(phi > 0, 1.0, 3.0)[..., None]
    np.testing.assert_allclose(radial_profile(ring, log=False), 2.0, atol=0.2)


def test_isotropic_fits_render_alike_whatever_the_tangent(sum_fits):
    """The isotropic layouts look p up by θ alone (``wo_radial``, ``wi_radial``): no factor map depends on the
    tangent, so turning both directions about the normal (another renderer's tangent) changes no value."""
    from usdbrdf.factor.lobes import frame_dependent_textures

    brdf, _, lobes, product = sum_fits
    assert brdf.isotropic
    assert frame_dependent_textures(lobes.layout) == [] == frame_dependent_textures(product.layout)
    assert frame_dependent_textures(get_layout("pqp")) == ["p", "q"]  # the paper's layout, for anisotropic data
    wi, wo = render_pairs(500, seed=5)[:2]
    turn = g.rotate_about_z
    for fact in (lobes, product):
        a = fact.evaluate(wi, wo)
        for angle in (0.4, 1.3, 2.9):
            b = fact.evaluate(turn(wi, np.full(len(wi), angle)), turn(wo, np.full(len(wo), angle)))
            assert np.allclose(b, a, rtol=1e-9, atol=0.0), (fact.layout.name, angle)


def test_a_phi_d_factor_does_not_see_phi_d_where_h_is_the_normal():
    """An isotropic BRDF at θ_h = 0 does not depend on φ_d (wi turns about h = n): after isotropic_frame the
    e(θ_h, |φ_d|) map of d+pgep has one value per channel in its θ_h = 0 column (the log mean of the column), so
    the model is the same at every φ_d there, while columns beyond are left as fitted."""
    from usdbrdf.factor import Factorization
    from usdbrdf.factor.lobes import isotropic_frame, phi_d_textures

    lay = get_layout("d+pgep", 8)
    assert phi_d_textures(lay) == ["e"]
    rng = np.random.default_rng(4)
    tex = {t.name: np.exp(rng.normal(0.0, 0.3, (t.resolution, t.resolution, 3))) for t in lay.textures}
    fact = Factorization(layout=lay, textures=tex, scale=np.ones(3), additive_scale={"d": np.full(3, 0.1)})
    flat = isotropic_frame(fact)
    column = tex["e"][:, 0]
    np.testing.assert_allclose(flat.textures["e"][:, 0], np.exp(np.log(column).mean(axis=0))[None].repeat(8, 0))
    np.testing.assert_array_equal(flat.textures["e"][:, 1:], tex["e"][:, 1:])
    theta_d = np.full(6, 0.6)
    wi, wo = g.from_rusinkiewicz(np.zeros(6), np.zeros(6), theta_d, np.linspace(0.1, 3.0, 6))
    before, after = fact.evaluate(wi, wo), flat.evaluate(wi, wo)
    assert np.ptp(before, axis=0).max() > 0.05 * before.max()  # the fitted noise along φ_d, seen at h = n
    np.testing.assert_allclose(after, after[:1].repeat(6, 0), rtol=1e-9)


def test_refinement_never_raises_the_held_out_error(sum_fits):
    _, _, lobes, _ = sum_fits
    info = lobes.diagnostics["refine"]
    assert info is not None
    before = info["errors_before"]["render_rmse"]
    assert lobes.diagnostics["holdout_errors"]["render_rmse"] <= before + 1e-12
    assert info["accepted"] == (info["errors_after"]["render_rmse"] < before)


@pytest.mark.slow
def test_auto_picks_a_sum_on_a_sum_and_a_product_on_a_product(sum_fits):
    brdf, _, _, _ = sum_fits
    cands = [("d+pgp", 16), ("pgp", 16)]
    on_sum = auto_material(brdf, 100_000, cands, refine=True, samples=20_000)
    assert on_sum.layout.name == "d+pgp"
    on_product = auto_material(_measurement(_product_model()), 100_000, cands, refine=False, samples=20_000)
    assert on_product.layout.name == "pgp"
    rows = on_product.diagnostics["auto"]["candidates"]
    assert [r["layout"] for r in rows] == ["d+pgp", "pgp", "pgp+t", "pgp+tw", "pgp+t", "pgp+tw"]
    assert sum(r["selected"] for r in rows) == 1
    assert [r.get("base") for r in rows[2:]] == [None, None, "flat", "flat"]  # on the fit, then on flat factors
    # without a judge the held-out error ranks the table too; this product's fit leaves it nothing to add
    assert rows[2]["skipped"].startswith("factored score") and rows[2]["skipped"].endswith("<= 0.05")
    assert rows[3]["skipped"] == "over budget" and rows[3]["texture_bytes"] == 2 * 16 * 16 * 6 + 128 * 128 * 6
    assert rows[4]["resolution"] == 2 and rows[4]["texture_bytes"] == 2 * 2 * 2 * 6 + 112 * 112 * 6


def test_auto_refuses_a_budget_no_candidate_fits(sum_fits):
    from usdbrdf.errors import InputError

    with pytest.raises(InputError, match="budget of 100 bytes"):
        auto_material(sum_fits[0], 100, [("pgp", 16)], refine=False, samples=2000)


def test_stored_textures_keep_their_range():
    """bound_range keeps every factor texture within e^16 of its top, so half float stores it without flushing."""
    brdf = _measurement(_sum_model())
    fact = fit_material(brdf, "d+pgp", 16, refine=False, samples=20_000)
    for spec in fact.layout.factor_textures:
        a = fact.textures[spec.name]
        assert a.min() >= a.max(axis=(0, 1)).min() * math.exp(-16.0) * (1 - 1e-12)
        stored = as_stored(fact).textures[spec.name]
        assert np.all(stored > 0)
        assert np.max(np.abs(stored / a - 1)) < 1e-3  # half float's relative precision, no texel flushed
    assert bound_range(fact) is fact  # already bounded: nothing to change


# --- assets of every additive layout verify --------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("layout", sorted(n for n, lay in registered_layouts().items() if lay.additive))
def test_additive_layouts_verify_gpu_equals_cpu(layout, tmp_path):
    pytest.importorskip("moderngl")
    from usdbrdf.convert import convert_measurement
    from usdbrdf.verify import verify
    from usdbrdf.verify.gl import create_context

    try:
        create_context().release()
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"no headless OpenGL context: {exc}")
    wi, wo = render_pairs(6000, seed=5)[:2]
    model = _sum_model()
    np.savez(tmp_path / "m.npz", wi=wi, wo=wo, f=model(wi, wo))
    report = convert_measurement(tmp_path / "m.npz", tmp_path / "asset", layout=layout, resolution=8, refine=False)
    assert report.fit.layout == layout
    out = verify(tmp_path / "asset" / report.asset["layer"], None, size=64, frames=1, table_shape=None)
    assert out.gpu_cpu_max_rel_diff <= 1e-3
    assert out.generic_max_rel_diff <= 1e-3


@pytest.mark.slow
def test_the_prior_holds_silent_texels_and_fades_where_samples_are():
    """with_prior adds pseudo-samples of a GGX fitted to the samples: none weighs anything at a measured
    configuration, together they weigh PRIOR_WEIGHT of the samples' render weight at most, and the fit's
    held-out part stays measured samples only."""
    from usdbrdf.factor.lobes import PRIOR_WEIGHT, with_prior
    from usdbrdf.samples import MeasuredBrdf

    model = Microfacet(distribution="ggx", alpha_x=0.2, f0=(0.5, 0.5, 0.5), kd=(0.1, 0.1, 0.1))
    theta = np.radians(np.repeat([20.0, 50.0], 200))
    wi = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)
    wo = g.uniform_hemisphere(400, 2)
    data = MeasuredBrdf(wi, wo, model(wi, wo), np.ones(400), np.ones(400, bool), isotropic=True)
    out, note = with_prior(data)
    extra = slice(data.count, out.count)
    assert out.count > data.count and "pseudo-samples" in note
    np.testing.assert_array_equal(out.values[: data.count], data.values)
    real = render_weights(data.wi, data.wo, data.weights).sum()
    pseudo = render_weights(out.wi[extra], out.wo[extra], out.weights[extra])
    assert 0 < pseudo.sum() <= PRIOR_WEIGHT * real * (1 + 1e-9)
    # the weight fades near measured configurations: the nearest tenth of the pseudo-samples weigh far less
    from scipy.spatial import cKDTree

    from usdbrdf.interpolate import isotropic_embedding

    d, _ = cKDTree(isotropic_embedding(data.wi, data.wo)).query(isotropic_embedding(out.wi[extra], out.wo[extra]))
    order = np.argsort(d)
    tenth = len(order) // 10
    w = out.weights[extra]
    assert np.all(w >= 0) and w[order[:tenth]].mean() < 0.2 * w[order[-tenth:]].mean()
    _, held, method = held_out_samples(data)
    assert held.count == 80 and "pseudo-samples" in method and "seed 0" in method
