"""design_batch against the single-target reference `rodnet.design` (gauss_newton, poly, direct init).

Tolerance: both run the same Levenberg-Marquardt arithmetic on the same float64 quantities; the batched
one only changes the order of the reductions (batched matmuls, a batched linear solve). Forward solves and
the shooting Newton converge to ~1e-12, so e agrees to rtol 1e-6 (measured: ~1e-12) and the accept/reject
decisions, hence the iteration counts and stop reasons, agree exactly.
"""

import math

import pytest
import torch

import rodnet
from rodnet import batch_design
from rodnet.batch_design import design_batch
from rodnet.targets import make_target, measure

CASES = [(5.0, 0.0, 0), (10.0, 0.001, 1), (15.0, 0.002, 2), (10.0, 0.0005, 3)]


def _targets(cases):
    return [measure(make_target("random", seed=seed), sigma=sig, seed=seed, arc_length="known")
            for _, sig, seed in cases]


def test_batch_matches_single_target_design():
    targets = _targets(CASES)
    etas = [c[0] for c in CASES]
    res = design_batch(targets, etas, degree=14, max_iter=30, baselines=True)
    assert res.n_failed == 0
    for i, (t, eta) in enumerate(zip(targets, etas)):
        ref = rodnet.design(t, eta, max_iter=30, verify=False, surrogate_options=dict(degree=14), keep_remainder=False)
        # design also returns a baseline when it scores better than every iterate; compare the iterates
        assert res.e[i] == pytest.approx(ref.history["e"][ref.best_iteration], rel=1e-6)
        if ref.chosen == "iterate":
            assert res.e_clean[i] == pytest.approx(ref.e_clean, rel=1e-6, abs=1e-12)
        # e_theory and e_direct are not compared: design scores each baseline on the equilibrium nearest the
        # target (its branch rule), design_batch by a cold solve, and at seed 2, eta 15 both baseline kappa0
        # have a second equilibrium that the cold solve finds (e ~ 0.75)
        assert res.iterations[i] == ref.iterations
        assert res.stop_reason[i] == ref.stop_reason
        assert res.converged[i] == (ref.converged and ref.chosen == "iterate") or ref.chosen != "iterate"


def test_failed_rod_is_reported_not_dropped(monkeypatch):
    """A rod whose forward solves never converge (forced here through the solver's verdict) is kept."""
    sentinel = 7.25
    real_solve = batch_design.solve

    def failing_solve(kappa0, scene, *args, **kwargs):
        sol = real_solve(kappa0, scene, *args, **kwargs)
        eta = torch.as_tensor(scene.eta).expand(sol.converged.shape[0])
        sol.converged = sol.converged & (eta != sentinel)
        return sol

    monkeypatch.setattr(batch_design, "solve", failing_solve)
    cases = [(5.0, 0.001, 0), (sentinel, 0.001, 1), (10.0, 0.001, 2)]
    res = design_batch(_targets(cases), [c[0] for c in cases], max_iter=10)
    assert len(res.e) == 3
    assert res.failed == [False, True, False]
    assert res.converged == [True, False, True]
    assert res.stop_reason[1] == "forward_failed"
    assert math.isnan(res.e[1])
    assert all(math.isfinite(res.e[i]) for i in (0, 2))


def test_padding_with_unequal_point_counts():
    t_long = measure(make_target("random", seed=4), sigma=0.001, seed=4, arc_length="known")
    t_short = measure(make_target("random", seed=5, n_points=61), sigma=0.001, seed=5, arc_length="known")
    res = design_batch([t_long, t_short], [5.0, 10.0], max_iter=10)
    alone = design_batch([t_short], [10.0], max_iter=10)
    assert res.e[1] == pytest.approx(alone.e[0], rel=1e-9)
    assert res.iterations[1] == alone.iterations[0]


def test_bad_input_raises():
    t = _targets(CASES[:1])
    with pytest.raises(ValueError, match="etas"):
        design_batch(t, [1.0, 2.0])
    with pytest.raises(ValueError, match="targets"):
        design_batch([], [])


def test_forward_mode_jacobian_matches_adjoint():
    """Both are the derivative of the same solve; the adjoint is the discretised continuous adjoint, so they
    differ at the solver's truncation level (measured ~1e-6 relative in e after a few steps)."""
    targets = _targets(CASES[1:3])
    etas = [c[0] for c in CASES[1:3]]
    a = design_batch(targets, etas, max_iter=10, discrepancy=None, rel_tol=0.0, jacobian="adjoint")
    f = design_batch(targets, etas, max_iter=10, discrepancy=None, rel_tol=0.0, jacobian="forward")
    assert f.e == pytest.approx(a.e, rel=1e-5)
    assert f.iterations == a.iterations
