"""The one design engine: a batch of rods gives, per rod, what designing each alone gives.

Mixed batches (different eta, point counts, placements, lengths, optimisers), every optimiser x surrogate
pair batched, a failing rod in a batch, and the tangent-linear Jacobian against finite differences.
"""

import numpy as np
import pytest
import torch

import rodnet
from rodnet.curve import hermite_curve
from rodnet.surrogates import PolynomialCurvature
from rodnet.tangent import curve_tangents
from rodnet.targets import from_points, make_target, measure


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _mixed():
    """Known s with sigma; chord s with a known length; chord s, unknown sigma, S != 1 and unknown length."""
    a = measure(make_target("random", seed=1), sigma=0.002, seed=1)
    b = measure(make_target("random", seed=2, n_points=61), sigma=0.001, seed=2, arc_length="chord-known-length")
    raw = measure(make_target("random", seed=3), sigma=0.002, seed=3, arc_length="chord", known_sigma=False)
    c = from_points(raw.points * 2.5, theta0=0.0, units="physical")
    return [a, b, c], [5.0, 10.0, 15.0 / 2.5**3]


def test_single_target_and_a_batch_of_one_agree():
    t = measure(make_target("random", seed=0), sigma=0.002, seed=0)
    one, batch = rodnet.design(t, 10.0), rodnet.design([t], 10.0)
    assert isinstance(batch, rodnet.DesignResults) and len(batch) == 1
    assert torch.equal(one.kappa0, batch[0].kappa0)
    assert one.e == batch[0].e and one.converged == batch[0].converged and one.chosen == batch[0].chosen
    assert one.history["loss"] == batch[0].history["loss"]


def test_mixed_batch_matches_each_rod_designed_alone():
    targets, etas = _mixed()
    kw = dict(init="theory", keep_remainder=False, max_iter=15, surrogate_options=dict(degree=10))
    batch = rodnet.design(targets, etas, **kw)
    assert [r.placement for r in batch] == ["fixed", "project", "project"]
    assert batch[2].length_source == "estimated" and abs(batch[2].length - 2.5) < 0.05
    for t, eta, b in zip(targets, etas, batch):
        alone = rodnet.design(t, eta, **kw)
        assert b.iterations >= 1, "the start should need at least one step"
        torch.testing.assert_close(b.kappa0, alone.kappa0, rtol=0, atol=1e-8)
        assert b.stop_reason == alone.stop_reason and b.converged == alone.converged


def test_per_target_optimisers_and_placements_in_one_call():
    targets, etas = _mixed()
    opts = ["gauss_newton", rodnet.Adam(lr=0.01), "lbfgs"]
    kw = dict(init="theory", keep_remainder=False, max_iter=5, surrogate_options=dict(degree=10),
              placement=["fixed", "fixed", "auto"], discrepancy=None)
    batch = rodnet.design(targets, etas, optimizer=opts, **kw)
    assert [r.optimizer for r in batch] == ["gauss_newton", "adam", "lbfgs"]
    assert [r.placement for r in batch] == ["fixed", "fixed", "project"]
    for i in range(3):
        one = dict(kw, placement=kw["placement"][i])
        alone = rodnet.design(targets[i], etas[i], optimizer=opts[i], **one)
        torch.testing.assert_close(batch[i].kappa0, alone.kappa0, rtol=0, atol=1e-8)


@pytest.mark.parametrize("optimizer", ["gauss_newton", "adam", "lbfgs", "paper"])
@pytest.mark.parametrize("surrogate", ["poly", "mlp"])
def test_every_optimiser_and_surrogate_runs_batched(optimizer, surrogate):
    targets, etas = _mixed()
    options = dict(degree=10) if surrogate == "poly" else dict(width=8, depth=1)
    res = rodnet.design(targets[:2], etas[:2], optimizer=optimizer, surrogate=surrogate, init="theory",
                        keep_remainder=False, max_iter=4, discrepancy=None, surrogate_options=options,
                        baselines=False, verify=False)
    for r in res:
        assert not r.failed and r.iterations == 4 and r.surrogate == surrogate
        assert np.isfinite(r.history["loss"]).all() and len(r.history["loss"]) == r.iterations + 1
        assert len(set(r.history["loss"])) == 5  # every iteration moved the design
        if surrogate == "poly" or optimizer in ("gauss_newton", "lbfgs"):  # descent methods, and Adam on Legendre
            assert min(r.history["loss"][1:]) < r.history["loss"][0]


