"""The probe render that judges fits (usdbrdf.verify.probe), the judge in fit/auto, the diffuse start and
the two-stage log solve of e(θ_h, φ_d)."""

import math

import numpy as np
import pytest

from usdbrdf import geometry as g
from usdbrdf.analytic import Lambert, as_measurement
from usdbrdf.factor.layouts import get_layout
from usdbrdf.factor.lobes import (AUTO_REFINE_MAXITER, AUTO_REFINE_SAMPLES, DIFFUSE_QUANTILE, _staged_solve, auto_material, diffuse_map, fit_material,
                                  held_out_samples)
from usdbrdf.factor.model import Factorization
from usdbrdf.factor.projections import get_projection
from usdbrdf.factor.sampling import render_pairs
from usdbrdf.metrics import render_rmse, render_weights
from usdbrdf.verify.probe import Probe, sphere_gbuffer
from usdbrdf.verify.scene import default_lights

# --- the probe's scene --------------------------------------------------------------------------


def test_sphere_gbuffer_matches_the_framing_camera_in_closed_form():
    size = 200
    gbuf, eye = sphere_gbuffer(size)
    # camera at 1 / (0.9 sin 15°) on +Z; the sphere's silhouette subtends asin(1 / dist)
    dist = 1.0 / (0.9 * math.sin(math.radians(15.0)))
    assert np.allclose(eye, [0.0, 0.0, dist])
    r_px = math.tan(math.asin(1.0 / dist)) / math.tan(math.radians(15.0)) * size / 2
    assert gbuf.covered.sum() == pytest.approx(math.pi * r_px ** 2, rel=0.01)
    # every hit lies on the unit sphere with its normal = position, tangent ⟂ normal and along the parallel
    p, n, t = gbuf.position[gbuf.covered], gbuf.normal[gbuf.covered], gbuf.tangent[gbuf.covered]
    assert np.allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-9) and np.allclose(n, p)
    assert np.allclose(np.einsum("ij,ij->i", t, n), 0.0, atol=1e-9) and np.allclose(t[:, 1], 0.0)
    # the centre pixel faces the camera; row 0 is the top of the image (+Y)
    c = size // 2
    assert np.allclose(gbuf.normal[c, c], [0, 0, 1], atol=0.02)
    assert gbuf.position[gbuf.covered.any(axis=1).argmax(), c, 1] > 0.9


def test_probe_shades_lambert_in_closed_form():
    """Lambert ρ/π under the default rig: radiance = Σ ρ/π cosθ_i I / r² at each sphere point."""
    rho = np.array([0.6, 0.4, 0.2])
    probe = Probe(lambda wi, wo: np.broadcast_to(rho / math.pi, (len(wi), 3)), size=64)
    p = probe.gbuf.position[probe.mask]
    expected = np.zeros((len(p), 3))
    for light in default_lights():
        d = np.asarray(light.position) - p
        r2 = np.einsum("ij,ij->i", d, d)
        cos = np.clip(np.einsum("ij,ij->i", d / np.sqrt(r2)[:, None], p), 0.0, None)
        expected += (rho / math.pi)[None, :] * (cos * light.intensity[0] / r2)[:, None]
    assert np.allclose(probe.reference[probe.mask], expected, rtol=1e-9, atol=1e-12)
    # the probe's FLIP: 0 against itself, clearly positive for a 30 % darker material
    assert probe.flip(lambda wi, wo: np.broadcast_to(rho / math.pi, (len(wi), 3))) == 0.0
    assert probe.flip(lambda wi, wo: np.broadcast_to(0.7 * rho / math.pi, (len(wi), 3))) > 0.1


def test_flip_exposures_reproduce_flips_own_bracket_and_are_bounded():
    """``exposures`` = FLIP's own count gives FLIP's own map; fewer exposures of the same range differ little."""
    import flip_evaluator

    from usdbrdf.verify.compare import flip

    rng = np.random.default_rng(3)
    ref = np.exp(rng.normal(-3.0, 2.5, size=(48, 48, 3)))  # an HDR image spanning many stops
    test = ref * np.exp(rng.normal(0.0, 0.2, size=ref.shape))
    err, mean = flip(ref, test)
    _, _, used = flip_evaluator.evaluate(ref.astype(np.float32), test.astype(np.float32), "HDR", applyMagma=False,
                                         computeMeanError=False)
    own = int(used["numExposures"])
    assert own > 8
    err_own, mean_own = flip(ref, test, exposures=own)
    assert np.array_equal(err, err_own) and mean == mean_own
    _, mean8 = flip(ref, test, exposures=8)
    assert mean8 != mean and abs(mean8 - mean) < 0.1 * mean
    with pytest.raises(ValueError, match="exposures"):
        flip(ref, test, exposures=1)


