"""RGL/EPFL tensor files: container, warp, reference evaluation, samples, real data, bad files.

Expectations come from outside the module under test: the published file
layout (parsed here with struct), closed-form inverse CDFs, microfacet theory
(σ = ∫ D max(0, w_i·w_m) dω_m), Mitsuba 3's own implementation of the format
(reference values below), the files' own ``valid`` masks, Helmholtz
reciprocity, and what the materials are (white paper, green felt, ...).
"""

from __future__ import annotations

import hashlib
import math
import struct

import numpy as np
import pytest

from conftest import RGL_FILES
from usdbrdf.analysis import directional_albedo
from usdbrdf.errors import BrdfFormatError
from usdbrdf.formats import find_format, read_measurement
from usdbrdf.formats.rgl import (
    DTYPE_CODES,
    GRAZING_COS,
    Marginal2D,
    RglBrdf,
    read_rgl,
    phi2u,
    read_tensor_file,
    theta2u,
    write_tensor_file,
)
from usdbrdf.geometry import from_spherical, to_spherical

BY_NAME = {p.name.removesuffix("_rgb.bsdf"): p for p in RGL_FILES}
NAMES = sorted(BY_NAME)


@pytest.fixture(scope="module")
def measured():
    """name → (MeasuredBrdf, RglBrdf) of the four real files, read once."""
    return {name: (read_measurement(path), RglBrdf.from_file(path)) for name, path in BY_NAME.items()}


def test_the_four_real_files_are_there(shared_data):
    assert NAMES == ["acrylic_felt_green", "cc_ibiza_sunset", "paper_white", "vch_golden_yellow"]


# --- a tiny independent parser of the published layout --------------------------------------


def _table(data: bytes):
    """Field-table entries per the published layout: name → positions of its parts and values."""
    assert data[:12] == b"tensor_file\0"
    (count,) = struct.unpack_from("<I", data, 14)
    pos, out = 18, {}
    for _ in range(count):
        (n,) = struct.unpack_from("<H", data, pos)
        name = data[pos + 2 : pos + 2 + n].decode()
        p = pos + 2 + n
        ndim, code, offset = struct.unpack_from("<HBQ", data, p)
        shape = struct.unpack_from(f"<{ndim}Q", data, p + 11)
        out[name] = {"ndim_at": p, "dtype_at": p + 2, "offset_at": p + 3, "shape_at": p + 11,
                     "code": code, "offset": offset, "shape": shape}
        pos = p + 11 + 8 * ndim
    return out


def _patched(tmp_path, source, edits, name="bad.bsdf"):
    data = bytearray(source.read_bytes())
    for at, raw in edits:
        data[at : at + len(raw)] = raw
    out = tmp_path / name
    out.write_bytes(bytes(data))
    return out


# --- tensor container ------------------------------------------------------------------------


def test_tensor_round_trip_every_dtype_and_layout(tmp_path):
    rng = np.random.default_rng(3)
    fields = {}
    for code, dt in DTYPE_CODES.items():
        if dt.kind == "f":
            arr = rng.normal(size=(2, 3, 4)).astype(dt)
        else:
            info = np.iinfo(dt)
            arr = rng.integers(max(info.min, -1000), min(info.max, 1000), size=(5, 2), endpoint=True).astype(dt)
        fields[f"field_{code}"] = arr
    fields["big_endian"] = np.arange(6, dtype=">f8").reshape(3, 2)
    fields["description"] = "Ünïcode text"
    fields["flag"] = np.array([True])
    path = write_tensor_file(tmp_path / "t.bsdf", fields)
    assert [p.name for p in tmp_path.iterdir()] == ["t.bsdf"]  # atomic: no temporary left behind

    data = path.read_bytes()
    assert data[12:14] == bytes([1, 0])
    table = _table(data)
    assert list(table) == list(fields)
    for code in DTYPE_CODES:
        entry = table[f"field_{code}"]
        arr = fields[f"field_{code}"]
        assert entry["code"] == code and entry["shape"] == arr.shape and entry["offset"] % 8 == 0
        raw = np.frombuffer(data, DTYPE_CODES[code], arr.size, entry["offset"]).reshape(arr.shape)
        np.testing.assert_array_equal(raw, arr)
    assert table["description"]["code"] == 1 and table["flag"]["code"] == 1

    back = read_tensor_file(path)
    for name, arr in fields.items():
        if name == "description":
            assert bytes(back[name]).decode() == arr
        else:
            np.testing.assert_array_equal(back[name], np.asarray(arr).astype(back[name].dtype))
    assert back["big_endian"].dtype == np.float64 and back["big_endian"][2, 1] == 5.0


