"""The shared geometric conventions against closed forms and as round trips."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usdbrdf import geometry as g

unit = st.floats(0.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(unit, unit)
def test_parabolic_inverse_is_identity(a, b):
    # A direction of the upper hemisphere from two uniforms.
    z = a
    r = math.sqrt(max(0.0, 1 - z * z))
    d = np.array([r * math.cos(2 * math.pi * b), r * math.sin(2 * math.pi * b), z])
    back = g.from_parabolic(g.to_parabolic(d))
    assert np.allclose(back, d, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1))
def test_inverse_parabolic_then_forward_inside_disk(u, v):
    if u * u + v * v > 1.0:
        return
    uv = np.array([u, v])
    assert np.allclose(g.to_parabolic(g.from_parabolic(uv)), uv, atol=1e-12)


def test_parabolic_closed_forms():
    # normal -> centre; horizon directions -> rim; 45 degrees -> tan(22.5°).
    assert np.allclose(g.parabolic_st(np.array([0.0, 0, 1])), [0.5, 0.5])
    assert np.allclose(g.parabolic_st(np.array([1.0, 0, 0])), [1.0, 0.5])
    assert np.allclose(g.parabolic_st(np.array([0.0, -1, 0])), [0.5, 0.0])
    d = np.array([math.sin(math.pi / 4), 0, math.cos(math.pi / 4)])
    assert np.isclose(g.to_parabolic(d)[0], math.tan(math.pi / 8))


def test_parabolic_of_many_directions_is_the_closed_form_of_each():
    """The array path (component by component) against (x, y) / (1 + max(z, 0)) per direction, below the
    horizon included, and parabolic_st = 0.5 + 0.5 · to_parabolic."""
    d = g.normalize(np.random.default_rng(8).normal(size=(500, 3)))
    want = np.array([[x / (1.0 + max(z, 0.0)), y / (1.0 + max(z, 0.0))] for x, y, z in d])
    np.testing.assert_allclose(g.to_parabolic(d), want, rtol=1e-15, atol=0.0)
    np.testing.assert_allclose(g.parabolic_st(d), 0.5 + 0.5 * want, rtol=1e-15, atol=0.0)
    np.testing.assert_allclose(g.parabolic_st(d.reshape(25, 20, 3)), (0.5 + 0.5 * want).reshape(25, 20, 2),
                               rtol=1e-15, atol=0.0)


def test_texel_centres_and_clamp():
    n = 4
    tex = np.arange(n * n, dtype=float).reshape(n, n)  # value = j*n + i, asymmetric
    c = g.texel_centers(n)
    assert np.allclose(g.bilinear_lookup(tex, c), tex)
    # halfway between texel (i=0,j=0) and (i=1,j=0) along s
    assert np.isclose(g.bilinear_lookup(tex, np.array([1.0 / n, 0.5 / n])), 0.5)
    # halfway along t: between rows 0 and 1 -> 0 and n
    assert np.isclose(g.bilinear_lookup(tex, np.array([0.5 / n, 1.0 / n])), n / 2)
    # outside the border centres the border value holds (CLAMP_TO_EDGE)
    assert np.isclose(g.bilinear_lookup(tex, np.array([0.0, 0.0])), 0.0)
    assert np.isclose(g.bilinear_lookup(tex, np.array([1.0, 1.0])), n * n - 1)
    idx, w = g.bilinear_taps(np.random.default_rng(0).random((100, 2)), n)
    assert np.allclose(w.sum(-1), 1.0) and idx.min() >= 0 and idx.max() < n * n


def test_rusinkiewicz_round_trip_and_known_values():
    wi = g.uniform_hemisphere(2000, 1)
    wo = g.uniform_hemisphere(2000, 2)
    th, ph, td, pd = g.rusinkiewicz(wi, wo)
    wi2, wo2 = g.from_rusinkiewicz(th, ph, td, pd)
    assert np.allclose(wi2, wi, atol=1e-12) and np.allclose(wo2, wo, atol=1e-12)
    # mirror configuration at 30 degrees: h = n, theta_d = 30 degrees
    t = math.radians(30)
    wi = np.array([[math.sin(t), 0, math.cos(t)]])
    wo = np.array([[-math.sin(t), 0, math.cos(t)]])
    th, _, td, _ = g.rusinkiewicz(wi, wo)
    assert np.isclose(th[0], 0.0, atol=1e-12) and np.isclose(td[0], t)


def test_half_difference_thetas_are_those_of_the_rotations():
    """The shortcut (no azimuths, no rotations) against rusinkiewicz's frame rotation, and a closed form:
    wi = wo at θ gives θ_h = θ, θ_d = 0."""
    wi = g.uniform_hemisphere(3000, 4)
    wo = g.uniform_hemisphere(3000, 5)
    th, _, td, _ = g.rusinkiewicz(wi, wo)
    a, b = g.half_difference_thetas(wi, wo)
    np.testing.assert_allclose(a, th, atol=1e-13)
    np.testing.assert_allclose(b, td, atol=1e-13)
    t = math.radians(40)
    w = np.array([[math.sin(t), 0.0, math.cos(t)]])
    a, b = g.half_difference_thetas(w, w)
    assert np.isclose(a[0], t) and abs(b[0]) < 1e-15


def test_frame_is_orthonormal_and_right_handed():
    n = g.normalize(np.random.default_rng(3).normal(size=(500, 3)))
    t, b, nn = g.frame_from_normal(n)
    for a, c in ((t, b), (t, nn), (b, nn)):
        assert np.allclose(g.dot(a, c), 0, atol=1e-12)
    assert np.allclose(np.cross(t, b), nn, atol=1e-12)
    local = g.to_local(n, t, b, nn)
    assert np.allclose(local, [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("sampler", [g.uniform_hemisphere, g.cosine_hemisphere])
def test_hemisphere_samplers_moments(sampler):
    d = sampler(200_000, 7)
    assert np.allclose(np.linalg.norm(d, axis=1), 1) and d[:, 2].min() >= 0
    # E[cos] is 1/2 for uniform, 2/3 for cosine-weighted
    expected = 0.5 if sampler is g.uniform_hemisphere else 2 / 3
    assert abs(d[:, 2].mean() - expected) < 3e-3


def test_fibonacci_is_equal_area():
    d = g.fibonacci_hemisphere(10_000)
    assert abs(d[:, 2].mean() - 0.5) < 1e-3
    assert np.isclose(np.abs(d[:, 0]).mean(), np.abs(d[:, 1]).mean(), rtol=0.02)


def test_rotating_a_pair_about_z_is_rotating_each_and_keeps_their_angles():
    """Closed forms: x turned by π/2 is y; a turned pair keeps its dot product and both polar angles."""
    a = g.uniform_hemisphere(500, 6)
    b = g.uniform_hemisphere(500, 7)
    phi = np.random.default_rng(8).uniform(0, 2 * math.pi, 500)
    ra, rb = g.rotate_pair_about_z(a, b, phi)
    np.testing.assert_array_equal(ra, g.rotate_about_z(a, phi))
    np.testing.assert_array_equal(rb, g.rotate_about_z(b, phi))
    np.testing.assert_allclose(g.dot(ra, rb), g.dot(a, b), atol=1e-14)
    np.testing.assert_allclose(ra[:, 2], a[:, 2], atol=0)
    np.testing.assert_allclose(g.rotate_about_z(np.array([1.0, 0.0, 0.0]), math.pi / 2), [0.0, 1.0, 0.0], atol=1e-16)
