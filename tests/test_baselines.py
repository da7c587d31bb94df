"""The theory and direct inverse designs against rods whose natural curvature is known."""

import math

import numpy as np
import pytest
import torch
from numpy.polynomial import legendre as L
from scipy.integrate import cumulative_simpson

import rodnet
from rodnet.baselines import (
    direct_inverse,
    direct_kappa0,
    evaluate_e,
    theory_inverse,
    theory_kappa0,
)
from rodnet.targets import Target, fit_theta_positions, fit_theta_tangent, letter_l, measure, random_target

ETA, THETA0, N_FINE = 10.0, -0.5, 2001


def _kappa0(s):
    return 3.0 + 2.0 * torch.cos(4.0 * s)


@pytest.fixture(scope="module")
def known_rod():
    """A rod with a known kappa0 solved on a fine grid, and a clean target of every 10th node (exact s)."""
    s = torch.linspace(0.0, 1.0, N_FINE, dtype=torch.float64)
    kappa0 = _kappa0(s)
    sol = rodnet.solve(kappa0, rodnet.Scene(eta=ETA, theta0=THETA0))
    assert sol.converged.all()
    idx = np.arange(0, N_FINE, 10)
    pts = np.stack((sol.x[0].numpy()[idx], sol.y[0].numpy()[idx]), axis=1)
    target = Target(points=pts, s=sol.s.numpy()[idx], length=1.0, theta0=THETA0, clean=pts.copy(), sigma=0.0)
    return sol, kappa0, target


def test_direct_recovers_known_kappa0(known_rod):
    _, kappa0, target = known_rod
    got = direct_inverse(target, ETA, n_nodes=N_FINE)
    assert got.shape == (N_FINE,) and got.dtype == torch.float64
    err = (got - kappa0).abs().max().item()
    assert err <= 1e-6, f"direct kappa0 error {err:.2e}"


@pytest.mark.parametrize("degree", [10, 14, 20])
@pytest.mark.parametrize("theta_from", ["positions", "tangent"])
def test_theory_recovers_known_kappa0_to_its_degree(known_rod, degree, theta_from):
    # Tolerance: the theory cannot beat the best degree-d polynomial's theta' (kappa0 = theta' - eta*Mbar,
    # and the Mbar term only integrates theta's error). `best` is the error of numpy's own Legendre
    # least-squares fit of the solver's theta, differentiated, against theta' = eta*M + kappa0 from the
    # solution. The fit to the positions (not to theta) costs a factor ~3, so we allow 5x, plus a 1e-7 floor:
    # at degree 20 `best` is 1e-9, below what positions accurate to ~1e-13 (the solver's) can pin theta' to.
    # The tangent route also inherits the cubic-spline tangent error of points h = 0.005 apart, ~2e-5,
    # hence a 5e-5 floor.
    sol, kappa0, target = known_rod
    s, theta = sol.s.numpy(), sol.theta[0].numpy()
    dtheta = ETA * sol.M[0].numpy() + kappa0.numpy()
    best = np.abs(L.Legendre.fit(s, theta, degree, domain=[0, 1]).deriv()(s) - dtheta).max()
    tol = 5 * best + 1e-7 if theta_from == "positions" else max(5 * best, 5e-5)
    got = theory_inverse(target, ETA, degree=degree, n_nodes=N_FINE, theta_from=theta_from)
    err = (got - kappa0).abs().max().item()
    assert err <= tol, f"theory degree {degree} ({theta_from}) error {err:.2e} > tol {tol:.2e}"


def test_theory_bvp_solves_to_the_closed_form_force(known_rod):
    # Two different equations on one theta fit: the theory's 2nd-order BVP in kappa0' and the closed-form
    # moment of the hanging part must give the same kappa0 (module docstring of rodnet.baselines).
    _, _, target = known_rod
    fit = fit_theta_positions(target.points, target.s, 1.0, 12, THETA0)
    a, b = theory_kappa0(fit, ETA, 301), direct_kappa0(fit, ETA, 301)
    assert (a - b).abs().max().item() <= 1e-7


def test_theory_exact_on_a_polynomial_target_through_theta_prime_zero():
    # The random target's theta is a degree-5 polynomial, so a degree-5 fit is exact; its theta' changes
    # sign (seed 0: theta'(0) = -4.6, theta'(1) = +14.3), where the printed equation divides by theta'.
    target = random_target(0)
    c = target.meta["coefficients"]
    assert c[1] < 0 < sum(k * ck for k, ck in enumerate(c))
    ev = evaluate_e(theory_inverse(target, ETA, degree=5), target, ETA)
    assert ev.converged and ev.e <= 1e-6, ev.e