def test_reader_reads_the_published_layout_of_a_real_file():
    path = BY_NAME["paper_white"]
    data = path.read_bytes()
    table = _table(data)
    fields = read_tensor_file(path)
    assert set(fields) == set(table)
    for name, entry in table.items():
        dt = DTYPE_CODES[entry["code"]]
        raw = np.frombuffer(data, dt, math.prod(entry["shape"]), entry["offset"]).reshape(entry["shape"])
        np.testing.assert_array_equal(fields[name], raw)
    assert fields["rgb"].shape == (1, 8, 3, 32, 32)
    assert bytes(fields["description"]).decode() == "White A4 paper (160 gsm)"


# --- the warp --------------------------------------------------------------------------------


def test_warp_matches_closed_form_inverse_cdfs():
    # density ∝ 1 + x on the unit square (2 nodes in x, constant in y): CDF (x + x²/2)/1.5
    warp = Marginal2D(np.array([[1.0, 2.0], [1.0, 2.0]]))
    u = np.random.default_rng(0).random((500, 2))
    point, pdf = warp.sample(u)
    np.testing.assert_allclose(point[:, 0], -1.0 + np.sqrt(1.0 + 3.0 * u[:, 0]), atol=1e-12)
    np.testing.assert_allclose(point[:, 1], u[:, 1], atol=1e-12)
    np.testing.assert_allclose(pdf, (1.0 + point[:, 0]) / 1.5, rtol=1e-12)
    # halfway between densities 1 and 2x the mixture is 0.5 + x, CDF (x + x²)/2
    warp = Marginal2D(np.array([[[1.0, 1.0]] * 2, [[0.0, 2.0]] * 2]), [np.array([0.0, 1.0])])
    point, pdf = warp.sample(u, np.full((500, 1), 0.5))
    np.testing.assert_allclose(point[:, 0], (-1.0 + np.sqrt(1.0 + 8.0 * u[:, 0])) / 2.0, atol=1e-12)
    np.testing.assert_allclose(pdf, 0.5 + point[:, 0], rtol=1e-12)
    # beyond the parameter grid the end tables hold
    point, _ = warp.sample(u, np.full((500, 1), 7.0))
    np.testing.assert_allclose(point[:, 0], np.sqrt(u[:, 0]), atol=1e-12)


def test_warp_inverts_its_sampling_and_reports_its_density():
    rng = np.random.default_rng(1)
    data = rng.random((3, 4, 9, 12)) ** 2 + 0.01
    params = [np.array([-1.0, 0.0, 2.0]), np.array([0.0, 0.3, 0.5, 1.2])]
    warp = Marginal2D(data, params)
    u = rng.random((2000, 2))
    p = np.stack([rng.uniform(-1.5, 2.5, 2000), rng.uniform(0.0, 1.2, 2000)], axis=-1)
    point, pdf = warp.sample(u, p)
    back, pdf_back = warp.invert(point, p)
    np.testing.assert_allclose(back, u, atol=1e-9)
    np.testing.assert_allclose(pdf_back, pdf, rtol=1e-9)
    np.testing.assert_allclose(warp.eval(point, p), pdf, rtol=1e-9)
    # a normalized table integrates to one (trapezoid rule is exact for a bilinear patchwork)
    x = np.linspace(0, 1, 12 * 8 + 1)
    X, Y = np.meshgrid(x, np.linspace(0, 1, 9 * 8 + 1))
    grid = np.stack([X.ravel(), Y.ravel()], axis=-1)
    dens = warp.eval(grid, np.tile([0.7, 0.4], (len(grid), 1))).reshape(X.shape)
    assert np.trapezoid(np.trapezoid(dens, x, axis=1), Y[:, 0]) == pytest.approx(1.0, abs=1e-3)


