"""Scattered-sample CSV and NPZ: exact round trips, spectral columns, and every refused input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usdbrdf.errors import BrdfFormatError, InputError
from usdbrdf.formats import find_format, read_measurement, write_measurement
from usdbrdf.formats.scattered import read_direction_pairs, write_scattered
from usdbrdf.geometry import uniform_hemisphere
from usdbrdf.samples import MeasuredBrdf

HEADER = "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z"


def _samples(n=500, c=3, seed=0):
    rng = np.random.default_rng(seed)
    wi = uniform_hemisphere(n, rng)
    wo = uniform_hemisphere(n, rng)
    values = rng.lognormal(-1.0, 2.0, (n, c)) * rng.choice([1.0, -1e-3], (n, c), p=[0.98, 0.02])
    weights = rng.random(n) * 3.0
    return wi, wo, values, weights


def _write(tmp_path, text, name="s.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


# --- round trips ------------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_rgb_round_trip_is_exact(tmp_path, ext):
    wi, wo, values, weights = _samples()
    p = write_scattered(tmp_path / f"a{ext}", wi, wo, values, ("R", "G", "B"), weights)
    b = read_measurement(p)
    assert b.source.format == ext[1:]
    assert np.array_equal(b.wi, wi) and np.array_equal(b.wo, wo)
    assert np.array_equal(b.values, values) and np.array_equal(b.weights, weights)
    assert b.channels == ("R", "G", "B") and b.valid.all()
    assert b.negative_count > 0  # negative noise is kept as measured


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_single_channel_round_trip_and_default_weights(tmp_path, ext):
    wi, wo, values, _ = _samples(c=1)
    p = write_scattered(tmp_path / f"a{ext}", wi, wo, values, ("Y",))
    b = read_measurement(p)
    assert b.channels == ("Y",) and np.array_equal(b.values, values)
    assert np.all(b.weights == 1.0)


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_output_is_deterministic(tmp_path, ext):
    wi, wo, values, weights = _samples()
    a = write_scattered(tmp_path / f"a{ext}", wi, wo, values, ("R", "G", "B"), weights).read_bytes()
    b = write_scattered(tmp_path / f"b{ext}", wi, wo, values, ("R", "G", "B"), weights).read_bytes()
    assert a == b
    assert not list(tmp_path.glob(".*.tmp*"))  # atomic writes leave no temporaries


def test_csv_layout(tmp_path):
    p = write_scattered(tmp_path / "a.csv", [[0.0, 0.0, 1.0]], [[0.6, 0.0, 0.8]], [[0.1, 0.25, 1e-300]],
                        ("R", "G", "B"), [2.0])
    assert p.read_text() == f"# written by usdbrdf\n{HEADER},r,g,b,weight\n0.0,0.0,1.0,0.6,0.0,0.8,0.1,0.25,1e-300,2.0\n"


def test_measurement_registry_writes_valid_samples_and_npz_keeps_metadata(tmp_path):
    wi, wo, values, weights = _samples(c=4)
    valid = np.ones(len(values), dtype=bool)
    valid[::7] = False
    values[~valid] = np.nan
    brdf = MeasuredBrdf(wi, wo, values, weights, valid, channels=("a", "b", "c", "d"), color_space="acescg",
                        isotropic=True)
    p = write_measurement(brdf, tmp_path / "m.npz")
    b = read_measurement(p)
    assert b.count == valid.sum()
    assert np.array_equal(b.values, values[valid]) and np.array_equal(b.wi, wi[valid])
    assert b.channels == ("a", "b", "c", "d") and b.color_space == "acescg" and b.isotropic
    with pytest.raises(InputError, match="cannot write channels"):
        write_measurement(brdf, tmp_path / "m.csv")
    assert find_format(tmp_path / "x.csv").name == "csv"


def test_csv_reader_options_and_header_freedom(tmp_path):
    text = ("# comment line\n\nWO_X, wo_y ,wo_z,VALUE,wi_x,wi_y,wi_z\n"
            "0,0,1,0.5,0.6,0,0.8\n\n0,0.6,0.8,0.25,0,0,1\n")
    b = read_measurement(_write(tmp_path, text), color_space="acescg", isotropic=True)
    assert b.wi.tolist() == [[0.6, 0.0, 0.8], [0.0, 0.0, 1.0]]
    assert b.wo.tolist() == [[0.0, 0.0, 1.0], [0.0, 0.6, 0.8]]
    assert b.values[:, 0].tolist() == [0.5, 0.25]
    assert b.color_space == "acescg" and b.isotropic
    with pytest.raises(InputError, match="colour space"):
        read_measurement(tmp_path / "s.csv", color_space="sRGB-gamma")


def test_directions_are_normalised_and_tiny_dips_lifted(tmp_path):
    text = f"{HEADER},value\n0,0,2,3,0,4,1\n1,0,-1e-9,0,0,1,1\n"
    b = read_measurement(_write(tmp_path, text))
    assert b.wi[0].tolist() == [0.0, 0.0, 1.0]
    assert b.wo[0] == pytest.approx([0.6, 0.0, 0.8], abs=1e-15)
    assert b.wi[1].tolist() == [1.0, 0.0, 0.0]


# --- spectral ---------------------------------------------------------------------------


def _spectrum(wl, a):
    """An analytic reflectance-like spectrum: a smooth bump scaled per sample."""
    return a[:, None] * (0.5 + 0.4 * np.sin((wl[None, :] - 380.0) / 70.0))


def _colour_rgb(wl, spectrum):
    colour = pytest.importorskip("colour")
    import warnings

    sd = colour.SpectralDistribution(dict(zip(wl.tolist(), spectrum.tolist())))
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xyz = colour.sd_to_XYZ(sd, cmfs, colour.SDS_ILLUMINANTS["D65"], method="Integration") / 100.0
    white = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    return colour.XYZ_to_RGB(xyz, "Linear Rec.709 (sRGB)", illuminant=white,
                             chromatic_adaptation_transform="Bradford")


def test_spectral_csv_matches_direct_colour_science(tmp_path):
    wl = np.arange(380.0, 781.0, 10.0)
    wi, wo, _, _ = _samples(n=6)
    a = np.array([1.0, 0.5, 2.0, 0.1, 3.0, 0.7])
    spectra = _spectrum(wl, a)
    names = ",".join(f"s{int(w)}" for w in wl)
    rows = "".join(",".join(map(repr, r)) + "\n" for r in np.concatenate([wi, wo, spectra], axis=1).tolist())
    b = read_measurement(_write(tmp_path, f"{HEADER},{names}\n{rows}"))
    assert b.channels == ("R", "G", "B") and b.color_space == "lin_rec709"
    for i in range(len(a)):
        ref = _colour_rgb(wl, spectra[i])
        assert np.allclose(b.values[i], ref, atol=3e-4 * a[i]), (b.values[i], ref)
    assert np.array_equal(b.source.extra["spectral_wavelengths_nm"], wl)


def test_spectral_npz_matches_csv(tmp_path):
    wl = np.arange(400.0, 701.0, 20.0)
    wi, wo, _, _ = _samples(n=20)
    spectra = _spectrum(wl, np.linspace(0.1, 2.0, 20))
    np.savez(tmp_path / "s.npz", wi=wi, wo=wo, f=spectra, wavelengths=wl)
    names = ",".join(f"s{int(w)}" for w in wl)
    rows = "".join(",".join(map(repr, r)) + "\n" for r in np.concatenate([wi, wo, spectra], axis=1).tolist())
    from_csv = read_measurement(_write(tmp_path, f"{HEADER},{names}\n{rows}"))
    from_npz = read_measurement(tmp_path / "s.npz")
    assert np.allclose(from_npz.values, from_csv.values, rtol=1e-14, atol=0)
    const = np.ones((20, wl.size))
    np.savez(tmp_path / "w.npz", wi=wi, wo=wo, f=const, wavelengths=wl)
    assert np.allclose(read_measurement(tmp_path / "w.npz").values, 1.0, atol=1e-9)  # white stays white


# --- bad CSV ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, where, match",
    [
        (f"{HEADER},value\n0,0,1,0,0,1,1\n0,0,0,0,0,1,1\n", "line 3", "wi is a zero-length vector"),
        (f"{HEADER},value\n0,0,1,nan,0,1,1\n", "line 2", "wo has a NaN or infinite"),
        (f"{HEADER},value\n0,0,1,0,0,1,1\n0,0,1,0.5,0,-0.5,1\n", "line 3", "wo points below the horizon"),
        (f"{HEADER},value\n0,0,1,0,0,1\n", "line 2", "expected 7 comma-separated fields .*found 6"),
        (f"{HEADER},value\n0,0,1,0,0,1,x1\n", "line 2", "column value: 'x1' is not a number"),
        (f"{HEADER},value\n0,0,1,0,0,1,\n", "line 2", "column value: '' is not a number"),
        (f"{HEADER},value\n0,0,1,0,0,1,inf\n", "line 2", "NaN or infinite value"),
        (f"{HEADER},value,weight\n0,0,1,0,0,1,1,-2\n", "line 2", "weight -2.0 is not a finite number"),
        ("wi_x,wi_y,wi_z,wo_x,wo_y,value\n0,0,1,0,0,1\n", "line 1", "missing column.*wo_z"),
        (f"{HEADER},value,colour\n0,0,1,0,0,1,1,2\n", "line 1", "unknown column.*colour"),
        (f"{HEADER},r,g,value\n0,0,1,0,0,1,1,2,3\n", "line 1", "mixed value columns"),
        (f"{HEADER},r,g\n0,0,1,0,0,1,1,2\n", "line 1", "only r, g of the r, g, b"),
        (f"{HEADER}\n0,0,1,0,0,1\n", "line 1", "no value columns"),
        (f"{HEADER},value,value\n0,0,1,0,0,1,1,1\n", "line 1", "appears twice"),
        (f"{HEADER},value\n", "end of file", "no data rows"),
        ("", "line 1", "empty file"),
    ],
)
def test_bad_csv_names_the_line(tmp_path, text, where, match):
    p = _write(tmp_path, text)
    with pytest.raises(BrdfFormatError, match=match) as info:
        read_measurement(p)
    assert info.value.where == where
    assert info.value.path == str(p)


def test_slight_dip_is_accepted_but_larger_one_refused(tmp_path):
    ok = read_measurement(_write(tmp_path, f"{HEADER},value\n0,0,1,1,0,-5e-7,1\n"))
    assert ok.wo[0, 2] == 0.0 and np.linalg.norm(ok.wo[0]) == pytest.approx(1.0)
    with pytest.raises(BrdfFormatError, match="below the horizon"):
        read_measurement(_write(tmp_path, f"{HEADER},value\n0,0,1,1,0,-1e-4,1\n", "b.csv"))


# --- bad NPZ ----------------------------------------------------------------------------


def test_bad_npz(tmp_path):
    wi, wo, values, _ = _samples(n=10)
    cases = [
        (dict(wi=wi, f=values), "missing array 'wo'"),
        (dict(wi=wi, wo=wo[:5], f=values), "shape"),
        (dict(wi=wi, wo=wo, f=values, extra=values), "unknown array"),
        (dict(wi=wi, wo=wo, f=np.ones((10, 4))), "give their names"),
        (dict(wi=wi, wo=wo, f=values, weight=-np.ones(10)), "weight"),
        (dict(wi=wi, wo=wo, f=values, channels=np.array(["R", "G"])), "2 channel names"),
        (dict(wi=wi, wo=wo, f=np.ones((10, 5)), wavelengths=np.arange(4.0)), "wavelengths has 4"),
        (dict(wi=np.where(np.arange(10)[:, None] == 3, 0.0, wi), wo=wo, f=values), "zero-length"),
    ]
    for i, (arrays, match) in enumerate(cases):
        p = tmp_path / f"bad{i}.npz"
        np.savez(p, **arrays)
        with pytest.raises(BrdfFormatError, match=match) as info:
            read_measurement(p)
        if match == "zero-length":
            assert info.value.where == "row 3"
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(BrdfFormatError, match="not a readable NPZ"):
        read_measurement(p)


# --- direction pairs and the writer's own checks ----------------------------------------


def test_read_direction_pairs(tmp_path):
    wi, wo, values, _ = _samples(n=30)
    p = write_scattered(tmp_path / "full.csv", wi, wo, values, ("R", "G", "B"))
    got_wi, got_wo = read_direction_pairs(p)
    assert np.array_equal(got_wi, wi) and np.array_equal(got_wo, wo)
    pairs = _write(tmp_path, f"{HEADER}\n0,0,1,0,0,1\n0,0,3,4,0,3\n", "pairs.csv")
    got_wi, got_wo = read_direction_pairs(pairs)
    assert got_wi.tolist() == [[0, 0, 1], [0, 0, 1]] and got_wo[1].tolist() == pytest.approx([0.8, 0, 0.6])
    np.savez(tmp_path / "pairs.npz", wi=wi, wo=wo)
    assert np.array_equal(read_direction_pairs(tmp_path / "pairs.npz")[1], wo)
    bad = _write(tmp_path, f"{HEADER}\n0,0,1,0,0,1\n0,0,1,0,0,-1\n", "bad.csv")
    with pytest.raises(BrdfFormatError, match="below the horizon") as info:
        read_direction_pairs(bad)
    assert info.value.where == "line 3"


def test_writer_refuses_bad_input(tmp_path):
    wi, wo, values, _ = _samples(n=4)
    values[1, 0] = math.nan
    with pytest.raises(InputError, match="NaN"):
        write_scattered(tmp_path / "a.csv", wi, wo, values, ("R", "G", "B"))
    with pytest.raises(InputError, match="channel"):
        write_scattered(tmp_path / "a.csv", wi, wo, np.ones((4, 2)), ("R", "G", "B"))
    with pytest.raises(InputError, match=".csv or .npz"):
        write_scattered(tmp_path / "a.txt", wi, wo, np.ones((4, 1)), ("Y",))
    assert not (tmp_path / "a.csv").exists()


def test_a_csv_takes_isotropy_from_its_plane_of_incidence(tmp_path):
    """A CSV cannot say whether the material is isotropic: incidences all in one plane (an in-plane goniometer
    run, here at φ_i = 0 and π, which is the same plane) read as isotropic, incidences over azimuths as
    anisotropic; an explicit option wins."""
    from usdbrdf.formats.scattered import read_scattered_csv

    theta = np.radians([10.0, 30.0, 50.0, 70.0])
    inplane = np.stack([np.sin(theta) * np.array([1, -1, 1, -1]), np.zeros(4), np.cos(theta)], axis=-1)
    wo = uniform_hemisphere(4, 3)
    for name, wi, expected in (("plane", inplane, True), ("spread", uniform_hemisphere(4, 9), False)):
        path = write_scattered(tmp_path / f"{name}.csv", wi, wo, np.full((4, 1), 0.3), ("Y",))
        brdf = read_scattered_csv(path)
        assert brdf.isotropic is expected and "isotropy" in brdf.source.extra
        assert read_scattered_csv(path, isotropic=not expected).isotropic is (not expected)