def test_a_failing_rod_is_reported_and_the_others_are_unaffected():
    targets, etas = _mixed()
    kw = dict(init="theory", keep_remainder=False, max_iter=6, surrogate_options=dict(degree=10))
    bad = make_target("random", seed=4)
    bad.points[:, 1] *= 1e3  # a shape no gravity-loaded rod of this stiffness reaches: theory gives inf/nan
    res = rodnet.design([targets[0], bad, targets[1]], [etas[0], 1e9, etas[1]], **kw)
    assert res[1].failed and not res[1].converged and res[1].stop_reason in ("init_failed", "forward_failed")
    assert res.n_failed == 1
    for i, j in ((0, 0), (2, 1)):
        alone = rodnet.design(targets[j], etas[j], **kw)
        torch.testing.assert_close(res[i].kappa0, alone.kappa0, rtol=0, atol=1e-8)
        assert not res[i].failed


def test_one_target_that_cannot_start_raises():
    bad = make_target("random", seed=4)
    bad.points[:, 1] *= 1e3
    with pytest.raises(RuntimeError, match="no converged forward solve|no finite kappa0"):
        rodnet.design(bad, 1e9, init="theory")


def test_eta_per_target_must_match_the_targets():
    targets, _ = _mixed()
    with pytest.raises(ValueError, match="one per target"):
        rodnet.design(targets, [1.0, 2.0])
    with pytest.raises(ValueError, match="eta must be"):
        rodnet.design(targets, [1.0, -2.0, 3.0])
    with pytest.raises(ValueError, match="non-empty sequence"):
        rodnet.design([], 1.0)


@pytest.mark.parametrize("effects", [(rodnet.Gravity(),), (rodnet.TipFollowerForce(0.3),)])
def test_tangent_jacobian_is_the_derivative_of_the_discrete_solve(effects):
    """Against central differences of full solves (the tangent is exact for RK4) and the paper's adjoint."""
    torch.manual_seed(0)
    b = 2
    scene = rodnet.Scene(eta=torch.tensor([3.0, 12.0], dtype=torch.float64),
                         theta0=torch.tensor([0.2, -0.4], dtype=torch.float64), effects=effects)
    s_nodes = torch.linspace(0, 1, 101, dtype=torch.float64)
    basis = PolynomialCurvature(batch=b, degree=6).double().basis(s_nodes)
    kappa = torch.randn(b, 7, dtype=torch.float64) @ basis.T * 0.4
    sol = rodnet.solve(kappa, scene)
    opts = rodnet.SolverOptions(segments=sol.starts.shape[1])
    s = torch.rand(b, 40, dtype=torch.float64).sort(-1).values
    tan = curve_tangents(sol, scene, s, basis, opts)  # (B, n, 2, P)
    per_rod, dz = curve_tangents(sol, scene, s, basis.expand(b, -1, -1).contiguous(), opts, with_starts=True)
    assert float((per_rod - tan).abs().max()) <= 1e-12 * float(tan.abs().max())  # one basis per rod, or shared
    eps = 1e-6
    for col in (0, 3, 6):
        plus = rodnet.solve(kappa + eps * basis[:, col], scene, options=opts, init=sol)
        minus = rodnet.solve(kappa - eps * basis[:, col], scene, options=opts, init=sol)
        fd = (hermite_curve(0.01, plus.x, plus.y, plus.theta, s)
              - hermite_curve(0.01, minus.x, minus.y, minus.theta, s)) / (2 * eps)
        assert float((tan[..., col] - fd).abs().max()) < 1e-7 * max(1.0, float(fd.abs().max()))
        fd_starts = (plus.starts - minus.starts) / (2 * eps)  # the segment starts (Levenberg-Marquardt's predictor)
        assert float((dz[..., col] - fd_starts).abs().max()) < 1e-7 * max(1.0, float(fd_starts.abs().max()))
    jac, _ = rodnet.adjoint.curve_jacobian(kappa, scene, s, options=opts, init=sol)
    adj = torch.einsum("bicn,np->bicp", jac, basis)
    assert float((tan - adj).abs().max()) < 1e-5 * float(adj.abs().max())


def _expected_loss(res, target, eta, u, points=3):
    """The quadrature mean of the MSE over eta (1 + u x_k), from independent solves of the returned kappa0."""
    x, w = np.polynomial.legendre.leggauss(points)
    etas = torch.tensor(eta * (1 + u * x), dtype=torch.float64)
    scene = rodnet.Scene(eta=etas, theta0=float(target.theta0))
    sol = rodnet.solve(res.kappa0[None].expand(points, -1).contiguous(), scene)
    curve = hermite_curve(1 / (res.kappa0.numel() - 1), sol.x, sol.y, sol.theta, res.s_points[None].expand(points, -1))
    mse = (curve - torch.as_tensor(target.points)).square().sum(-1).mean(-1)
    return float((torch.as_tensor(w / w.sum()) * mse).sum())