def test_plain_interpolant_is_bilinear_with_channels():
    rng = np.random.default_rng(2)
    data = rng.normal(size=(2, 3, 4, 5))  # 2 parameter values, 3 channels, 4×5 nodes
    interp = Marginal2D(data, [np.array([0.0, 1.0])], normalize=False, channels=True)
    # at a node and parameter grid value: the stored number
    np.testing.assert_allclose(interp.eval(np.array([[0.25, 1.0 / 3.0]]), np.array([[1.0]]))[0], data[1, :, 1, 1])
    # halfway in x between nodes and halfway in the parameter: the mean of four numbers
    got = interp.eval(np.array([[0.125, 0.0]]), np.array([[0.5]]))[0]
    np.testing.assert_allclose(got, data[:, :, 0, :2].mean(axis=(0, 2)))


# --- the reference evaluation --------------------------------------------------------------

# Mitsuba 3.9.1 (scalar_rgb, plugin "measured", BSDFContext(), shading frame z-up):
# BSDF.eval(si with wi, wo), which returns f·cosθ_o; pairs (θ_i, φ_i, θ_o, φ_o) in degrees. None at
# θ_i = 0 exactly: there φ_i = atan2(0, 0) is undefined and both implementations jump with the sign of zero.
MITSUBA = {
    "acrylic_felt_green": [
        ((5, 0, 30, 0), (0.0253974, 0.0553989, 0.0066866)),
        ((20, 0, 20, 180), (0.0462567, 0.0818468, 0.014763)),
        ((45, 0, 45, 180), (0.0545064, 0.0877984, 0.0196264)),
        ((45, 0, 30, 90), (0.0263987, 0.0583847, 0.00671253)),
        ((60, 30, 10, -120), (0.0320314, 0.0681528, 0.00905958)),
        ((75, 0, 70, 180), (0.399685, 0.45012, 0.122724)),
        ((35, 0, 50, 0), (0.0201993, 0.0444513, 0.00507664)),
    ],
    "cc_ibiza_sunset": [
        ((5, 0, 30, 0), (0.0195541, 0.00788317, 0.00857119)),
        ((20, 0, 20, 180), (2.03854, 0.798737, 1.126)),
        ((45, 0, 45, 180), (2.4711, 1.27883, 0.951691)),
        ((45, 0, 30, 90), (0.0098196, 0.00393566, 0.00190899)),
        ((60, 30, 10, -120), (0.011931, 0.00500605, 0.00266878)),
        ((75, 0, 70, 180), (3.83705, 3.6558, 3.41995)),
        ((35, 0, 50, 0), (0.00136534, 0.000437194, -7.4153e-05)),
    ],
    "paper_white": [
        ((5, 0, 30, 0), (0.224921, 0.2288, 0.268632)),
        ((20, 0, 20, 180), (0.252508, 0.256154, 0.298565)),
        ((45, 0, 45, 180), (0.211884, 0.213186, 0.242896)),
        ((45, 0, 30, 90), (0.227411, 0.230823, 0.269116)),
        ((60, 30, 10, -120), (0.259536, 0.262774, 0.305086)),
        ((75, 0, 70, 180), (0.210427, 0.205028, 0.208486)),
        ((35, 0, 50, 0), (0.158729, 0.161651, 0.190123)),
    ],
    "vch_golden_yellow": [
        ((5, 0, 30, 0), (0.0137482, 0.0141851, 0.00497729)),
        ((20, 0, 20, 180), (8.27907, 4.21117, -0.333529)),
        ((45, 0, 45, 180), (5.76347, 2.97975, -0.0298888)),
        ((45, 0, 30, 90), (0.0088904, 0.0101966, 0.00298832)),
        ((60, 30, 10, -120), (0.0116519, 0.0124912, 0.00369295)),
        ((75, 0, 70, 180), (4.22125, 3.63844, 3.07592)),
        ((35, 0, 50, 0), (0.00470515, 0.00594178, 0.00186154)),
    ],
}


def _pairs(rows):
    a = np.radians(np.array([r[0] for r in rows], dtype=float))
    return from_spherical(a[:, 0], a[:, 1]), from_spherical(a[:, 2], a[:, 3]), np.array([r[1] for r in rows])


