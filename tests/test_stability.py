"""Stability of equilibria and the loading-path check, against closed forms and an independent solver.

Independent answers used here: Greenhill's self-weight column (first zero of the Bessel function J_{-1/3}),
Euler's tip-loaded column (pi^2/4), the collocation reference of rodnet/reference.py, and designs built with the
direct statics inverse by plain quadrature (docs/physics.md §3), not with rodnet.baselines.

The batched checks are also compared, rod by rod, with `reference_stability` and `reference_loading` below: the
per-rod code path they replaced (scipy's tridiagonal eigensolver and banded Cholesky, one rod at a time), kept
here as the reference and for benchmarks/bench_verify.py.
"""

import math

import numpy as np
import pytest
import torch
from numpy.polynomial import polynomial as P
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import CubicSpline
from scipy.linalg import cho_solve_banded, cholesky_banded, eigh_tridiagonal
from scipy.optimize import brentq
from scipy.special import jv

import rodnet
from rodnet import Scene
from rodnet.reference import bvp_reference
from rodnet.stability import (
    _as_rows,
    _carried,
    _kappa_rows,
    _loads,
    reached_by_loading,
    stability,
    verify_design,
)
from rodnet.tridiagonal import count_below, lowest, solve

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
    ref = bvp_reference(lambda s: kappa(np.asarray(s)), 12.0, n_eta=8, tol=1e-8)(report.s.numpy())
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


# -- the per-rod reference: the code path the batched checks replaced ---------------------------------------
def _ref_lowest(w_tt, eta, h, length):
    """S^2 lambda_1, the count of eigenvalues <= 0 and the mode (n,) of -u'' + eta W_tt u for one rod."""
    n = len(w_tt)
    mass = np.full(n - 1, h)
    mass[-1] = h / 2
    diag = np.full(n - 1, 2.0 / h)
    diag[-1] = 1.0 / h
    diag = (diag + eta * mass * w_tt[1:]) / mass
    off = -1.0 / h / np.sqrt(mass[:-1] * mass[1:])
    values, vectors = eigh_tridiagonal(diag, off, select="i", select_range=(0, 0))
    negative = eigh_tridiagonal(diag, off, eigvals_only=True, select="v", select_range=(-np.inf, 0.0))
    u = np.concatenate(([0.0], vectors[:, 0] / np.sqrt(mass)))
    return float(values[0]) * length**2, len(negative), u / u[np.argmax(np.abs(u))]


def _ref_positions(theta, h):
    x = np.concatenate(([0.0], np.cumsum(0.5 * h * (np.cos(theta[1:]) + np.cos(theta[:-1])))))
    y = np.concatenate(([0.0], np.cumsum(0.5 * h * (np.sin(theta[1:]) + np.sin(theta[:-1])))))
    return np.stack((x, y), axis=-1)


def _ref_residual(theta, kappa, eta, h, length, q, p):
    x, y = _ref_positions(theta, h).T

    def tail(v):
        c = np.concatenate(([0.0], np.cumsum(0.5 * h * (v[1:] + v[:-1]))))
        return c[-1] - c

    rest = length - np.arange(len(theta)) * h
    moment = ((tail(x) - rest * x) * q[1] - (tail(y) - rest * y) * q[0] + (x[-1] - x) * p[1]
              - (y[-1] - y) * p[0])
    return float(np.abs(np.gradient(theta, h, edge_order=2) - kappa - eta * moment).max())


