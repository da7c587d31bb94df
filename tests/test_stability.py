"""Stability of equilibria and the loading-path check, against closed forms and an independent solver.

Independent answers used here: Greenhill's self-weight column (first zero of the Bessel function J_{-1/3}),
Euler's tip-loaded column (pi^2/4), the collocation oracle of tests/oracles.py, and designs built with the
direct statics inverse by plain quadrature (docs/physics.md §3), not with rodnet.baselines.
"""

import math

import numpy as np
import pytest
import torch
from numpy.polynomial import polynomial as P
from oracles import bvp_oracle
from scipy.integrate import cumulative_trapezoid
from scipy.optimize import brentq
from scipy.special import jv

import rodnet
from rodnet import Scene
from rodnet.stability import reached_by_loading, stability, verify_design

UP = math.pi / 2


def greenhill() -> float:
    """eta S^3 at which a straight upward column buckles under its own weight: J_{-1/3}(2/3 sqrt(eta S^3)) = 0."""
    return (1.5 * brentq(lambda x: jv(-1.0 / 3.0, x), 1.0, 2.5)) ** 2


def upward_eigenvalue(eta: float, n: int = 101, length: float = 1.0) -> float:
    scene = Scene(eta=eta, theta0=UP, length=length)
    return float(stability(torch.zeros(n), scene, torch.full((n,), UP)).min_eigenvalue[0])


def test_greenhill_value_is_the_classical_one():
    assert abs(greenhill() - 7.837) < 1e-3


def test_greenhill_verdict_flips():
    n = 101
    for eta, stable, index in ((7.0, True, 0), (8.7, False, 1)):
        report = stability(torch.zeros(n), Scene(eta=eta, theta0=UP), torch.full((n,), UP))
        assert bool(report.stable[0]) is stable
        assert int(report.morse_index[0]) == index
        assert report.equilibrium_residual[0] < 1e-12  # the straight column is an equilibrium for every eta


@pytest.mark.parametrize("length", [1.0, 0.5])
def test_greenhill_crossing(length):
    # the eigenvalue crosses zero at eta S^3 = 7.837; tolerance 1e-5 relative (measured ~1e-8 at N = 101)
    crit = brentq(lambda e: upward_eigenvalue(e, length=length), 7.0 / length**3, 8.7 / length**3, xtol=1e-12)
    assert abs(crit * length**3 / greenhill() - 1) < 1e-5


def test_unloaded_rod_eigenvalue_is_pi_squared_over_four():
    # -u'' = lambda u, u(0) = 0, u'(S) = 0: S^2 lambda_1 = pi^2 / 4; tolerance 1e-6
    assert abs(upward_eigenvalue(0.0) - math.pi**2 / 4) < 1e-6


def test_euler_column_under_a_dead_tip_load():
    # no gravity, a dead compressive tip load P on an upward column: d2E = int u'^2/eta - P u^2, so it
    # buckles at eta P S^2 = pi^2 / 4 (Euler's cantilever); tolerance 1e-6 relative
    n = 101

    def lam(p):
        scene = Scene(eta=2.0, theta0=UP, effects=(), tip_force=(0.0, -p))
        return float(stability(torch.zeros(n), scene, torch.full((n,), UP)).min_eigenvalue[0])

    crit = brentq(lam, 0.5, 2.0, xtol=1e-13)
    assert abs(2.0 * crit / (math.pi**2 / 4) - 1) < 1e-6


def test_eigenvalue_converges_under_refinement():
    # a curved rod hanging at eta = 20, solved on three grids: the Richardson-extrapolated eigenvalue
    # converges at >= third order (measured fourth), and to 1e-6 between N = 201 and 401
    scene = Scene(eta=20.0, theta0=0.3)
    values = []
    for n in (101, 201, 401):
        sol = rodnet.solve(lambda s: 3.0 - 4.0 * s, scene, n_nodes=n)
        values.append(float(stability(sol.kappa0, scene, sol.theta).min_eigenvalue[0]))
    d1, d2 = abs(values[0] - values[1]), abs(values[1] - values[2])
    assert d2 < 1e-6 and d1 / d2 > 8


def test_hanging_rod_is_stable_and_reached():
    scene = Scene(eta=10.0)
    sol = rodnet.solve(lambda s: 2.0 + 0.0 * s, scene, n_nodes=201)
    verdict = verify_design(sol.kappa0, scene, sol)
    assert verdict["stable"] is True and verdict["reached_by_loading"] is True
    assert verdict["warning"] is None
    assert verdict["min_eigenvalue"] > 1.0 and verdict["loading_distance"] < 1e-4
    assert stability(sol.kappa0, scene, sol.theta).equilibrium_residual[0] < 1e-3


def test_loading_path_agrees_with_collocation_oracle():
    # the loaded end shape itself (not only the verdict) against scipy's solve_bvp; tolerance 1e-4
    kappa = lambda s: 1.0 + 3.0 * s  # noqa: E731
    report = reached_by_loading(kappa, Scene(eta=12.0), torch.zeros(101))
    ref = bvp_oracle(lambda s: kappa(np.asarray(s)), 12.0, n_eta=8, tol=1e-8)(report.s.numpy())
    assert np.abs(report.theta[0].numpy() - ref[0]).max() < 1e-4