@pytest.mark.parametrize("name", NAMES)
def test_evaluation_matches_mitsuba(measured, name):
    brdf, rgl = measured[name]
    wi, wo, ref = _pairs(MITSUBA[name])
    # Mitsuba keeps negative (out-of-gamut) values; powitacq_rgb and we clamp them
    np.testing.assert_allclose(rgl.eval_cos(wi, wo), np.maximum(ref, 0.0), rtol=2e-4, atol=1e-7)
    # Mitsuba's eval(si.wi towards the camera, wo towards the light) includes the light's cosine: the measurement
    # read with the viewer on the file's incidence grid (RglBrdf.viewed), f(light = wo, viewer = wi)
    np.testing.assert_allclose(brdf.evaluate(wo, wi) * wo[:, 2:3], np.maximum(ref, 0.0), rtol=2e-4, atol=1e-7)


def test_evaluation_is_zero_below_the_horizon(measured):
    brdf, _ = measured["paper_white"]
    wi = from_spherical(np.radians([30, 30, 100]), np.zeros(3))
    wo = from_spherical(np.radians([40, 95, 40]), np.full(3, math.pi))
    out = brdf.evaluate(wi, wo)
    assert out[0].min() > 0 and np.all(out[1:] == 0)
    assert np.all(np.isnan(brdf.evaluate([[np.nan, 0.0, 1.0]], [[0.0, 0.0, 1.0]])))
    assert brdf.evaluate(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0, 3)


@pytest.mark.parametrize("name", NAMES)
def test_projected_area_table_agrees_with_the_ndf(measured, name):
    """Microfacet theory: σ(w_i) = ∫ D(w_m) max(0, w_i·w_m) dω_m, and σ(normal) = ∫ D cosθ_m = 1."""
    _, rgl = measured[name]
    x, w = np.polynomial.legendre.leggauss(160)
    mu, w_mu = 0.5 * (x + 1.0), 0.5 * w
    phi = (np.arange(180) + 0.5) * (2 * math.pi / 180)
    M, P = np.meshgrid(mu, phi, indexing="ij")
    wm = from_spherical(np.arccos(M).ravel(), P.ravel())
    d_omega = np.repeat(w_mu, 180) * (2 * math.pi / 180)
    theta_m, phi_m = to_spherical(wm)
    D = rgl.ndf.eval(np.stack([theta2u(theta_m), phi2u(phi_m)], axis=-1))
    for theta in np.radians([0, 20, 40, 60, 75, 85]):
        wi = from_spherical(theta, 0.0)
        sigma_from_ndf = np.sum(D * np.maximum(wm @ wi, 0.0) * d_omega)
        table = rgl.sigma.eval(np.array([[theta2u(theta), 0.5]]))[0]
        assert sigma_from_ndf == pytest.approx(table, rel=0.02)


# --- samples ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_sample_counts_and_validity_agree_with_the_files_own_mask(measured, name):
    brdf, rgl = measured[name]
    assert brdf.count == 1 * 8 * 32 * 32
    assert rgl.isotropic and brdf.isotropic and len(rgl.theta_i) == 8
    # The file's `valid` bit mask (MSB first, [phi_i, theta_i, y, x]) marks the nodes whose outgoing
    # direction is above the horizon; its polarity differs between files, so take the majority.
    bits = np.unpackbits(read_tensor_file(BY_NAME[name])["valid"]).astype(bool)
    above = brdf.wi[:, 2] > 0  # the sampled direction: the light (the viewer sits on the incidence grid)
    agree = np.mean(bits == above)
    assert max(agree, 1 - agree) > 0.999
    file_above = bits if agree > 0.5 else ~bits
    assert abs(int(file_above.sum()) - int(above.sum())) <= 4
    # valid = above the horizon and not grazing
    np.testing.assert_array_equal(brdf.valid, brdf.wi[:, 2] > GRAZING_COS)
    assert 0.85 * brdf.count < brdf.valid_count < brdf.count
    assert brdf.source.extra["file_valid_mask"]["agreement_with_horizon"] > 0.999