def test_probe_agrees_with_the_verifier_gbuffer(tmp_path):
    """The analytic sphere against the verifier's rasterised mesh of the same default scene."""
    pytest.importorskip("moderngl")
    from usdbrdf.verify.gl import create_context
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.scene import default_scene

    try:
        create_context().release()
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"no headless OpenGL context: {exc}")
    import usdbrdf.usd  # noqa: F401  (registers the schema before any stage is opened)
    from pxr import Usd, UsdShade

    stage = Usd.Stage.CreateInMemory()
    UsdShade.Material.Define(stage, "/m")
    scene = default_scene(stage, tmp_path / "m.usda", "/m")
    renderer = Renderer(scene, {p: MaterialGpu(None, PreviewGgx.from_inputs({}), None) for p in scene.materials}, 96)
    try:
        gl_gbuf = renderer.gbuffer()
    finally:
        renderer.release()
        renderer.ctx.release()
    gbuf, eye = sphere_gbuffer(96)
    assert np.allclose(scene.camera.eye, eye)
    assert (gl_gbuf.covered == gbuf.covered).mean() > 0.995
    both = gl_gbuf.covered & gbuf.covered
    n_gl = gl_gbuf.normal[both] / np.linalg.norm(gl_gbuf.normal[both], axis=1, keepdims=True)
    assert np.median(np.einsum("ij,ij->i", n_gl, gbuf.normal[both])) > 0.9999


# --- the judge ------------------------------------------------------------------------------------


def _lambert_measurement():
    wi, wo = render_pairs(16, seed=0)[:2]
    return as_measurement(Lambert(albedo=(0.5, 0.4, 0.3)), wi, wo, source_name="lambert")


@pytest.mark.slow
def test_auto_follows_its_judge_and_refines_only_the_best_starts():
    brdf = _lambert_measurement()
    picked = []

    def judge(fact):  # prefers pgp whatever the errors say
        picked.append(fact.layout.name)
        return 0.0 if fact.layout.name == "pgp" else 1.0

    judge.name = "test judge"
    fact = auto_material(brdf, 100_000, [("d+pgp", 8), ("pgp", 8), ("d+pgp+g", 8)], refine=True, samples=6000,
                         judge=judge)
    assert fact.layout.name == "pgp"
    auto = fact.diagnostics["auto"]
    assert auto["error"] == "test judge"
    rows = {r["layout"]: r for r in auto["candidates"]}
    assert rows["pgp"]["error"] == 0.0 and rows["d+pgp"]["error"] == 1.0
    # AUTO_REFINED = 1: the richest (d+pgp+g, most bytes) is refined, not the best start; the judge's pick,
    # an unrefined start, is kept over it
    assert rows["d+pgp+g"]["refined"] and not rows["pgp"]["refined"] and not rows["d+pgp"]["refined"]
    assert rows["d+pgp+g"]["error"] == 1.0
    # the refinement was accepted or refused by the judge: a refusal keeps the start, never a worse score
    richest = fit_material(brdf, "d+pgp+g", 8, refine=True, samples=6000, judge=judge,
                           refine_samples=AUTO_REFINE_SAMPLES, refine_maxiter=AUTO_REFINE_MAXITER)
    info = richest.diagnostics["refine"]
    assert info["accepted_by"] == "judge" and info["accepted"] == (info["judge_after"] < info["judge_before"])


def test_convert_refuses_an_unknown_judge(tmp_path):
    from usdbrdf.convert import convert_measurement
    from usdbrdf.errors import InputError

    with pytest.raises(InputError, match="--judge: expected one of probe, held-out, got 'flip'"):
        convert_measurement(tmp_path / "missing.binary", tmp_path / "out", judge="flip")


# --- the diffuse start and the staged solve --------------------------------------------------------


def test_diffuse_map_reads_a_piecewise_constant_body_exactly():
    """A body constant on each theta_io texel: the map is that constant (the quantile of equal values)."""
    n = 4
    table = np.arange(1, n * n + 1, dtype=np.float64).reshape(n, n) / 10.0

    def body(wi, wo):
        st = np.asarray(get_projection("theta_io")(wi, wo))
        i = np.clip((st[:, 0] * n).astype(int), 0, n - 1)
        j = np.clip((st[:, 1] * n).astype(int), 0, n - 1)
        return np.repeat(table[j, i][:, None], 3, axis=1)

    wi, wo, w = render_pairs(60_000, seed=4)
    from usdbrdf.samples import MeasuredBrdf, SourceInfo

    brdf = MeasuredBrdf(wi=wi, wo=wo, values=body(wi, wo), weights=w, valid=np.ones(len(wi), bool),
                        channels=("R", "G", "B"), source=SourceInfo(format="test", path="body"), isotropic=True)
    out = diffuse_map(brdf, n, np.full(3, 0.05))
    upper = np.triu_indices(n)  # θ_min ≤ θ_max: texels (j ≥ i) that pairs reach
    expected = table.copy()
    # both angles below 22.5°: too few off-specular pairs (θ_h > 30°) of its own, it takes its column's next
    expected[0, 0] = table[1, 0]
    assert np.allclose(out[upper[1], upper[0], 0], expected[upper[1], upper[0]], rtol=1e-12)
    assert 0.0 < DIFFUSE_QUANTILE < 0.5