def test_theory_stays_finite_on_straight_and_closed_shapes():
    from rodnet.targets import circle

    for target in (letter_l(), circle()):  # theta' ~ 0 along the stem; theta(S) - theta(0) = -2 pi
        k = theory_inverse(target, ETA)
        assert torch.isfinite(k).all()


def test_theory_error_grows_with_noise():
    base = random_target(0)
    errs = []
    for sigma in (0.0, 0.001, 0.003):
        target = measure(base, sigma=sigma, seed=1)
        ev = evaluate_e(theory_inverse(target, ETA), target, ETA)
        errs.append(ev.e_clean)
    assert errs[0] < 1e-5 < errs[1] < errs[2], errs
    assert errs[2] > 2 * errs[1]


def _turn_target(sigma, seed):
    """theta(s) = 0.3 + 1.2 tanh((s - 0.5) / 0.15), 101 points at exact s (Simpson), plus noise."""
    fine = np.linspace(0.0, 1.0, 10001)
    theta = 0.3 + 1.2 * np.tanh((fine - 0.5) / 0.15)
    dtheta = 1.2 / 0.15 / np.cosh((fine - 0.5) / 0.15) ** 2
    xy = np.stack([cumulative_simpson(f(theta), x=fine, initial=0.0) for f in (np.cos, np.sin)], axis=1)
    clean = xy[::100]
    noisy = clean + sigma * np.random.default_rng(seed).standard_normal(clean.shape)
    return fine[::100], noisy, fine, theta, dtheta


def test_model_influence_degree_6_underfits_degree_16_overfits():
    # The paper's Fig. model influence: with the tangent-angle regression, degree 6 misses theta itself,
    # degree 16 follows the noise and its theta' swings; degree 11 is in between. RMS errors against the
    # exact theta and theta', averaged over three noise draws.
    th_err, dth_err = {6: 0.0, 11: 0.0, 16: 0.0}, {6: 0.0, 11: 0.0, 16: 0.0}
    for seed in range(3):
        s, pts, fine, theta, dtheta = _turn_target(5e-4, seed)
        for d in th_err:
            fit = fit_theta_tangent(pts, s, 1.0, d, theta0=float(theta[0]))
            th_err[d] += np.sqrt(np.mean((fit.theta(fine) - theta) ** 2)) / 3
            dth_err[d] += np.sqrt(np.mean((fit.theta(fine, 1) - dtheta) ** 2)) / 3
    assert th_err[6] > 2 * th_err[11], th_err
    assert dth_err[16] > 1.5 * dth_err[11], dth_err


def test_direct_reaches_the_noise_floor():
    # Exact s: a fit equal to the clean curve scores E[e] = sigma sqrt(pi/2) (docs/physics.md §6); the truth
    # figure e_clean should sit well below sigma.
    sigma = 0.002
    target = measure(random_target(0), sigma=sigma, seed=3)
    ev = evaluate_e(direct_inverse(target, ETA), target, ETA)
    floor = sigma * math.sqrt(math.pi / 2)
    assert ev.converged
    assert 0.8 * floor <= ev.e <= 1.2 * floor, ev.e / floor
    assert ev.e_clean <= 0.5 * sigma, ev.e_clean / sigma
    theory = evaluate_e(theory_inverse(target, ETA), target, ETA)
    assert ev.e_clean < theory.e_clean


def test_evaluate_e_measures_a_known_offset(known_rod):
    sol, kappa0, target = known_rod
    shifted = Target(points=target.points + [0.0, 1e-3], s=target.s, length=1.0, theta0=THETA0,
                     clean=target.points)
    ev = evaluate_e(kappa0, shifted, ETA)
    assert ev.e == pytest.approx(1e-3, rel=1e-6)  # index-matched: every point is 1e-3 off
    assert ev.e_clean <= 1e-7  # the clean points lie on the curve


def test_evaluate_e_clean_is_the_distance_to_the_curve(known_rod):
    # the clean points moved 1e-3 off the curve along its normal: each is 1e-3 from its foot (the radius of
    # curvature is far larger), in whatever order they come, so e_clean = 1e-3 / S; the design's one e_clean
    # definition gives it (points at their feet, not at their own s)
    sol, kappa0, target = known_rod
    idx = np.arange(0, N_FINE, 10)
    theta = sol.theta[0].numpy()[idx]
    normal = np.stack((-np.sin(theta), np.cos(theta)), axis=1)
    off = np.stack((sol.x[0].numpy()[idx], sol.y[0].numpy()[idx]), axis=1) + 1e-3 * normal
    moved = Target(points=target.points, s=target.s, length=1.0, theta0=THETA0, clean=off[::-1].copy())
    ev = evaluate_e(kappa0, moved, ETA)
    assert ev.e_clean == pytest.approx(1e-3, rel=1e-5)