@pytest.mark.parametrize("name", NAMES)
def test_sample_directions_values_and_weights(measured, name):
    brdf, rgl = measured[name]
    v = brdf.values[brdf.valid]
    assert np.all(np.isfinite(v)) and v.max() > 0
    np.testing.assert_allclose(np.linalg.norm(brdf.wi, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(brdf.wo, axis=1), 1.0, atol=1e-12)
    assert np.all(brdf.wo[:, 2] >= 0)
    # the file's incidences (the viewer) sit exactly on its grid
    theta_i = np.degrees(np.arccos(np.clip(brdf.wo[:, 2], -1, 1))).reshape(8, -1)
    np.testing.assert_allclose(theta_i, np.repeat(np.degrees(rgl.theta_i)[:, None], 1024, 1), atol=1e-6)
    # weights: dω_i dω_o; per incidence the dω_o cover the upper hemisphere (2π sr)
    w = brdf.weights
    assert np.all(np.isfinite(w)) and np.all(w >= 0) and np.all(w[~brdf.valid] == 0)
    edges = np.concatenate([[0.0], 0.5 * (rgl.theta_i[1:] + rgl.theta_i[:-1]), [math.pi / 2]])
    band = 2 * math.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    np.testing.assert_allclose(w.reshape(8, -1).sum(axis=1) / band, 2 * math.pi, rtol=0.05)


@pytest.mark.parametrize("name", NAMES)
def test_evaluator_reproduces_the_samples(measured, name):
    brdf, _ = measured[name]
    m = brdf.valid
    expected = np.maximum(brdf.values[m], 0.0)
    got = brdf.evaluate(brdf.wi[m], brdf.wo[m])
    rel = np.abs(got - expected) / np.maximum(expected, 1e-6 * expected.max(axis=0))
    assert np.quantile(rel, 0.99) < 1e-5
    assert rel.max() < 1e-4  # worst at the warp's pole column, where φ_m is undefined


NEGATIVE_ENTRIES = {"acrylic_felt_green": 0, "cc_ibiza_sunset": 746, "paper_white": 0, "vch_golden_yellow": 1118}


@pytest.mark.parametrize("name", NAMES)
def test_negative_entries_are_kept_and_counted(measured, name):
    brdf, _ = measured[name]
    raw = read_tensor_file(BY_NAME[name])["rgb"]
    count = int(np.count_nonzero(raw < 0))
    assert count == NEGATIVE_ENTRIES[name]
    assert brdf.source.extra["negative_entries"] == count
    assert brdf.source.extra["negative_samples"] == brdf.negative_count
    if count:
        assert brdf.negative_count > 0 and brdf.values[brdf.valid].min() < 0
        assert brdf.evaluate(brdf.wi[brdf.valid], brdf.wo[brdf.valid]).min() >= 0


@pytest.mark.parametrize("name", NAMES)
def test_metadata(measured, name):
    brdf, _ = measured[name]
    path = BY_NAME[name]
    assert brdf.source.format == "rgl" and brdf.source.path == str(path)
    assert brdf.source.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert brdf.channels == ("R", "G", "B") and brdf.color_space == "lin_rec709"
    expected = {
        "acrylic_felt_green": "Green acrylic felt (Edukit A4)",
        "cc_ibiza_sunset": "TeckWrap vinyl wrapping film (Ibiza Sunset RD02)",
        "paper_white": "White A4 paper (160 gsm)",
        "vch_golden_yellow": "TeckWrap vinyl wrapping film (Golden Yellow VCH508N)",
    }
    assert brdf.source.description == expected[name]
    assert find_format(path).name == "rgl"


# --- the real materials ------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_reciprocity(measured, name):
    """f(wi, wo) ≈ f(wo, wi) at pairs inside the measured incidence range (θ <= 75°).

    Measured data is only approximately reciprocal, less so for the glossy
    vinyls (their lobes are interpolated between 8 incidences): tolerances are
    per material. For the diffuse materials reciprocity also tells the value
    convention apart: the stored quantity divided by cosθ_o (our f) is
    reciprocal, the stored quantity itself (f·cosθ_o) is not.
    """
    _, rgl = measured[name]
    rng = np.random.default_rng(5)
    mu = rng.uniform(math.cos(math.radians(75)), 1.0, (2, 4000))
    phi = rng.uniform(-math.pi, math.pi, (2, 4000))
    a, b = from_spherical(np.arccos(mu[0]), phi[0]), from_spherical(np.arccos(mu[1]), phi[1])

    def median_asymmetry(f):
        x, y = f(a, b), f(b, a)
        s = x + y
        keep = s > 1e-3 * s.max(axis=0)
        return np.median(np.abs(x - y)[keep] / (0.5 * s[keep]))

    tolerance = {"acrylic_felt_green": 0.10, "paper_white": 0.10, "cc_ibiza_sunset": 0.35, "vch_golden_yellow": 0.35}
    assert median_asymmetry(rgl.eval) < tolerance[name]
    if name in ("acrylic_felt_green", "paper_white"):
        assert median_asymmetry(rgl.eval_cos) > 3 * median_asymmetry(rgl.eval)


@pytest.fixture(scope="module")
def albedos(measured):
    return {name: directional_albedo(brdf.evaluate, 0.0, 0.0) for name, (brdf, _) in measured.items()}


def test_albedo_at_normal_incidence(albedos):
    paper = albedos["paper_white"]
    assert np.all(paper > 0.6) and np.all(paper < 1.05)  # white paper returns most light
    for a in albedos.values():
        assert np.all(a > 0) and np.all(a < 1.05)
    r, g, b = albedos["acrylic_felt_green"]
    assert g > r > b  # green
    r, g, b = albedos["vch_golden_yellow"]
    assert r > g > 5 * b  # yellow: red and green, little blue
    r, g, b = albedos["cc_ibiza_sunset"]
    assert r > b and r > g  # sunset red


@pytest.mark.parametrize("name, max_cv", [("paper_white", 0.05), ("acrylic_felt_green", 0.2)])
def test_diffuse_materials_are_nearly_lambertian(measured, name, max_cv):
    """f·π roughly constant over θ_o in 20°–60° at normal incidence (coefficient of variation)."""
    brdf, _ = measured[name]
    T, P = np.meshgrid(np.radians(np.linspace(20, 60, 10)), np.linspace(0, 2 * math.pi, 24, endpoint=False))
    wo = from_spherical(T.ravel(), P.ravel())
    f = brdf.evaluate(np.broadcast_to([0.0, 0.0, 1.0], wo.shape), wo)
    cv = f.std(axis=0) / f.mean(axis=0)
    assert np.all(cv < max_cv)


# --- synthetic files: spectral, anisotropic ----------------------------------------------------


def test_spectral_file_with_flat_spectra_gives_grey(tmp_path):
    """A spectrum constant in λ is white light's colour: RGB (c, c, c) for value c (usdbrdf.color)."""
    fields = read_tensor_file(BY_NAME["paper_white"])
    g = fields.pop("rgb")[:, :, 1:2]
    wavelengths = np.linspace(360.0, 830.0, 48).astype(np.float32)
    fields["spectra"] = np.repeat(g, len(wavelengths), axis=2) * np.float32(0.5)
    fields["wavelengths"] = wavelengths
    spectral = read_measurement(write_tensor_file(tmp_path / "spectral.bsdf", fields))
    rgb = read_rgl(BY_NAME["paper_white"])
    assert spectral.source.extra["spectral"] and spectral.channels == ("R", "G", "B")
    np.testing.assert_array_equal(spectral.valid, rgb.valid)
    m = rgb.valid
    expected = 0.5 * np.repeat(rgb.values[m][:, 1:2], 3, axis=1)
    np.testing.assert_allclose(spectral.values[m], expected, rtol=1e-6, atol=1e-9)
    wi, wo, _ = _pairs(MITSUBA["paper_white"])
    np.testing.assert_allclose(spectral.evaluate(wi, wo), 0.5 * np.repeat(rgb.evaluate(wi, wo)[:, 1:2], 3, 1), rtol=1e-6)


def test_spectral_file_with_long_wavelengths_only_is_red(tmp_path):
    fields = read_tensor_file(BY_NAME["paper_white"])
    g = fields.pop("rgb")[:, :, 1:2]
    wavelengths = np.arange(380.0, 781.0, 10.0).astype(np.float32)
    fields["spectra"] = g * (wavelengths >= 620).astype(np.float32)[None, None, :, None, None]
    fields["wavelengths"] = wavelengths
    brdf = read_measurement(write_tensor_file(tmp_path / "red.bsdf", fields))
    r, g_, b = brdf.values[brdf.valid].mean(axis=0)
    assert r > 0 and r > 4 * abs(g_) and r > 4 * abs(b)


def _synthetic_fields(rng, phi_i, theta_i, n=12, h=10):
    n_phi, n_theta = len(phi_i), len(theta_i)
    return {
        "description": "synthetic anisotropic test material",
        "phi_i": np.asarray(phi_i, np.float32),
        "theta_i": np.asarray(theta_i, np.float32),
        "ndf": (rng.random((5, 16)) + 0.5).astype(np.float32),
        "sigma": (rng.random((5, 16)) + 0.5).astype(np.float32),
        "vndf": (rng.random((n_phi, n_theta, h, h)) + 0.1).astype(np.float32),
        "luminance": np.ones((n_phi, n_theta, n, n), np.float32),
        "rgb": rng.random((n_phi, n_theta, 3, n, n)).astype(np.float32),
        "jacobian": np.array([1], np.uint8),
    }


def test_anisotropic_file_round_trips_through_its_samples(tmp_path):
    rng = np.random.default_rng(8)
    fields = _synthetic_fields(rng, np.linspace(-math.pi, math.pi, 5), np.radians([0, 20, 45, 70]))
    brdf = read_measurement(write_tensor_file(tmp_path / "aniso.bsdf", fields))
    assert not brdf.isotropic and brdf.count == 5 * 4 * 12 * 12
    _, phi = to_spherical(brdf.wo)
    # the viewer sits on the incidence's azimuth grid (its pole incidence θ_i = 0 has no azimuth)
    on_pole = brdf.wo[:, 2] > 1 - 1e-12
    grid = np.repeat(np.linspace(-math.pi, math.pi, 5), 4 * 144)
    np.testing.assert_allclose(np.cos(phi[~on_pole]), np.cos(grid[~on_pole]), atol=1e-6)
    # off the warp's pole column x = 0, where every row maps to the normal and φ_m is undefined
    m = brdf.valid & ~on_pole & (np.arange(brdf.count) % 12 > 0)
    got = brdf.evaluate(brdf.wi[m], brdf.wo[m])
    expected = np.maximum(brdf.values[m], 0)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-9)


