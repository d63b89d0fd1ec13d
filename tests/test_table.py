"""The residual table lobe (usdbrdf.factor.table): its atlas, its lookup, its fill and its assets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usdbrdf import geometry as g
from usdbrdf.factor import Factorization, get_layout
from usdbrdf.factor.sampling import render_pairs
from usdbrdf.factor.table import (TABLE_COLUMNS, TABLE_OFFSET, TABLE_RESOLUTION, TABLE_SHAPE, cell_directions,
                                  cell_means, fitted_ratio_table, ratio_table, table_coordinates, table_lookup)

NU, NV, NW = TABLE_SHAPE


def _atlas_of(fn) -> np.ndarray:
    """An atlas whose texel holds fn(u, v, w) (..., C) at its cell's centre, written from the documented tiling."""
    j, i = np.meshgrid(np.arange(TABLE_RESOLUTION), np.arange(TABLE_RESOLUTION), indexing="ij")
    k = (j // NV) * TABLE_COLUMNS + i // NU
    return fn(((i % NU) + 0.5) / NU, ((j % NV) + 0.5) / NV, (k + 0.5) / NW)


def _multilinear(u, v, w):
    return np.stack([1 + 2 * u - v + 0.5 * w, 3 * u * v * w - w, -0.25 + u * w], axis=-1)


def test_coordinates_are_the_documented_angles():
    th, td, pd = 0.4, 0.7, 2.5
    wi, wo = g.from_rusinkiewicz(np.array([th]), np.array([1.1]), np.array([td]), np.array([pd]))
    assert np.allclose(table_coordinates(wi, wo), [[math.sqrt(th / (math.pi / 2)), td / (math.pi / 2), pd / math.pi]])
    wi2, wo2 = g.from_rusinkiewicz(np.array([th]), np.array([1.1]), np.array([td]), np.array([-pd]))
    assert np.allclose(table_coordinates(wi2, wo2), table_coordinates(wi, wo))  # |φ_d|: the mirror pair


def test_lookup_reproduces_a_multilinear_function_exactly():
    # trilinear interpolation is exact for functions linear in each of u, v, w between the cell centres
    atlas = _atlas_of(_multilinear)
    rng = np.random.default_rng(3)
    lo = 0.5 / np.array(TABLE_SHAPE)
    uvw = lo + rng.random((5000, 3)) * (1 - 2 * lo)
    assert np.allclose(table_lookup(atlas, uvw), _multilinear(*uvw.T), atol=1e-12)
    # outside the centres it holds the border cells' values (clamped, like CLAMP_TO_EDGE)
    edge = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    assert np.allclose(table_lookup(atlas, edge), _multilinear(*np.array([lo, 1 - lo]).T), atol=1e-12)


def test_cell_means_of_the_coordinates_are_each_cells_centre():
    # the cell mean of a linear function is its value at the centre; the first column along u and the first
    # row along v hold the mean over w (φ_d undefined there), i.e. w = 0.5
    atlas, ok = cell_means(table_coordinates, 3)
    expected = _atlas_of(lambda u, v, w: np.stack([u, v, w], axis=-1))
    j, i = np.meshgrid(np.arange(TABLE_RESOLUTION), np.arange(TABLE_RESOLUTION), indexing="ij")
    degenerate = (i % NU == 0) | (j % NV == 0)
    above = np.ones(atlas.shape[:2], dtype=bool)  # cells whose every sub-cell point is above the horizon
    for offset in np.array(np.meshgrid([0.25, 0.75], [0.25, 0.75], [0.25, 0.75])).reshape(3, -1).T:
        wi, wo = cell_directions(tuple(offset))
        above &= (wi[..., 2] > 1e-6) & (wo[..., 2] > 1e-6)
    inside = above & ~degenerate
    assert inside.sum() > 0.4 * atlas.shape[0] * atlas.shape[1] and np.all(ok[above])
    assert np.allclose(atlas[inside], expected[inside], atol=1e-9)
    assert np.allclose(atlas[degenerate][:, 2], 0.5, atol=1e-9)


def _model(wi, wo):
    return np.stack([wi[:, 2], wo[:, 2], wi[:, 0] * 0 + 0.3], axis=-1)


def test_ratio_of_the_model_to_itself_is_one_and_reproduces_the_reference_at_the_cells():
    ratio, eps = ratio_table(_model, _model, 3)
    assert np.allclose(ratio, 1.0, atol=1e-12)
    reference = lambda wi, wo: 3.0 * _model(wi, wo) ** 2 + 0.05  # noqa: E731
    ratio, eps = ratio_table(reference, _model, 3)
    ref, ok = cell_means(reference, 3)
    fit, _ = cell_means(_model, 3)
    assert eps.shape == (3,) and np.all(eps == eps[0])
    assert eps[0] == pytest.approx(TABLE_OFFSET * np.median(ref[ok].mean(axis=-1)))
    assert np.allclose((fit + eps) * ratio - eps, ref, rtol=1e-12, atol=1e-12)


def _gonio_run(count: int, seed: int):
    """Pairs spread over both hemispheres, above the horizon (scattered, like a goniometer's)."""
    wi, wo, _ = render_pairs(count, seed, 0.5)
    return wi, wo


def test_a_fitted_table_of_a_smooth_ratio_reproduces_it_where_the_samples_are():
    # f = F · g with g smooth in (u, v, w): the fitted ratio, offset by ε as the term renders, is g where the
    # samples lie (within the smoothness' pull), checked at other pairs than those fitted
    def model(wi, wo):
        return np.stack([0.3 + wi[:, 2] * wo[:, 2], 0.2 + 0 * wi[:, 2], 0.5 + 0.2 * wo[:, 2]], axis=-1)

    def ratio(wi, wo):
        u, v, w = table_coordinates(wi, wo).T
        return np.stack([np.exp(0.6 * u - 0.4 * v), 1.5 + 0 * u, 1.0 + 0.3 * w], axis=-1)

    wi, wo = _gonio_run(40_000, 1)
    values = model(wi, wo) * ratio(wi, wo)
    atlas, eps = fitted_ratio_table(wi, wo, values, np.ones(len(wi)), model, 3)
    twi, two = _gonio_run(2_000, 2)
    uvw = table_coordinates(twi, two)
    inner = np.all((uvw > 0.1) & (uvw < 0.9), axis=1)
    rendered = (model(twi, two) + eps) * table_lookup(atlas, uvw) - eps
    truth = model(twi, two) * ratio(twi, two)
    rel = np.abs(rendered[inner] / truth[inner] - 1.0)
    assert np.median(rel) < 0.01 and np.quantile(rel, 0.95) < 0.05



def test_between_sparse_samples_the_curvature_carries_a_smooth_ratio_where_a_first_difference_draws_spikes():
    # 1,500 pairs for the table's 12,544 cells: most cells hold no sample. ln g a bowl (a positive Laplacian):
    # the bending penalty fills the cells between samples smoothly, while a first difference alone (a
    # membrane) is harmonic between them and sags below the bowl: dips between samples, spikes at them, the
    # mottling of a sparse run.
    def model(wi, wo):
        return np.ones((len(wi), 3))

    def ratio(wi, wo):
        u, v, w = table_coordinates(wi, wo).T
        bowl = 2.0 * (u - 0.5) ** 2 + 2.0 * (v - 0.5) ** 2 + (w - 0.5) ** 2
        return np.repeat(np.exp(bowl)[:, None], 3, axis=1)

    wi, wo = _gonio_run(1_500, 4)
    twi, two = _gonio_run(2_000, 5)
    uvw = table_coordinates(twi, two)
    inner = np.all((uvw > 0.1) & (uvw < 0.9), axis=1)
    truth = ratio(twi, two)[inner]
    errors = {}
    for name, kwargs in {"curvature": {"smoothness": 0.0, "curvature": 1e-5},
                         "membrane": {"smoothness": 1e-5, "curvature": 0.0}}.items():
        atlas, eps = fitted_ratio_table(wi, wo, ratio(wi, wo), np.ones(len(wi)), model, 3, ridge=1e-7, **kwargs)
        rendered = (1.0 + eps) * table_lookup(atlas, uvw[inner]) - eps
        errors[name] = float(np.median(np.abs(rendered / truth - 1.0)))
    assert errors["curvature"] < 0.005, errors
    assert errors["membrane"] > 2 * errors["curvature"], errors

def test_a_fitted_table_is_one_where_no_sample_speaks():
    # samples only at θ_d < 30°: cells far beyond keep the factors alone (ratio 1), cells among them follow them;
    # a ridge as strong as the smoothness lets the samples' pull fade within about a cell
    def model(wi, wo):
        return np.ones((len(wi), 3))

    wi, wo = _gonio_run(20_000, 3)
    near = table_coordinates(wi, wo)[:, 1] < 1 / 3
    atlas, eps = fitted_ratio_table(wi[near], wo[near], 2.0 * np.ones((int(near.sum()), 3)),
                                    np.ones(int(near.sum())), model, 3, smoothness=1e-5, ridge=1e-5)
    uvw = np.array([[0.5, 0.1, 0.5], [0.5, 0.95, 0.5]])
    looked = table_lookup(atlas, uvw)
    assert np.allclose((1.0 + eps) * looked[0] - eps, 2.0, rtol=0.02)  # the samples' value, as rendered
    assert np.allclose(looked[1], 1.0, rtol=0.05)  # the factors' own
    # the first column along u and the first row along v are one value for every w (φ_d is not seen there)
    cells = atlas.reshape(TABLE_RESOLUTION // NV, NV, TABLE_COLUMNS, NU, 3)
    assert np.ptp(cells[:, :, :, 0, :], axis=(0, 2)).max() == 0.0
    assert np.ptp(cells[:, 0, :, :, :], axis=(0, 1)).max() == 0.0


def test_a_table_on_flat_factors_renders_the_reference_between_the_cell_centres():
    """f = 0.2 + u + 0.5 v + 0.3 w is linear in the table's coordinates: its cell means are its values at the
    centres and trilinear interpolation between centres is exact, so flat factors plus the ratio table give f
    back (to half-float rounding of M) anywhere between the centres (away from the first u column and v row,
    which hold their mean over w)."""
    from usdbrdf.factor.lobes import flat_factors, with_residual_table
    from usdbrdf.samples import MeasuredBrdf

    def linear(wi, wo):
        u, v, w = np.moveaxis(table_coordinates(wi, wo), -1, 0)
        return np.stack([0.2 + u + 0.5 * v + 0.3 * w, 0.4 + 0 * u, 1.0 - 0.5 * v], axis=-1)

    wi, wo = render_pairs(8, seed=2)[:2]
    brdf = MeasuredBrdf(wi=wi, wo=wo, values=linear(wi, wo), weights=np.ones(len(wi)),
                        valid=(wi[:, 2] > 0) & (wo[:, 2] > 0), evaluator=linear)
    like = Factorization(layout=get_layout("pgp", 4), textures={"p": np.ones((4, 4, 3)), "g": np.ones((4, 4, 3))},
                         scale=np.ones(3), diagnostics={"render_eps": 0.01})
    flat = flat_factors(like, brdf)
    assert flat.layout.name == "pgp" and flat.layout.resolution == 2
    assert np.allclose(flat.scale, np.median(brdf.values, axis=0))
    tabled = with_residual_table(flat, brdf, brdf, projection="rusinkiewicz_table")
    assert tabled.layout.name == "pgp+t" and tabled.texture_bytes("half") == (2 * 2 * 2 + TABLE_RESOLUTION ** 2) * 6
    rng = np.random.default_rng(3)
    uvw = np.stack([rng.uniform(1.5 / NU, 1 - 0.5 / NU, 4000), rng.uniform(1.5 / NV, 1 - 0.5 / NV, 4000),
                    rng.uniform(0.5 / NW, 1 - 0.5 / NW, 4000)], axis=-1)
    th, td, pd = uvw[:, 0] ** 2 * (math.pi / 2), uvw[:, 1] * (math.pi / 2), uvw[:, 2] * math.pi
    wi, wo = g.from_rusinkiewicz(th, np.zeros(len(th)), td, pd)
    # cells (and their neighbours) wholly above the horizon, θ_h + θ_d < π/2 at their far corner: their means
    # count every point
    above = ((uvw[:, 0] + 1.0 / NU) ** 2 + uvw[:, 1] + 1.0 / NV) < 1.0
    got, want = tabled.evaluate(wi[above], wo[above]), linear(wi[above], wo[above])
    assert above.sum() > 1000
    assert np.allclose(got, want, rtol=2e-3, atol=1e-6)


def test_table_layouts_are_signed_additive_and_keep_their_size():
    for name in ("d+pgep+t", "d+pgp+t", "pgp+t", "d+pgep+tw", "d+pgp+tw", "pgp+tw"):
        lay = get_layout(name, 16)
        assert lay.table_textures == ("t",)
        assert lay.texture("t").resolution in (TABLE_RESOLUTION, 128) and lay.resolution == 16
        assert not lay.is_reciprocal
    from usdbrdf.errors import InputError
    from usdbrdf.factor import Layout, Term, TextureSpec

    with pytest.raises(InputError, match="additive lobe, not a factor"):
        Layout("bad", (TextureSpec("t", TABLE_RESOLUTION),), (Term("t", "rusinkiewicz_table"),))
    with pytest.raises(InputError, match="must be 112²"):
        get_layout("pgp").with_additive("t", "rusinkiewicz_table", 64)


def test_the_table_term_is_the_offset_ratio_clamped_at_zero():
    lay = get_layout("pgp+t", 4)

    def fac(m, eps):
        return Factorization(layout=lay, textures={"p": np.ones((4, 4, 1)), "g": np.full((4, 4, 1), 0.5),
                                                    "t": np.full((TABLE_RESOLUTION, TABLE_RESOLUTION, 1), m)},
                             scale=np.ones(1), channels=("Y",), additive_scale={"t": np.full(1, eps)})

    wi, wo = render_pairs(100, seed=1)[:2]
    assert np.allclose(fac(2.0, 0.25).evaluate(wi, wo), (0.5 + 0.25) * 2.0 - 0.25)
    assert np.all(fac(0.1, 1.0).evaluate(wi, wo) == 0.0)  # (0.5 + 1) * 0.1 - 1 < 0


@pytest.mark.slow
def test_asset_round_trip_keeps_the_ratio_and_its_offset(tmp_path):
    import usdbrdf.usd as uu

    lay = get_layout("pgp+t", 8)
    rng = np.random.default_rng(0)
    atlas = np.exp(rng.normal(0.0, 1.0, (TABLE_RESOLUTION, TABLE_RESOLUTION, 3)))
    eps = np.array([0.02, 0.03, 0.05])
    fac = Factorization(layout=lay, textures={"p": 0.5 + rng.random((8, 8, 3)), "g": 0.5 + rng.random((8, 8, 3)),
                                               "t": atlas}, scale=np.ones(3), additive_scale={"t": eps})
    uu.write_material_asset(fac, tmp_path / "a", name="signed")
    back = uu.read_material_asset(next((tmp_path / "a").glob("*.usda")))
    assert back.layout.name == "pgp+t" and back.layout.texture("t").fixed
    assert np.allclose(back.additive_scale["t"], eps, rtol=1e-6)  # ε stands in the term's scale, M as it is
    assert np.allclose(back.textures["t"], atlas, rtol=1e-3)
    wi, wo = render_pairs(2000, seed=4)[:2]
    a, b = fac.evaluate(wi, wo), back.evaluate(wi, wo)
    assert np.max(np.abs(a - b)) <= 2e-3 * np.max(a)  # half-float texels


def test_the_glsl_table_shapes_are_the_python_ones():
    import re

    from usdbrdf.factor.table import TABLES
    from usdbrdf.usd import shader

    src = shader.glsl_source()
    body = src[src.index("vec4 usdbrdf_table_shape(int code)"):]
    body = body[: body.index("}")]
    found = {m[0]: tuple(float(x) for x in m[1].split(",")) for m in
             re.findall(r"code == USDBRDF_PROJ_(\w+)\) return vec4\(([^)]*)\)", body)}
    default = tuple(float(x) for x in re.search(r"\n    return vec4\(([^)]*)\)", body).group(1).split(","))
    for name, shape in TABLES.items():
        got = found.get(name.upper(), default)
        assert got == (shape.nu, shape.nv, shape.nw, shape.columns), name
    assert set(found) | {"RUSINKIEWICZ_TABLE"} == {n.upper() for n in TABLES}


def test_the_phi_d_table_has_its_own_atlas():
    from usdbrdf.factor.table import TABLES

    shape = TABLES["rusinkiewicz_table_w"]
    lay = get_layout("d+pgp+tw", 16)
    assert lay.texture("t").resolution == shape.resolution == 128 and shape.cells == (32, 16, 32)
    atlas = _multilinear_atlas(shape)
    rng = np.random.default_rng(5)
    lo = 0.5 / np.array(shape.cells)
    uvw = lo + rng.random((2000, 3)) * (1 - 2 * lo)
    assert np.allclose(table_lookup(atlas, uvw, "rusinkiewicz_table_w"), _multilinear(*uvw.T), atol=1e-12)


def _multilinear_atlas(shape):
    j, i = np.meshgrid(np.arange(shape.resolution), np.arange(shape.resolution), indexing="ij")
    k = (j // shape.nv) * shape.columns + i // shape.nu
    return _multilinear(((i % shape.nu) + 0.5) / shape.nu, ((j % shape.nv) + 0.5) / shape.nv, (k + 0.5) / shape.nw)
