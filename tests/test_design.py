"""The design loop: recovery of a known rod, surrogates, interruption, determinism, input validation."""

import math

import numpy as np
import pytest
import torch

import rodnet
from rodnet import Callback, GaussNewton, PaperAdam, design
from rodnet.surrogates import MLPCurvature, PolynomialCurvature, legendre_features
from rodnet.targets import Target, make_target, measure

GRAD = "autograd"


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)  # tiny tensors: more threads only contend


def known_rod_target(eta=10.0, n_points=101):
    """Clean points of the deformed rod with a known polynomial kappa0 (an exact answer exists)."""
    s_nodes = torch.linspace(0.0, 1.0, 201)
    kappa = (3.0 - 8.0 * s_nodes + 6.0 * s_nodes**2)[None]
    sol = rodnet.solve(kappa, rodnet.Scene(eta=eta, theta0=0.3))
    s = np.linspace(0.0, 1.0, n_points)
    pts = rodnet.gradients.hermite_curve(1 / 200, sol.x, sol.y, sol.theta, torch.as_tensor(s)[None])[0].numpy()
    return Target(points=pts, s=s, length=1.0, theta0=0.3, clean=pts.copy(), sigma=0.0, name="known")


def test_legendre_basis_is_well_conditioned():
    s = torch.linspace(0.0, 1.0, 201)
    cond = torch.linalg.cond(PolynomialCurvature(1, 14).basis(s))
    mono = torch.linalg.cond(torch.stack([s**k for k in range(15)], -1))
    assert cond < 2.0 and mono > 1e9
    u = torch.linspace(-1, 1, 5)
    p3 = 0.5 * (5 * u**3 - 3 * u) * math.sqrt(7)
    assert torch.allclose(legendre_features(u, 3)[:, 3], p3)


def test_polynomial_fit_is_exact_for_polynomials_and_batched():
    s = torch.linspace(0.0, 2.0, 101)
    kap = torch.stack((1 + s**3, torch.cos(0 * s) * 2 - s**5))
    sur = PolynomialCurvature(2, degree=6, length=2.0)
    rms = sur.fit(kap, s)
    assert rms.shape == (2,) and float(rms.max()) < 1e-10
    assert sur(s).shape == (2, 101) and sur.n_parameters == 7


def test_mlp_fit_and_shapes():
    torch.manual_seed(0)
    s = torch.linspace(0.0, 1.0, 101)
    kap = torch.stack((5 * torch.sin(6 * s), 2 + s))
    mlp = MLPCurvature(2, width=16, depth=2)
    assert mlp(s).shape == (2, 101)
    assert mlp.n_parameters == 16 * 2 + 16 * 17 + 17
    rms = mlp.fit(kap, s, steps=50)
    assert float(rms.max()) < 0.05


def test_clean_design_recovers_known_rod():
    """From kappa0 = 0, on clean points of a rod with a known quadratic kappa0: the design must find that kappa0
    itself (the Legendre surrogate holds it exactly), not only a shape that fits the points."""
    target = known_rod_target()
    res = design(target, 10.0, init="zero", optimizer="gauss_newton", gradient=GRAD, max_iter=30, baselines=False)
    assert res.converged and res.e <= 1e-6, (res.e, res.stop_reason)
    assert res.e_clean <= 1e-6 and res.reached and res.stable
    truth = 3.0 - 8.0 * res.s + 6.0 * res.s**2
    assert float((res.kappa0 - truth).abs().max()) <= 1e-3 * float(truth.abs().max())


def test_interruption_keeps_best_iterate():
    class Interrupt(Callback):
        def on_iteration(self, record):
            if record.iteration == 3:
                raise KeyboardInterrupt

    target = known_rod_target()
    res = design(target, 10.0, init="zero", optimizer="adam", gradient=GRAD, max_iter=50, callbacks=[Interrupt()],
                 baselines=False, discrepancy=None, continuation=None)  # (interrupted on a level: the initial design)
    assert res.interrupted and res.stop_reason == "interrupted"
    assert res.iterations == 3 and res.loss == min(res.history["loss"])
    assert res.best_iteration == int(np.argmin(res.history["loss"]))


def test_design_is_deterministic():
    target = measure(make_target("random", seed=1), sigma=0.001, seed=4)
    kw = dict(optimizer="adam", gradient=GRAD, max_iter=3, discrepancy=None, baselines=False)
    a, b = design(target, 5.0, **kw), design(target, 5.0, **kw)
    # equal to round-off: a repeated run differs in the last bits (warm caches in the baselines' fits)
    np.testing.assert_allclose(a.history["loss"], b.history["loss"], rtol=1e-10)
    torch.testing.assert_close(a.kappa0, b.kappa0, rtol=1e-10, atol=1e-10)


def test_paper_preset_stops_by_its_rule():
    target = measure(make_target("random", seed=0), sigma=0.001, seed=0)
    res = design(target, 10.0, optimizer=PaperAdam(min_iter=3), gradient=GRAD, max_iter=10, discrepancy=None,
                 baselines=False)
    assert res.stop_reason == "paper_threshold" and res.iterations == 3


def test_noisy_design_reaches_noise_floor_with_chord_placement():
    clean = make_target("random", seed=0)
    target = measure(clean, sigma=0.002, seed=0, arc_length="chord-known-length")
    res = design(target, 10.0, optimizer=GaussNewton(), gradient=GRAD, max_iter=20)
    assert res.placement == "project" and res.converged and res.length_source == "given"
    # nearest-point placement: a fit at the noise keeps only the normal noise, 0.80 sigma (docs/physics.md §6)
    assert res.e < 0.85 * 1.2533 * 0.002 and res.e_clean < 0.5 * 0.002


def test_scale_placement_is_refused_with_the_replacement():
    target = measure(make_target("random", seed=0), sigma=0.002, seed=0, arc_length="chord-known-length")
    with pytest.raises(ValueError, match="placement='project'"):
        design(target, 10.0, placement="scale")


@pytest.mark.parametrize("kwargs, match", [
    (dict(surrogate="spline"), "unknown surrogate"),
    (dict(optimizer="sgd"), "unknown optimizer"),
    (dict(init="guess"), "unknown init"),
    (dict(gradient="magic"), "unknown gradient"),
    (dict(eta=-1.0), "eta must be"),
    (dict(surrogate=PolynomialCurvature(1, degree=30)), "parameters"),
])
def test_bad_input_raises_before_solving(kwargs, match, monkeypatch):
    def no_solve(*a, **k):
        raise AssertionError("solved before validating")

    monkeypatch.setattr(rodnet.inverse.problem, "solve", no_solve)
    monkeypatch.setattr(rodnet.inverse.problem, "deformed_curve", no_solve)
    target = make_target("random", seed=0, n_points=21)
    kw = dict(eta=10.0)
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        design(target, kw.pop("eta"), gradient=kw.pop("gradient", GRAD), **kw)


def test_non_finite_points_rejected():
    target = make_target("random", seed=0)
    target.points[5, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        design(target, 10.0, gradient=GRAD)