def test_half_azimuth_file_is_folded_by_point_symmetry(tmp_path):
    rng = np.random.default_rng(9)
    fields = _synthetic_fields(rng, np.linspace(-math.pi, 0.0, 4), np.radians([0, 30, 60]))
    rgl = RglBrdf.from_file(write_tensor_file(tmp_path / "half.bsdf", fields))
    assert rgl.reduction == 2 and not rgl.isotropic
    wi = from_spherical(np.radians(np.full(50, 40.0)), rng.uniform(0.1, 3.0, 50))  # φ_i in (0, π)
    wo = from_spherical(np.radians(rng.uniform(0, 80, 50)), rng.uniform(-math.pi, math.pi, 50))
    turn = np.array([-1.0, -1.0, 1.0])  # rotation by π about the normal
    np.testing.assert_allclose(rgl.eval(wi, wo), rgl.eval(wi * turn, wo * turn), rtol=1e-9)


# --- bad files -------------------------------------------------------------------------------


def _fields(name="paper_white"):
    return read_tensor_file(BY_NAME[name])


def _expect_format_error(path, *fragments):
    with pytest.raises(BrdfFormatError) as info:
        read_measurement(path)
    text = str(info.value)
    assert str(path) in text
    for fragment in fragments:
        assert fragment in text, text
    return info.value