def test_upward_column_loading_buckles_past_greenhill():
    n = 101
    below = reached_by_loading(torch.zeros(n), Scene(eta=7.0, theta0=UP), torch.full((n,), UP))
    above = reached_by_loading(torch.zeros(n), Scene(eta=8.7, theta0=UP), torch.full((n,), UP))
    assert bool(below.reached[0]) and below.distance[0] < 1e-6
    assert not bool(above.reached[0]) and above.distance[0] > 0.1  # it falls over to one side


def direct_design(seed: int, eta: float, n: int = 201):
    """A random target as the paper's study draws it (theta a degree-5 polynomial, coefficients U[-10, 10]; the
    draw of rodnet.targets.random_target) and its direct-inverse kappa0 (fact 2), kappa0 = theta' - eta M with
    M(s) = -int_s^S (S - t) cos theta dt by a fine trapezoid rule (~1e-9)."""
    coef = np.random.default_rng(seed).uniform(-10.0, 10.0, size=6)
    fine = np.linspace(0.0, 1.0, 20 * (n - 1) + 1)
    cum = cumulative_trapezoid((1.0 - fine) * np.cos(P.polyval(fine, coef)), fine, initial=0.0)
    moment = -(cum[-1] - cum[::20])
    s = fine[::20]
    kappa = P.polyval(s, P.polyder(coef)) - eta * moment
    return torch.from_numpy(kappa), torch.from_numpy(P.polyval(s, coef)), Scene(eta=eta, theta0=float(coef[0]))


def test_design_of_an_unreached_equilibrium_is_flagged():
    # docs/physics.md §3: the direct inverse makes every clean target an equilibrium, but some are never reached.
    # With this package's generator, seeds 2, 3, 5 at eta = 15 are such cases (seed 5 is even unstable);
    # seed 0 is benign.
    kappa, theta, scene = direct_design(0, 15.0)
    good = reached_by_loading(kappa, scene, theta)
    assert bool(good.reached[0]) and good.distance[0] < 1e-4
    assert bool(stability(kappa, scene, theta).stable[0])

    kappa, theta, scene = direct_design(2, 15.0)
    bad = reached_by_loading(kappa, scene, theta)
    assert not bool(bad.reached[0]) and bad.distance[0] > 0.3
    assert bool(stability(kappa, scene, theta).stable[0])  # a stable equilibrium, on another branch
    # the solver's own continuation (an unrelated method) ends on the same loaded shape: tolerance 1e-4
    sol = rodnet.solve(kappa, scene)
    assert sol.converged.all()
    loaded = bad.theta[0, :: (bad.theta.shape[1] - 1) // (kappa.shape[0] - 1)]
    assert (loaded - sol.theta[0]).abs().max() < 1e-4


def test_unstable_design_gets_a_warning():
    kappa, theta, scene = direct_design(5, 15.0)
    report = stability(kappa, scene, theta)
    assert not bool(report.stable[0]) and report.min_eigenvalue[0] < 0 and report.morse_index[0] >= 1
    assert report.equilibrium_residual[0] < 1e-2  # it is an equilibrium, just not a stable one

    class Designed:  # the designed equilibrium, as a design loop that warm-started onto it would hold it
        pass

    sol = Designed()
    sol.theta, sol.kappa0, sol.converged, sol.residual = theta[None], kappa[None], torch.tensor([True]), [0.0]
    verdict = verify_design(None, scene, sol)
    assert verdict["stable"] is False and verdict["reached_by_loading"] is False
    assert "unstable" in verdict["warning"] and "hang differently" in verdict["warning"]


def test_batched_rods_match_one_at_a_time():
    eta = torch.tensor([7.0, 8.7])
    n = 51
    report = stability(torch.zeros(2, n), Scene(eta=eta, theta0=UP), torch.full((2, n), UP))
    assert report.stable.tolist() == [True, False]
    assert abs(float(report.min_eigenvalue[1]) - upward_eigenvalue(8.7, n=n)) < 1e-12
    scene = Scene(eta=torch.tensor([5.0, 10.0]))
    verdict = verify_design(None, scene, rodnet.solve(torch.ones(2, 101), scene))
    assert verdict["stable"] == [True, True] and verdict["reached_by_loading"] == [True, True]
    assert verdict["warning"] is None


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: stability(torch.zeros(11), Scene(tip_follower_force=0.1), torch.zeros(11)), "follower"),
        (lambda: stability(torch.zeros(2, 11), Scene(), torch.zeros(3, 11)), "B=2"),
        (lambda: stability(torch.zeros(11), Scene(), torch.zeros(2)), "theta"),
        (lambda: reached_by_loading(torch.zeros(11), Scene(), torch.full((11,), math.nan)), "non-finite"),
        (lambda: reached_by_loading(torch.zeros(11), Scene(), torch.zeros(11), tol=0.0), "tol"),
    ],
)
def test_bad_input_names_the_problem(call, word):
    with pytest.raises(ValueError, match=word):
        call()