def test_evaluate_e_interpolates_kappa0_onto_another_grid(known_rod):
    _, kappa0, target = known_rod
    ev = evaluate_e(kappa0[::10], target, ETA, n_nodes=401)
    assert ev.solution.s.numel() == 401 and ev.e <= 1e-6


def test_bad_arguments_are_named():
    target = random_target(0)
    with pytest.raises(ValueError, match="eta"):
        direct_inverse(target, -1.0)
    with pytest.raises(ValueError, match="theta_from"):
        theory_inverse(target, ETA, theta_from="spline")
    with pytest.raises(ValueError, match="n_nodes"):
        theory_inverse(target, ETA, n_nodes=1)
    with pytest.raises(ValueError, match="kappa0"):
        evaluate_e(torch.zeros(3, 4), target, ETA)


class _ExactTheta:
    """theta(s) a known polynomial (anything with .theta(s, derivative), .length and .degree is a fit)."""

    def __init__(self, coefficients):
        self.c = np.asarray(coefficients, dtype=float)
        self.length, self.degree = 1.0, len(coefficients) - 1

    def theta(self, s, derivative=0):
        from numpy.polynomial import polynomial as P

        return P.polyval(np.asarray(s, dtype=float), P.polyder(self.c, derivative) if derivative else self.c)


LOADS = {
    "gravity": (rodnet.Gravity(),),
    "half_gravity": (rodnet.Gravity(0.5),),
    "tip_force": (rodnet.Gravity(), rodnet.TipForce(0.2, -0.3)),
    "tip_follower": (rodnet.Gravity(), rodnet.TipFollowerForce(-0.4)),
    "both": (rodnet.Gravity(), rodnet.TipForce(-0.1, 0.2), rodnet.TipFollowerForce(0.3)),
}


@pytest.mark.parametrize("loads", list(LOADS))
@pytest.mark.parametrize("inverse", [direct_kappa0, theory_kappa0])
def test_loaded_inverses_reproduce_a_known_shape(loads, inverse):
    """Under every load the solver simulates, the kappa0 of the inverse, re-solved forward (another code path:
    shooting on the ODE), gives back the shape it was computed from, and the moment it implies satisfies
    M' = V = Nx sin(theta) - Ny cos(theta) by central differences (N(s) = q (S - s) + P, a follower along the
    shape's tip tangent)."""
    effects = LOADS[loads]
    fit = _ExactTheta([-0.3, 1.5, -4.0, 6.0, -2.0])
    n, eta = 201, 8.0
    s = np.linspace(0.0, 1.0, n)
    kappa0 = inverse(fit, eta, n, effects=effects)
    sol = rodnet.solve(kappa0[None], rodnet.Scene(eta=eta, theta0=float(fit.theta(0.0)), effects=effects),
                       options=rodnet.SolverOptions(tol=1e-12), init=torch.from_numpy(fit.theta(s))[None])
    assert bool(sol.converged[0])
    assert np.abs(sol.theta[0].numpy() - fit.theta(s)).max() <= 1e-8
    # the moment from the constitutive law, differentiated by central differences, is the closed-form shear
    moment = (fit.theta(s, 1) - kappa0.numpy()) / eta
    q, tip = rodnet.baselines.hanging_loads(effects, float(fit.theta(1.0)))
    theta = fit.theta(s)
    shear = (q[0] * (1 - s) + tip[0]) * np.sin(theta) - (q[1] * (1 - s) + tip[1]) * np.cos(theta)
    fd = (moment[2:] - moment[:-2]) / (s[2] - s[0])
    assert np.abs(fd - shear[1:-1]).max() <= 5e-4 * np.abs(shear).max()  # O(h^2) of the differences
    assert abs(moment[-1]) <= 1e-12  # no end torque


@pytest.mark.parametrize("loads", ["tip_force", "tip_follower"])
def test_loaded_direct_inverse_reproduces_a_clean_target(loads):
    """Through the target's own fit: a clean target solved under the load, its direct kappa0 re-solved."""
    effects = LOADS[loads]
    s = torch.linspace(0.0, 1.0, N_FINE, dtype=torch.float64)
    scene = rodnet.Scene(eta=ETA, theta0=THETA0, effects=effects)
    sol = rodnet.solve(_kappa0(s)[None], scene)
    idx = np.arange(0, N_FINE, 20)
    pts = np.stack((sol.x[0].numpy()[idx], sol.y[0].numpy()[idx]), axis=1)
    target = Target(points=pts, s=sol.s.numpy()[idx], length=1.0, theta0=THETA0, clean=pts.copy(), sigma=0.0)
    got = direct_inverse(target, ETA, n_nodes=N_FINE, effects=effects)
    again = rodnet.solve(got[None], scene, init=sol)
    gap = np.abs(np.stack((again.x[0].numpy()[idx], again.y[0].numpy()[idx]), axis=1) - pts).max()
    assert gap <= 1e-8, gap