def reference_stability(kappa0, scene, theta, margin=0.0):
    """`stability`, one rod at a time: dict of numpy arrays (B,) min_eigenvalue, morse_index, stable,
    equilibrium_residual and mode (B, N)."""
    th = _as_rows(theta, "theta")
    b, n = th.shape
    length = float(scene.length)
    eta, _, q, p = _loads(scene, b)
    kap = _kappa_rows(kappa0, n, length, b)
    h = length / (n - 1)
    fx, fy = _carried(np.linspace(0.0, length, n), length, q, p)
    out = dict(min_eigenvalue=np.empty(b), morse_index=np.empty(b, dtype=np.int64), mode=np.empty((b, n)),
               equilibrium_residual=np.empty(b))
    for r in range(b):
        w_tt = fx * np.cos(th[r]) + fy * np.sin(th[r])
        lam, out["morse_index"][r], out["mode"][r] = _ref_lowest(w_tt, eta[r], h, length)
        if n >= 21 and (n - 1) % 2 == 0:
            lam = (4 * lam - _ref_lowest(w_tt[::2], eta[r], 2 * h, length)[0]) / 3
        out["min_eigenvalue"][r] = lam
        out["equilibrium_residual"][r] = _ref_residual(th[r], kap[r], eta[r], h, length, q, p)
    out["stable"] = out["min_eigenvalue"] > margin
    return out


class _RefEnergy:
    """eta E_h of one rod; unknowns theta_1..theta_{n-1}."""

    def __init__(self, kappa_mean, theta0, s, length, q, p):
        self.h = s[1] - s[0]
        self.hk = self.h * kappa_mean
        self.theta0 = theta0
        self.w = np.full(len(s), self.h)
        self.w[0] = self.w[-1] = self.h / 2
        self.fx, self.fy = _carried(s, length, q, p)

    def full(self, u):
        return np.concatenate(([self.theta0], u))

    def value(self, u, eta):
        th = self.full(u)
        bend = np.sum((np.diff(th) - self.hk) ** 2) / (2 * self.h)
        return bend + eta * np.sum(self.w * (-self.fx * np.cos(th) - self.fy * np.sin(th)))

    def derivatives(self, u, eta):
        th = self.full(u)
        strain = (np.diff(th) - self.hk) / self.h
        grad = np.zeros(len(th))
        grad[1:] += strain
        grad[:-1] -= strain
        c, sn = np.cos(th), np.sin(th)
        grad += eta * self.w * (self.fx * sn - self.fy * c)
        diag = np.full(len(th), 2.0 / self.h)
        diag[-1] = 1.0 / self.h
        diag += eta * self.w * (self.fx * c + self.fy * sn)
        band = np.zeros((2, len(th) - 1))
        band[0, 1:] = -1.0 / self.h
        band[1] = diag[1:]
        return grad[1:], band


def _ref_minimise(energy, u, eta, max_iter=100):
    f = energy.value(u, eta)
    escapes = 0
    for _ in range(max_iter):
        grad, band = energy.derivatives(u, eta)
        shift = 0.0
        for _ in range(60):
            shifted = band.copy()
            shifted[1] += shift
            try:
                factor = cholesky_banded(shifted)
                break
            except np.linalg.LinAlgError:
                shift = max(4 * shift, 1e-6 * float(np.abs(band[1]).max()))
        step = -cho_solve_banded((factor, False), grad)
        small = np.abs(step).max() < 1e-11
        if small and shift == 0.0:
            return u, True
        if small:
            if escapes >= 4:
                return u, False
            escapes += 1
            _, vec = eigh_tridiagonal(band[1], band[0, 1:], select="i", select_range=(0, 0))
            step = 0.1 * vec[:, 0] / np.abs(vec[:, 0]).max()
        elif shift == 0.0 and np.abs(step).max() < 1e-6:
            u = u + step
            f = energy.value(u, eta)
            continue
        alpha = 1.0
        for _ in range(40):
            trial = u + alpha * step
            f_trial = energy.value(trial, eta)
            if np.isfinite(f_trial) and f_trial <= f + 1e-4 * alpha * float(grad @ step):
                break
            alpha *= 0.5
        else:
            return u, False
        u, f = trial, f_trial
    return u, False