def test_truncated_files(tmp_path):
    src = BY_NAME["paper_white"]
    data = src.read_bytes()
    table = _table(data)
    for cut, fragments in [
        (10, ["truncated", "header"]),
        (40, ["truncated field table"]),
        (table["rgb"]["offset"] + 1000, ["'rgb'", "past the end"]),
        (len(data) - 1, ["'valid'", "past the end"]),
    ]:
        path = tmp_path / f"cut{cut}.bsdf"
        path.write_bytes(data[:cut])
        _expect_format_error(path, *fragments)


def test_wrong_magic_and_version(tmp_path):
    src = BY_NAME["paper_white"]
    _expect_format_error(_patched(tmp_path, src, [(0, b"tensor_fild\0")], "magic.bsdf"), "not a tensor file")
    err = _expect_format_error(_patched(tmp_path, src, [(12, bytes([2, 0]))], "version.bsdf"), "version 2.0", "1.0")
    assert err.where == "header"


def test_offset_past_the_end_and_impossible_shapes(tmp_path):
    src = BY_NAME["paper_white"]
    table = _table(src.read_bytes())
    size = src.stat().st_size
    e = table["vndf"]
    _expect_format_error(_patched(tmp_path, src, [(e["offset_at"], struct.pack("<Q", size + 8))], "off.bsdf"),
                         "'vndf'", "past the end")
    _expect_format_error(_patched(tmp_path, src, [(e["offset_at"], struct.pack("<Q", 4))], "inside.bsdf"),
                         "'vndf'", "inside the header")
    _expect_format_error(_patched(tmp_path, src, [(e["shape_at"], struct.pack("<Q", 1 << 40))], "huge.bsdf"),
                         "'vndf'", "impossible shape")
    # a shape that fits in the file but contradicts the incidence grid
    rgb = table["rgb"]
    _expect_format_error(_patched(tmp_path, src, [(rgb["shape_at"] + 8, struct.pack("<Q", 4))], "grid.bsdf"),
                         "'rgb'", "len(theta_i)=8")