def test_robust_design_lowers_the_expected_loss_over_the_eta_interval():
    t = measure(make_target("random", seed=0), sigma=0.002, seed=0)
    u = 0.3
    kw = dict(discrepancy=None, max_iter=40, placement="fixed")
    nominal = rodnet.design(t, 10.0, **kw)
    robust = rodnet.design(t, 10.0, robust=True, eta_uncertainty=u, **kw)
    assert robust.loss == pytest.approx(_expected_loss(robust, t, 10.0, u), rel=1e-6)  # it reports what it minimised
    assert _expected_loss(robust, t, 10.0, u) < _expected_loss(nominal, t, 10.0, u)
    assert robust.e >= nominal.e  # the price: a worse fit at the nominal eta
    # the result is the nominal-eta design: its curve is the rod's at eta itself
    again = rodnet.assess(robust.kappa0, t, 10.0)
    torch.testing.assert_close(robust.curve, again.curve, rtol=0, atol=1e-9)


def test_robust_design_is_batched_and_matches_alone():
    # (well-conditioned rods: on a soft, poorly fitted one, round-off of 1e-13 grows through the iterations)
    targets = [measure(make_target("random", seed=k), sigma=0.002, seed=k, arc_length=a)
               for k, a in ((1, "known"), (5, "chord-known-length"))]
    etas = [5.0, 8.0]
    kw = dict(robust=True, eta_uncertainty=0.2, max_iter=6, discrepancy=None)
    batch = rodnet.design(targets, etas, **kw)
    assert [r.placement for r in batch] == ["fixed", "project"]
    for t, eta, b in zip(targets, etas, batch):
        torch.testing.assert_close(b.kappa0, rodnet.design(t, eta, **kw).kappa0, rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="robust_points"):
        rodnet.design(targets[0], etas[0], robust=True, robust_points=4)
    with pytest.raises(ValueError, match="eta_uncertainty"):
        rodnet.design(targets[0], etas[0], robust=True, eta_uncertainty=0.0)


@pytest.mark.parametrize("effects", [(rodnet.Gravity(), rodnet.TipForce(0.0, -0.3)),
                                     (rodnet.Gravity(), rodnet.TipFollowerForce(-0.2))], ids=["tip_force", "follower"])
def test_loaded_designs_start_at_the_floor(effects):
    """The baselines carry the loads (docs/physics.md §2.2): on paper-protocol targets the direct baseline alone
    is within 1.05 of the noise floor 1.2533 sigma, and the design converges."""
    sigma = 0.001
    targets = [measure(make_target("random", seed=k), sigma=sigma, seed=k) for k in range(5)]
    for k, r in enumerate(rodnet.design(targets, 10.0, effects=effects, verify=False)):
        assert r.e_direct <= 1.05 * 1.2533 * sigma and r.converged, (k, r.e_direct / sigma, r.stop_reason)


def test_design_runs_numpy_on_one_blas_thread_and_restores_it():
    """rodnet.threads: inside design the BLAS libraries have one thread (their many small solves would otherwise
    wait on thread wake-ups); outside, the caller's setting is back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    seen = []

    class Probe(rodnet.Callback):
        def on_start(self, info):
            seen.append({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})

    with threadpool_limits(limits=2, user_api="blas"):
        rodnet.design(measure(make_target("random", seed=3), sigma=0.001, seed=3), 10.0, max_iter=0,
                      callbacks=[Probe()])
        after = {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}
    assert seen == [{1}]
    assert after == {2}


def test_an_mlp_design_does_not_depend_on_torchs_default_dtype():
    """The seeded start is drawn in the design's dtype, so float32 as torch's default (a script's) and float64
    (this suite's) give the same float64 design."""
    target = measure(make_target("random", seed=2), sigma=0.002, seed=2)
    kw = dict(surrogate="mlp", optimizer="adam", init="zero", max_iter=5, baselines=False, verify=False,
              continuation=None)
    ref = rodnet.design(target, 10.0, **kw)
    torch.set_default_dtype(torch.float32)
    try:
        other = rodnet.design(target, 10.0, **kw)
    finally:
        torch.set_default_dtype(torch.float64)
    assert other.kappa0.dtype == torch.float64
    torch.testing.assert_close(other.kappa0, ref.kappa0, rtol=0, atol=0)


def test_a_batch_gives_each_rod_its_own_verification_warning():
    """verify_design joins the batch's warnings ("rod r: ..."); each result gets its own rod's part, the one it
    gets designed alone (random target 1857 hangs on a branch loading from eta = 0 does not reach)."""
    ts = [measure(make_target("random", seed=1000 + k), sigma=0.001, seed=k) for k in (857, 0)]
    batch = rodnet.design(ts, 10.0)
    alone = [rodnet.design(t, 10.0) for t in ts]
    assert batch[0].reached is False and "loading the rod quasi-statically" in batch[0].warning
    assert batch[1].warning is None and batch[1].reached is True
    assert [r.warning for r in batch] == [r.warning for r in alone]