def _ref_load_path(energy, u, eta_end, length, max_turn, max_steps):
    eta, step = 0.0, min(eta_end, 0.25 / length**3)
    u_prev, eta_prev = u.copy(), 0.0
    steps = snaps = 0
    floor = 1e-4 * max(eta_end, 1e-12)
    while eta < eta_end:
        if steps >= max_steps:
            return u, steps, snaps, False
        target = min(eta + step, eta_end)
        slope = (u - u_prev) / (eta - eta_prev) if eta > eta_prev else 0.0 * u
        pred = u + slope * (target - eta)
        new, ok = _ref_minimise(energy, pred, target)
        turn = np.abs(new - pred).max() if ok else np.inf
        if turn > max_turn and step > floor:
            step *= 0.5
            continue
        if not ok:
            return u, steps, snaps, False
        snaps += turn > max_turn
        u_prev, eta_prev, u, eta = u, eta, new, target
        steps += 1
        if turn < 0.5 * max_turn:
            step *= 1.5
    return u, steps, snaps, True


def reference_loading(kappa0, scene, theta_target, tol=1e-2, max_turn=0.3, max_steps=2000):
    """`reached_by_loading` on its default grid, one rod at a time: dict of numpy arrays reached, distance,
    steps, snaps (B,) and theta (B, n)."""
    th = _as_rows(theta_target, "theta_target")
    b, n = th.shape
    length = float(scene.length)
    eta, theta0, q, p = _loads(scene, b)
    n_nodes = (n - 1) * math.ceil(400 / (n - 1)) + 1
    s_fine = np.linspace(0.0, length, n_nodes)
    h = s_fine[1] - s_fine[0]
    kap = _kappa_rows(kappa0, 2 * n_nodes - 1, length, b)
    kappa_mean = (kap[:, 0:-2:2] + 4 * kap[:, 1::2] + kap[:, 2::2]) / 6
    target = CubicSpline(np.linspace(0.0, length, n), th, axis=1)(s_fine)
    out = dict(theta=np.empty((b, n_nodes)), distance=np.empty(b), steps=np.zeros(b, dtype=np.int64),
               snaps=np.zeros(b, dtype=np.int64))
    for r in range(b):
        energy = _RefEnergy(kappa_mean[r], float(theta0[r]), s_fine, length, q, p)
        natural = theta0[r] + np.concatenate(([0.0], np.cumsum(h * kappa_mean[r])))
        u, out["steps"][r], out["snaps"][r], ok = _ref_load_path(energy, natural[1:], float(eta[r]), length,
                                                                  max_turn, max_steps)
        out["theta"][r] = energy.full(u)
        gap = np.linalg.norm(_ref_positions(out["theta"][r], h) - _ref_positions(target[r], h), axis=-1)
        out["distance"][r] = gap.max() if ok else np.inf
    out["reached"] = out["distance"] <= tol * length
    return out


def mixed_rods(n: int = 201):
    """A batch of B = 9 rods of every kind on N = n nodes: kappa0 (9, n), theta (9, n), Scene (per-rod eta and
    theta0). Direct designs of paper-grid targets at eta = 15: seed 0 stable and reached; seeds 2 and 3 stable
    but not reached by loading; seed 5 unstable, an equilibrium past a fold; seed 951 reached across two snaps.
    Then seed 1 at eta = 5, an upward column below and past Greenhill's load (the latter a saddle that loading
    must leave sideways), and an unloaded rod (eta = 0, no load step)."""
    cases = ((0, 15.0), (2, 15.0), (3, 15.0), (5, 15.0), (951, 15.0), (1, 5.0), (4, 0.0))
    rows = [direct_design(seed, eta, n) for seed, eta in cases]
    kappa = [k for k, _, _ in rows]
    theta = [t for _, t, _ in rows]
    kappa[6:6] = [torch.zeros(n)] * 2
    theta[6:6] = [torch.full((n,), UP)] * 2
    eta = [15.0, 15.0, 15.0, 15.0, 15.0, 5.0, 7.0, 8.7, 0.0]
    theta0 = [float(t[0]) for t in theta]
    return torch.stack(kappa), torch.stack(theta), Scene(eta=torch.tensor(eta), theta0=torch.tensor(theta0))


