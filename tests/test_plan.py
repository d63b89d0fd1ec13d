"""The fit plan: one answer to which candidates, how many texels and bytes, and what identifies the asset."""

from __future__ import annotations

import numpy as np
import pytest

from usdbrdf.errors import InputError
from usdbrdf.factor import FitPlan
from usdbrdf.factor.layouts import AUTO_CANDIDATES
from usdbrdf.factor.plan import DENSE_SAMPLES, SCATTERED_RESOLUTIONS
from usdbrdf.samples import MeasuredBrdf, SourceInfo


def _brdf(n: int, fmt: str, isotropic: bool = True, evaluator=None) -> MeasuredBrdf:
    rng = np.random.default_rng(0)
    wi = np.abs(rng.normal(size=(n, 3))) + [0, 0, 0.5]
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    return MeasuredBrdf(wi, wi[::-1].copy(), np.full((n, 3), 0.2), np.ones(n), np.ones(n, bool), isotropic=isotropic,
                        source=SourceInfo(format=fmt), evaluator=evaluator)


def test_candidates_by_data_and_layout():
    dense = _brdf(DENSE_SAMPLES, "rgl", evaluator=lambda wi, wo: np.full((len(wi), 3), 0.2))
    scattered = _brdf(1500, "csv")
    assert FitPlan.of().candidates(dense) == list(AUTO_CANDIDATES[True])
    assert FitPlan.of().candidates(_brdf(10, "rgl", False, dense.evaluator)) == list(AUTO_CANDIDATES[False])
    # scattered data without a resolution: every candidate at each coarse resolution, judged on held-out samples
    assert FitPlan.of().candidates(scattered) == [(n, r) for r in SCATTERED_RESOLUTIONS for n, _ in AUTO_CANDIDATES[True]]
    assert FitPlan.of(resolution=16).candidates(scattered) == [(n, 16) for n, _ in AUTO_CANDIDATES[True]]
    assert FitPlan.of(layout="recommended").candidates(dense) == [("pgp", 64)]
    assert FitPlan.of(layout="recommended").candidates(scattered) == [("pgp", 32)]
    assert FitPlan.of(layout="pqp", resolution=8).candidates(dense) == [("pqp", 8)]


def test_bytes_and_texels_count_the_largest_candidate_any_measurement_may_get():
    # d+pgep: p, g, e at R² and the 8² body, RGB half float: closed form
    assert FitPlan.of().texture_bytes() == 3 * 32 * 32 * 3 * 2 + 8 * 8 * 3 * 2
    assert FitPlan.of(resolution=64).largest_map_texels() == 3 * 64 * 64
    assert FitPlan.of(layout="recommended").texture_bytes() == 2 * 64 * 64 * 3 * 2  # pgp or pqp at 64²
    assert FitPlan.of(layout="pqp", resolution=16).texture_bytes() == 2 * 16 * 16 * 3 * 2


def test_identity_follows_the_settings_not_the_solver():
    a = FitPlan.of(layout="pgp").identity("ab" * 32)
    assert a == FitPlan.of(layout="pgp", backend="scipy").identity("ab" * 32)
    assert a != FitPlan.of(layout="pgp", refine=False).identity("ab" * 32)
    assert a != FitPlan.of(layout="pgp").identity("cd" * 32)


def test_bad_settings_are_refused_as_every_command_refuses_them():
    with pytest.raises(InputError, match="--layout: unknown layout 'nope'"):
        FitPlan.of(layout="nope")
    with pytest.raises(InputError, match="--backend"):
        FitPlan.of(backend="gpu")


def test_sparse_data_is_judged_on_held_out_samples():
    from usdbrdf.convert import judge_for

    assert judge_for("probe", _brdf(1500, "csv")) is None
    assert judge_for("held-out", _brdf(1500, "rgl", evaluator=lambda wi, wo: np.full((len(wi), 3), 0.2))) is None