def test_wrong_dtype_codes(tmp_path):
    src = BY_NAME["paper_white"]
    table = _table(src.read_bytes())
    for code in (0, 12, 255):
        path = _patched(tmp_path, src, [(table["ndf"]["dtype_at"], bytes([code]))], f"code{code}.bsdf")
        _expect_format_error(path, "'ndf'", f"unknown type code {code}")
    # a valid code of the wrong kind for the field
    path = _patched(tmp_path, src, [(table["theta_i"]["dtype_at"], bytes([5]))], "int_theta.bsdf")
    _expect_format_error(path, "'theta_i'", "float")


def test_non_finite_values(tmp_path):
    for name, index in [("rgb", (0, 3, 1, 5, 7)), ("vndf", (0, 2, 10, 10)), ("sigma", (1, 3))]:
        fields = _fields()
        arr = fields[name].copy()
        arr[index] = np.nan if name != "sigma" else np.inf
        fields[name] = arr
        path = write_tensor_file(tmp_path / f"nan_{name}.bsdf", fields)
        _expect_format_error(path, f"'{name}'", "non-finite", str(list(index)))


@pytest.mark.parametrize(
    "edit, fragments",
    [
        (lambda f: f.pop("vndf"), ["missing field 'vndf'"]),
        (lambda f: f.pop("rgb"), ["missing field 'rgb'", "spectra"]),
        (lambda f: f.update(theta_i=f["theta_i"][::-1].copy()), ["'theta_i'", "increase"]),
        (lambda f: f.update(theta_i=f["theta_i"] * 3), ["'theta_i'", "[0, π/2]"]),
        (lambda f: f.update(sigma=np.zeros_like(f["sigma"])), ["'sigma'", "> 0"]),
        (lambda f: f.update(vndf=-f["vndf"]), ["'vndf'", "negative"]),
        (lambda f: f.update(vndf=np.zeros_like(f["vndf"])), ["'vndf'", "normalized"]),
        (lambda f: f.update(rgb=f["rgb"][:, :, :2].copy()), ["'rgb'", "expected [len(phi_i)=1, len(theta_i)=8, 3, N, N]"]),
        (lambda f: f.update(jacobian=np.array([1, 1], np.uint8)), ["'jacobian'", "uint8 flag"]),
        (lambda f: f.update(description=np.zeros(3, np.float32)), ["'description'", "uint8 text"]),
        (lambda f: f.update(valid=f["valid"][:10].copy()), ["'valid'", "8192 bits"]),
        (lambda f: f.update(phi_i=np.linspace(0, 1, 4).astype(np.float32)), ["'phi_i'", "2π, π or π/2"]),
    ],
)
def test_structural_errors(tmp_path, edit, fragments):
    fields = _fields()
    edit(fields)
    if fields.get("phi_i") is not None and len(fields["phi_i"]) == 4:  # keep the other shapes consistent
        for key in ("vndf", "luminance", "rgb"):
            fields[key] = np.repeat(fields[key], 4, axis=0)
        fields.pop("valid")
    path = write_tensor_file(tmp_path / "bad.bsdf", fields)
    _expect_format_error(path, *fragments)


def test_spectral_structure_errors(tmp_path):
    fields = _fields()
    rgb = fields.pop("rgb")
    fields["spectra"] = np.repeat(rgb[:, :, :1], 4, axis=2)
    fields["wavelengths"] = np.array([400, 500, 600], np.float32)
    _expect_format_error(write_tensor_file(tmp_path / "w.bsdf", fields), "'spectra'", "len(wavelengths)=3")
    fields["wavelengths"] = np.array([400, 500, 500, 600], np.float32)
    _expect_format_error(write_tensor_file(tmp_path / "w2.bsdf", fields), "'wavelengths'", "increasing")