def test_batched_stability_matches_the_per_rod_reference():
    # tolerances: eigenvalues 1e-8 relative or 1e-10 absolute (the rounding floor of the N = 201 operator,
    # |T| ~ 1.6e5, is ~3e-11); the mode 1e-7 (eigenvector error ~ residual / gap)
    kappa, theta, scene = mixed_rods()
    got = stability(kappa, scene, theta)
    ref = reference_stability(kappa, scene, theta)
    assert got.stable.tolist() == ref["stable"].tolist() == [True, True, True, False, True, True, True, False, True]
    assert got.morse_index.tolist() == ref["morse_index"].tolist()
    np.testing.assert_allclose(got.min_eigenvalue.numpy(), ref["min_eigenvalue"], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(got.mode.numpy(), ref["mode"], atol=1e-7)
    np.testing.assert_allclose(got.equilibrium_residual.numpy(), ref["equilibrium_residual"], rtol=1e-9,
                               atol=1e-12)


def test_batched_loading_matches_the_per_rod_reference():
    # tolerances: loading_distance and the loaded shape within 1e-6; reached identical
    kappa, theta, scene = mixed_rods()
    got = reached_by_loading(kappa, scene, theta)
    ref = reference_loading(kappa, scene, theta)
    reached = [True, False, False, False, True, True, True, False, True]
    assert got.reached.tolist() == ref["reached"].tolist() == reached
    np.testing.assert_allclose(got.distance.numpy(), ref["distance"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.theta.numpy(), ref["theta"], rtol=0, atol=1e-6)
    assert got.snaps.tolist() == ref["snaps"].tolist() and got.snaps[4] == 2  # seed 951 snaps twice
    assert got.steps[-1] == 0  # unloaded


def test_batched_loading_under_a_tip_force_matches_the_reference():
    # a dead tip force with both components (W depends on cos and sin): the general load terms
    kappa, theta, _ = mixed_rods(101)
    kappa, theta = kappa[[0, 1, 5, 6]], theta[[0, 1, 5, 6]]
    scene = Scene(eta=torch.tensor([15.0, 15.0, 5.0, 7.0]), theta0=theta[:, 0], tip_force=(0.2, 0.1))
    got = reached_by_loading(kappa, scene, theta)
    ref = reference_loading(kappa, scene, theta)
    assert got.reached.tolist() == ref["reached"].tolist()
    np.testing.assert_allclose(got.distance.numpy(), ref["distance"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.theta.numpy(), ref["theta"], rtol=0, atol=1e-6)
    st, rs = stability(kappa, scene, theta), reference_stability(kappa, scene, theta)
    np.testing.assert_allclose(st.min_eigenvalue.numpy(), rs["min_eigenvalue"], rtol=1e-8, atol=1e-10)


def test_verify_design_of_a_batch_gives_each_rod_its_own_verdict():
    kappa, theta, scene = mixed_rods()

    class Designed:  # the designed equilibria, as the design engine holds them
        pass

    sol = Designed()
    sol.theta, sol.kappa0, sol.converged, sol.residual = theta, kappa, torch.ones(9, dtype=torch.bool), [0.0] * 9
    verdict = verify_design(None, scene, sol, space=False)  # the plane alone, against the planar per-rod code
    ref_st, ref_ld = reference_stability(kappa, scene, theta), reference_loading(kappa, scene, theta)
    assert verdict["stable"] == ref_st["stable"].tolist()
    assert verdict["reached_by_loading"] == ref_ld["reached"].tolist()
    assert verdict["morse_index"] == ref_st["morse_index"].tolist()
    np.testing.assert_allclose(verdict["loading_distance"], ref_ld["distance"], rtol=0, atol=1e-6)
    parts = verdict["warning"].split(" | ")
    assert [p.split(":")[0] for p in parts] == ["rod 1", "rod 2", "rod 3", "rod 7"]
    assert "unstable" in parts[2] and "unstable" not in parts[0]
    # by default the out-of-plane modes of the round rod are judged too: the in-plane verdict stays the planar one
    both = verify_design(None, scene, sol)
    assert both["stable_in_plane"] == ref_st["stable"].tolist() and both["min_eigenvalue"] == verdict["min_eigenvalue"]
    assert both["stable"] == [a and b >= 0 for a, b in zip(both["stable_in_plane"], both["min_eigenvalue_space"])]


def test_tridiagonal_solve_names_the_indefinite_rods():
    # four rods in one call, the second and the last indefinite: the others solved as alone (against a dense
    # solve, 1e-12 relative), and the factorisation resumes after each indefinite one
    rng = np.random.default_rng(1)
    m = 7
    off = -np.ones(m - 1)
    d = 2.5 + rng.random((4, m))
    d[1, 3] = -1.0
    d[3, -1] = 0.1
    r = rng.random((4, m))
    x, pd = solve(d, off, r)
    assert pd.tolist() == [True, False, True, False]
    for k in (0, 2):
        dense = np.diag(d[k]) + np.diag(off, 1) + np.diag(off, -1)
        np.testing.assert_allclose(x[k], np.linalg.solve(dense, r[k]), rtol=1e-12)


def test_lowest_eigenpair_falls_back_to_lapack_and_agrees():
    # with no inverse iteration allowed every rod goes to LAPACK; with it, the same pair (1e-10 relative)
    rng = np.random.default_rng(2)
    diag, off = 2.0 + rng.normal(size=(3, 40)), -np.ones(39)
    values, vectors = lowest(diag, off)
    fallback, fvectors = lowest(diag, off, max_iter=0)
    for k in range(3):
        ref = eigh_tridiagonal(diag[k], off, eigvals_only=True, select="i", select_range=(0, 0))[0]
        assert abs(values[k] - ref) < 1e-10 * (1 + abs(ref)) and fallback[k] == pytest.approx(ref, rel=1e-12)
        assert abs(abs(vectors[k] @ fvectors[k]) - 1) < 1e-10


def test_sturm_count_matches_the_eigenvalues():
    # the number of eigenvalues below each rod's shift, against numpy's dense eigenvalues
    rng = np.random.default_rng(3)
    diag, off = rng.normal(size=(5, 30)), -np.ones(29)
    shift = rng.normal(size=5)
    counts = count_below(diag, off, shift)
    for k in range(5):
        eig = np.linalg.eigvalsh(np.diag(diag[k]) + np.diag(off, 1) + np.diag(off, -1))
        assert counts[k] == int((eig < shift[k]).sum())


# -- a follower load: the linearised dynamics (docs/physics.md §3.7) ------------------------------------------

def test_dynamic_stability_of_the_unloaded_cantilever_is_its_first_frequency():
    """Small motions of a straight unloaded rod are the Euler-Bernoulli cantilever's: S^4 rho A omega_1^2 / (E I)
    = 1.87510^4 (the root of 1 + cos b cosh b = 0), whatever the length and the direction it points."""
    from rodnet.stability import dynamic_stability

    for length, theta0 in ((1.0, 0.0), (2.5, 1.2)):
        n = 201
        rep = dynamic_stability(np.zeros(n), Scene(eta=3.0, length=length, theta0=theta0, effects=()),
                                np.full(n, theta0))
        assert bool(rep.stable[0]) and int(rep.morse_index[0]) == 0
        assert float(rep.min_eigenvalue[0]) == pytest.approx(brentq(lambda b: 1 + math.cos(b) * math.cosh(b),
                                                                    1.5, 2.5) ** 4, rel=1e-3)


def test_beck_column_flutters_without_an_adjacent_equilibrium():
    """Beck's column: a straight cantilever under a compressive tip follower force P, no gravity. The static
    (adjacent-equilibrium) test never fails; the rod flutters at P S^2 / (E I) = 20.05 (Beck 1952). Here
    P S^2 / (E I) = -eta F S^2 with F the tension in rho A g units."""
    from rodnet.scene import TipFollowerForce
    from rodnet.stability import dynamic_stability

    length, n = 2.0, 201
    for load, stable in ((19.6, True), (20.5, False)):
        scene = Scene(eta=1.0, length=length, effects=(TipFollowerForce(-load / length**2),))
        rep = dynamic_stability(np.zeros(n), scene, np.zeros(n))
        assert bool(rep.stable[0]) is stable, load
        assert float(rep.min_eigenvalue[0]) > 0  # unstable by flutter (a complex pair), not by divergence
        assert float(rep.equilibrium_residual[0]) < 1e-12  # the straight rod is an equilibrium of the load
    pulled = dynamic_stability(np.zeros(n), Scene(eta=1.0, length=length, effects=(TipFollowerForce(25.0),)),
                               np.zeros(n))
    assert bool(pulled.stable[0])  # a tension along the tip only stiffens it


def test_dynamic_stability_agrees_with_the_energy_test_for_dead_loads():
    """Greenhill's column (a straight rod clamped pointing up under its own weight) buckles at eta S^3 = 7.837:
    for a conservative load the linearised dynamics and the second variation give the same verdict."""
    from rodnet.stability import dynamic_stability

    n = 201
    for eta in (7.6, 8.1):
        scene = Scene(eta=eta, theta0=math.pi / 2)
        theta = np.full(n, math.pi / 2)
        dyn, energy = dynamic_stability(np.zeros(n), scene, theta), rodnet.stability(np.zeros(n), scene, theta)
        assert bool(dyn.stable[0]) == bool(energy.stable[0]) == (eta < 7.837)
        assert np.sign(float(dyn.min_eigenvalue[0])) == np.sign(float(energy.min_eigenvalue[0]))


def test_a_follower_design_gets_a_verdict():
    """verify_design on a hanging rod with a tip follower: both verdicts, from the dynamic test and the load
    path; a compressive follower far past Beck's load flutters and the warning says why."""
    from rodnet.scene import Gravity, TipFollowerForce

    n = 101
    kappa0 = torch.as_tensor(3 * np.sin(4 * np.linspace(0.0, 1.0, n)) - 1)[None]
    verdicts = []
    for tension in (-0.2, -3.0):
        scene = Scene(eta=10.0, effects=(Gravity(), TipFollowerForce(tension)))
        sol = rodnet.solve(kappa0, scene)
        verdicts.append(rodnet.verify_design(kappa0, scene, sol))
    mild, hard = verdicts
    assert mild["stable"] is True and mild["reached_by_loading"] is True and mild["warning"] is None
    assert mild["min_eigenvalue"] > 0 and mild["loading_distance"] < 1e-6
    assert hard["stable"] is False and hard["reached_by_loading"] is False
    assert "linearised dynamics" in hard["warning"] and "not real" in hard["warning"]


def test_a_zero_follower_gets_the_energy_tests_verdict():
    """With a follower of zero tension the scene is conservative, so the dynamic verdicts must agree with the
    energy ones, which share no code with them: on a design whose equilibrium is not the one loading from
    eta = 0 reaches (seed 2, eta = 12 at N = 101: the design follows the target's branch), both say stable and
    not reached, with end distances within a few per cent."""
    from rodnet.scene import Gravity, TipFollowerForce
    from rodnet.targets import make_target, measure

    target = measure(make_target("random", seed=2), sigma=0.001, seed=2)
    res = rodnet.design(target, 12.0, max_iter=5, n_nodes=101, verify=False)
    kappa0, sol = res.kappa0[None].double(), res.solution
    energy = verify_design(kappa0, Scene(eta=12.0), sol, space=False)  # in the plane, as the dynamic test judges
    dynamic = verify_design(kappa0, Scene(eta=12.0, effects=(Gravity(), TipFollowerForce(0.0))), sol)
    assert energy["stable"] is dynamic["stable"] is True
    assert energy["reached_by_loading"] is dynamic["reached_by_loading"] is False
    assert dynamic["loading_distance"] == pytest.approx(energy["loading_distance"], rel=0.05)
