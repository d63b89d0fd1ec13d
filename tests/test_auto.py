"""Automatic choice of layout and resolution within a texture budget, on held-out samples."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from usdbrdf.analytic import Microfacet, as_measurement, sample_pairs
from usdbrdf.errors import InputError
from usdbrdf.factor.auto import auto_factorize, default_candidates, format_table, holdout_split
from usdbrdf.factor.model import candidate_texture_bytes
from usdbrdf.metrics import brdf_errors


@pytest.fixture(scope="module")
def glossy():
    wi, wo = sample_pairs(3000, "uniform", 11)
    return as_measurement(Microfacet(alpha_x=0.25, f0=(0.8, 0.6, 0.4), kd=(0.2, 0.2, 0.3)), wi, wo)


CANDIDATES = [("pq", 8), ("pqp", 8), ("pqp", 16), ("pgp", 16), ("pqp", 32)]


def test_candidate_bytes_count_half_float_texels():
    # two RGB textures of R² half floats
    assert candidate_texture_bytes("pqp", 16, 3) == 2 * 16 * 16 * 3 * 2
    assert candidate_texture_bytes("pqp+s", 16, 3) == 3 * 16 * 16 * 3 * 2


def test_holdout_split_is_deterministic_disjoint_and_covers_valid_samples(glossy):
    a_fit, a_held = holdout_split(glossy, 0.25, seed=3)
    b_fit, b_held = holdout_split(glossy, 0.25, seed=3)
    np.testing.assert_array_equal(a_fit, b_fit)
    assert not np.any(a_fit & a_held)
    np.testing.assert_array_equal(a_fit | a_held, glossy.valid)
    assert a_held.sum() == round(0.25 * glossy.valid.sum())
    assert not np.array_equal(holdout_split(glossy, 0.25, seed=4)[1], a_held)


def test_auto_picks_the_best_held_out_candidate_within_budget(glossy):
    budget = candidate_texture_bytes("pqp", 16, 3)  # pqp at 32² is over, the rest fit
    best, table = auto_factorize(glossy, budget, CANDIDATES, error="log_rmse", backend="scipy")
    assert [(r["layout"], r["resolution"]) for r in table] == CANDIDATES
    over = [r for r in table if not r["within_budget"]]
    assert [(r["layout"], r["resolution"]) for r in over] == [("pqp", 32)]
    assert all(not r["fitted"] and r["error"] is None for r in over)
    fitted = [r for r in table if r["fitted"]]
    assert len(fitted) == 4 and all(r["fit_seconds"] > 0 for r in fitted)
    chosen = [r for r in table if r["selected"]]
    assert len(chosen) == 1 and chosen[0]["error"] == min(r["error"] for r in fitted)
    assert best.texture_bytes() <= budget
    assert (best.layout.name, best.layout.textures[0].resolution) == (chosen[0]["layout"], chosen[0]["resolution"])
    # the held-out errors are those of a model that never saw the held-out samples
    assert best.diagnostics["auto"]["holdout_samples"] == round(0.2 * glossy.valid.sum())
    text = format_table(table)
    assert len(text.splitlines()) == 1 + len(CANDIDATES) and "*" in text


def test_auto_without_refit_returns_the_candidate_it_measured(glossy):
    best, table = auto_factorize(glossy, 10**9, [("pqp", 8), ("pqp", 16)], error="cos_nrmse", refit=False,
                                 backend="scipy")
    row = next(r for r in table if r["selected"])
    _, held = holdout_split(glossy)
    e = brdf_errors(best.evaluate(glossy.wi[held], glossy.wo[held]), glossy.values[held], glossy.wi[held])
    assert e["cos_nrmse"] == pytest.approx(row["error"], rel=1e-9)


def test_held_out_choice_resists_overfitting_noisy_data():
    """1500 samples with 30 % log-normal noise: a 32² pqp fits its own samples (noise included) better
    than 16², but is worse between them; the held-out choice takes 16²."""
    wi, wo = sample_pairs(1500, "uniform", 5)
    brdf = as_measurement(Microfacet(alpha_x=0.4, f0=(0.5, 0.5, 0.5), kd=(0.3, 0.3, 0.3)), wi, wo)
    noise = np.exp(0.3 * np.random.default_rng(0).standard_normal(brdf.values.shape))
    noisy = replace(brdf, values=brdf.values * noise)
    best, table = auto_factorize(noisy, 10**9, [("pqp", 16), ("pqp", 32)], backend="scipy")
    small, large = table
    assert large["fit_errors"]["log_rmse"] < small["fit_errors"]["log_rmse"]
    assert large["error"] > small["error"] and small["selected"] and not large["selected"]
    assert best.layout.textures[0].resolution == 16


def test_auto_refuses_a_budget_nothing_fits(glossy):
    with pytest.raises(InputError, match="budget"):
        auto_factorize(glossy, 100, [("pqp", 16)])


def test_default_candidates_follow_the_data(glossy):
    names = {n for n, _ in default_candidates(glossy)}
    assert names == {"pq", "pqp", "pgp"}
    assert "pqp+s" in {n for n, _ in default_candidates(glossy, refine=True)}


@pytest.mark.slow
def test_sparse_scattered_data_keeps_the_smoothness_that_predicts_held_out_samples_better():
    """An in-plane goniometer run of a glossy GGX (1,440 samples, no evaluator): ``auto`` fits its kept candidate
    at the sparse λ too and keeps the lower held-out render error; the plan offers that λ only where the data
    has no dense evaluator and the user set none."""
    from usdbrdf.bench.sparse import gonio_pairs
    from usdbrdf.factor.fit import DEFAULT_SMOOTHNESS, SPARSE_SMOOTHNESS
    from usdbrdf.factor.lobes import auto_material

    wi, wo = gonio_pairs((10, 20, 30, 40, 50, 60, 70, 80), 180, seed=0)
    sparse = replace(as_measurement(Microfacet(alpha_x=0.2, f0=(0.8, 0.6, 0.4), kd=(0.1, 0.1, 0.2)), wi, wo),
                     evaluator=None)
    fac = auto_material(sparse, 10**6, [("pgp", 8), ("d+pgp", 8)], refine=False,
                        also_smoothness=(SPARSE_SMOOTHNESS,), table=False)
    rows = fac.diagnostics["auto"]["candidates"]
    tried = {r["smoothness"]: r for r in rows if "smoothness" in r}
    assert set(tried) == {DEFAULT_SMOOTHNESS, SPARSE_SMOOTHNESS}
    assert tried[DEFAULT_SMOOTHNESS]["layout"] == tried[SPARSE_SMOOTHNESS]["layout"]  # the same candidate again
    kept = min(tried.values(), key=lambda r: r["error"])
    from usdbrdf.reports import FitReport

    assert kept["selected"] and FitReport.of(sparse, fac, 0.0).smoothness == kept["smoothness"]
    assert fac.settings["smoothness"] == kept["smoothness"]  # the kept fit is the one solved at that λ
    assert fac.diagnostics["holdout_errors"]["render_rmse"] == pytest.approx(kept["error"])


def test_a_sparse_fit_chosen_on_held_out_samples_is_refitted_on_all_of_them():
    """Raw samples: the choice among candidates needs samples no candidate saw, and the asset's fit then uses
    them too. The refit sees every sample and keeps the choice's layout, λ and held-out errors (the honest
    estimate); it predicts the held-out samples better than the choice, which never saw them, and is closer to
    the analytic truth at render-distributed pairs that neither saw. Dense data is returned as it is."""
    from usdbrdf.bench.sparse import PLANE8, gonio_pairs
    from usdbrdf.factor.lobes import as_stored, auto_material, refit_on_all_samples
    from usdbrdf.factor.sampling import render_pairs
    from usdbrdf.metrics import render_rmse, render_weights
    from usdbrdf.samples import holdout_split

    model = Microfacet(alpha_x=0.2, f0=(0.8, 0.6, 0.4), kd=(0.1, 0.1, 0.2))
    wi, wo = gonio_pairs(PLANE8, 180, seed=0)
    sparse = replace(as_measurement(model, wi, wo), evaluator=None)
    choice = auto_material(sparse, 10**6, [("d+pgp", 8)], refine=False, table=False)
    refit = refit_on_all_samples(sparse, choice)
    info = refit.diagnostics["refit"]
    assert info["kept"] and info["samples"] == sparse.valid_count == len(wi)
    assert refit.layout.name == choice.layout.name == "d+pgp"
    assert refit.settings["smoothness"] == choice.settings["smoothness"]
    assert refit.diagnostics["holdout_errors"] == choice.diagnostics["holdout_errors"]

    def error(fac, w_i, w_o, f, measure):
        return render_rmse(as_stored(fac).evaluate(w_i, w_o), f, w_i, render_weights(w_i, w_o, measure))

    held = sparse.subset(holdout_split(sparse, 0.2, 0)[1])
    on_held = [error(f, held.wi, held.wo, held.values, held.weights) for f in (choice, refit)]
    assert on_held[1] < on_held[0]
    assert info["choice_held_out_render_rmse"] == pytest.approx(on_held[0], rel=1e-6)
    pi, po, measure = render_pairs(4000, 11, 0.5)
    truth = as_measurement(model, pi, po).values
    fresh = [error(f, pi, po, truth, measure) for f in (choice, refit)]
    assert fresh[1] < fresh[0]
    dense = as_measurement(model, *sample_pairs(2000, seed=3))
    assert refit_on_all_samples(dense, choice) is choice


@pytest.mark.slow
def test_a_sparse_run_keeps_a_fitted_residual_table_that_renders_closer_to_the_dense_truth(shared_data):
    """A colour-shifting lacquer sampled as an in-plane goniometer does (cc_ibiza_sunset, 1,436 samples, no
    evaluator): the product cannot hold its look, ``auto`` keeps the factors plus a residual table fitted to the
    samples, and that asset, refitted on every sample, is closer than the factors alone to the dense RGL file at
    render-distributed pairs off the instrument's plane (which no fit saw)."""
    from usdbrdf.bench.sparse import build_sparse, sparse_case
    from usdbrdf.factor.lobes import as_stored, auto_material, refit_on_all_samples
    from usdbrdf.factor.sampling import render_pairs
    from usdbrdf.metrics import render_rmse, render_weights

    sparse, truth = build_sparse(sparse_case("cc_plane8"), shared_data)
    assert truth is not None and sparse.evaluator is None
    fac = auto_material(sparse, 10**6, [("d+pgep", 8)], refine=False, flat_table=False)
    assert fac.layout.name.startswith("d+pgep+t") and fac.diagnostics["table"]["fitted"]
    refit = refit_on_all_samples(sparse, fac)
    assert refit.diagnostics["refit"]["kept"] and refit.layout.name == fac.layout.name
    rows = fac.diagnostics["auto"]["candidates"]
    base = next(r for r in rows if r["layout"] == "d+pgep" and r["selected"] is False and "holdout_errors" in r)
    factors_alone = auto_material(sparse, 10**6, [("d+pgep", 8)], refine=False, table=False)
    assert fac.diagnostics["holdout_errors"]["render_rmse"] < 0.9 * base["error"]
    pi, po, measure = render_pairs(6000, 11, 0.5)
    dense = np.asarray(truth.evaluate(pi, po)).reshape(len(pi), -1)
    weights = render_weights(pi, po, measure)

    def error(f):
        return render_rmse(as_stored(f).evaluate(pi, po), dense, pi, weights)

    assert error(refit) < 0.9 * error(refit_on_all_samples(sparse, factors_alone))