def test_staged_solve_fits_an_exact_product_at_least_as_well_as_the_plain_solve():
    """f = p(θ_o) g(θ_h, θ_d) p(θ_i) exactly: the first stage fits it as the plain solve does, and e, fitted
    to what is left, only lowers the error; both stages converge in few iterations (no gauge drift)."""
    lay = get_layout("pgp", 16)
    rng = np.random.default_rng(0)
    c = g.texel_centers(16)
    textures = {"p": np.repeat((1.0 + 0.5 * c[..., :1]), 3, axis=2),
                "g": np.repeat(np.exp(-4.0 * c[..., :1] ** 2) + 0.1 * c[..., 1:], 3, axis=2)}
    fit_truth = Factorization(layout=lay, textures=textures, scale=np.ones(3), channels=("R", "G", "B"))
    wi, wo, w = render_pairs(40_000, seed=rng.integers(1 << 30))
    from usdbrdf.samples import MeasuredBrdf, SourceInfo

    truth = MeasuredBrdf(wi=wi, wo=wo, values=fit_truth.evaluate(wi, wo), weights=render_weights(wi, wo, w),
                         valid=np.ones(len(wi), bool), channels=("R", "G", "B"),
                         source=SourceInfo(format="test", path="pgp"), isotropic=True)
    fact = _staged_solve(truth, get_layout("d+pgep", 16).product, 1e-3, "scipy", False, 0)
    assert set(fact.textures) == {"p", "g", "e"}
    from usdbrdf.factor import factorize

    plain = factorize(truth, lay, None, 1e-3, "scipy", rotate_isotropic=False, seed=0)
    err_plain = render_rmse(plain.evaluate(wi, wo), truth.values, wi, truth.weights)
    err_staged = render_rmse(fact.evaluate(wi, wo), truth.values, wi, truth.weights)
    assert err_staged <= err_plain + 1e-6 and err_plain < 0.1
    assert fact.diagnostics["iterations"] < 120
    # the first stage is the plain solve of pgp: with a shared cache the pgp solve after it is that stage's
    # result, equal to a solve of its own
    cache = {}
    _staged_solve(truth, get_layout("d+pgep", 16).product, 1e-3, "scipy", False, 0, cache, ("k",))
    again = _staged_solve(truth, get_layout("d+pgp", 16).product, 1e-3, "scipy", False, 0, cache, ("k",))
    alone = _staged_solve(truth, get_layout("d+pgp", 16).product, 1e-3, "scipy", False, 0)
    assert again.layout.name == "d+pgp:product" and set(again.textures) == {"p", "g"}
    for name in ("p", "g"):
        assert np.array_equal(again.textures[name], alone.textures[name])
        assert np.array_equal(again.textures[name], cache[next(iter(cache))].textures[name])


def test_flip_of_black_and_flat_references_is_defined():
    """FLIP's library ends the process when a reference gives it an empty exposure range (black, or flat):
    ``flip`` scores those too. Identical images score 0, a black test against a lit reference (and the
    reverse) nearly 1, and a flat reference against a test off by 2x far above a test off by 1 %."""
    from usdbrdf.verify.compare import flip

    rng = np.random.default_rng(5)
    black = np.zeros((24, 24, 3))
    flat = np.full((24, 24, 3), 0.4)
    lit = rng.uniform(0.05, 2.0, size=(24, 24, 3))
    assert flip(black, black)[1] == 0.0
    assert flip(flat, flat)[1] == 0.0
    assert flip(np.full((24, 24, 3), 1e-42), np.full((24, 24, 3), 1e-42))[1] == 0.0  # denormal: black
    assert flip(black, lit)[1] > 0.9 and flip(lit, black)[1] > 0.9
    assert flip(black, lit * 1e-6)[1] < 0.01  # invisibly dim against black, at the caller's exposure 1
    near, far = flip(flat, flat * 1.01)[1], flip(flat, flat * 2.0)[1]
    assert near < 0.02 and far > 5 * near
