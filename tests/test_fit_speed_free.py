"""The one theta fit (`rodnet.targets.curvefit.fit_target`) and its closed-form smoothing choice, against answers
computed independently: brute-force penalised least squares on a grid of lambdas, and curves whose theta is known.
No timings here (benchmarks/bench_fit.py measures them)."""

import math

import numpy as np
import pytest

from rodnet.targets import fit_theta_auto, fit_theta_positions, make_target, measure
from rodnet.targets.curvefit import fit_curve, fit_target
from rodnet.targets.geometry import distance_to_polyline
from rodnet.targets.smoothing import GCV_GAMMA, Smoother
from rodnet.targets.synthetic import camera_points


def _problem(m=150, q=14, k=1, seed=0):
    """A smoothing problem with a known answer: a smooth signal in a Gaussian-bump basis, plus noise 0.05."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 1.0, m))
    centres = np.linspace(0.0, 1.0, q)
    j = np.exp(-0.5 * ((t[:, None] - centres[None, :]) / 0.08) ** 2)
    d = np.diff(np.eye(q), n=2, axis=0)
    truth = np.stack([np.sin(2.0 * np.pi * t + c) for c in range(k)], axis=1)
    z = truth + 0.05 * rng.standard_normal((m, k))
    return j, z[:, 0] if k == 1 else z, d.T @ d, 0.05


def _brute(j, z, pen, lams):
    """rss, edf (per right-hand side) and x by a fresh dense solve at each lam."""
    z2 = z.reshape(len(z), -1)
    out = []
    for lam in lams:
        a = j.T @ j + lam * pen
        x = np.linalg.solve(a, j.T @ z2)
        hat = j @ np.linalg.solve(a, j.T)
        out.append((float(((j @ x - z2) ** 2).sum()), float(np.trace(hat)), x))
    return out


@pytest.mark.parametrize("k", [1, 2])
def test_demmler_reinsch_formulas_match_a_dense_solve(k):
    j, z, pen, _ = _problem(k=k)
    sm = Smoother(j, z, pen)
    lams = np.logspace(-6, 4, 11)
    for lam, (rss, edf, x) in zip(lams, _brute(j, z, pen, lams)):
        assert sm.rss(lam) == pytest.approx(rss, rel=1e-8)
        assert sm.edf(lam) == pytest.approx(edf, rel=1e-8)
        np.testing.assert_allclose(sm.solve(lam).reshape(x.shape), x, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("rule", ["gcv", "ubre"])
def test_chosen_lambda_minimises_the_score_over_a_brute_force_grid(rule):
    j, z, pen, sigma = _problem(seed=1)
    m = len(z)
    lams = np.logspace(-8, 6, 561)  # 40 per decade
    brute = _brute(j, z, pen, lams)
    if rule == "gcv":
        scores = [m * rss / (m - GCV_GAMMA * edf) ** 2 for rss, edf, _ in brute]
    else:
        scores = [rss + 2.0 * GCV_GAMMA * sigma**2 * edf for rss, edf, _ in brute]
    sm = Smoother(j, z, pen)
    lam = sm.choose(sigma if rule == "ubre" else None, rule)
    rss, edf, _ = _brute(j, z, pen, [lam])[0]
    chosen = m * rss / (m - GCV_GAMMA * edf) ** 2 if rule == "gcv" else rss + 2.0 * GCV_GAMMA * sigma**2 * edf
    best = int(np.argmin(scores))
    assert chosen <= scores[best] * (1.0 + 1e-9)
    assert abs(math.log10(lam / lams[best])) <= 1.0 / 40  # within one grid step of the brute-force minimum
    assert 0 < best < len(lams) - 1  # a real interior minimum, not the end of the grid


def test_discrepancy_lambda_is_the_largest_whose_rss_reaches_the_noise_level():
    j, z, pen, sigma = _problem(seed=3)
    m = len(z)
    sm = Smoother(j, z, pen)
    lam = sm.choose(sigma, "discrepancy")
    rss, edf, _ = _brute(j, z, pen, [lam])[0]
    assert rss == pytest.approx(sigma**2 * (m - edf), rel=1e-6)
    bigger = [rss - sigma**2 * (m - edf) for rss, edf, _ in _brute(j, z, pen, lam * np.logspace(0.01, 6, 60))]
    assert min(bigger) > 0  # every smoother fit misses the noise level


def test_discrepancy_falls_back_to_gcv_when_no_fit_reaches_the_noise_level():
    j, z, pen, sigma = _problem(seed=2)  # this draw's unpenalised rss is above sigma^2 (m - q)
    m, q = j.shape
    rss0 = _brute(j, z, pen, [0.0])[0][0]
    assert rss0 > sigma**2 * (m - q)
    sm = Smoother(j, z, pen)
    assert sm.choose(sigma, "discrepancy") == sm.choose(None, "gcv")


def test_rules_that_need_sigma_refuse_to_run_without_it():
    j, z, pen, _ = _problem()
    with pytest.raises(ValueError, match="sigma"):
        Smoother(j, z, pen).choose(None, "ubre")
    with pytest.raises(ValueError, match="rule"):
        Smoother(j, z, pen).choose(0.1, "aic")


def _truth(seed):
    """The paper's random target: theta is the degree-5 polynomial of its coefficients."""
    clean = make_target("random", seed=seed)
    c = clean.meta["coefficients"]

    def theta(s, k=0):
        return sum(math.perm(i, k) * ci * s ** (i - k) for i, ci in enumerate(c) if i >= k)
    return clean, theta


def test_fixed_fit_of_clean_points_recovers_theta_and_its_derivative():
    clean, theta = _truth(3)
    fit = fit_target(measure(clean, sigma=0.0))
    s = np.linspace(0.0, 1.0, 401)
    assert fit.placement == "fixed" and np.array_equal(fit.stations, clean.s)
    assert np.abs(fit.theta(s) - theta(s)).max() <= 1e-10
    assert np.abs(fit.theta(s, 1) - theta(s, 1)).max() <= 1e-8
    assert np.abs(fit.positions(clean.s) - clean.points).max() <= 1e-13


def test_fixed_fit_of_noisy_points_lies_near_the_clean_curve_and_estimates_sigma():
    """The paper protocol (exact s, sigma known): the fitted curve is far closer to the truth than the noise."""
    for seed, sigma in ((0, 0.001), (4, 0.002), (7, 0.005)):
        clean, theta = _truth(seed)
        target = measure(clean, sigma=sigma, seed=seed)
        fit = fit_target(target)
        dense = make_target("random", seed=seed, n_points=4001).points
        assert distance_to_polyline(fit.positions(np.linspace(0.0, 1.0, 2001)), dense).mean() <= 0.35 * sigma
        assert 0.85 <= fit.sigma / sigma <= 1.15
        assert fit.n_obs == 2 * target.n and 3 <= fit.edf <= 15
        s = np.linspace(0.0, 1.0, 201)  # theta' carries the noise one derivative amplified, still well below 1
        assert np.sqrt(np.mean((fit.theta(s, 1) - theta(s, 1)) ** 2)) <= 300 * sigma


def test_fixed_fit_scores_no_worse_than_any_brute_force_degree():
    """The choice between the penalised series and its truncations against a brute-force reference:
    nonlinear least-squares fits of every Legendre degree (`fit_theta_positions`). With sigma known, the fit's
    BIC rss + log(m) sigma^2 edf is no worse than the best degree's; where the fit is such a truncated series
    (lam = 0) it is that degree's fit."""
    sigma = 0.002
    truncated = 0
    for seed in range(6):
        target = measure(make_target("random", seed=seed), sigma=sigma, seed=seed)
        fit = fit_target(target)
        weight = math.log(fit.n_obs) * sigma**2
        brute = []
        for k in range(2, 16):
            fk = fit_theta_positions(target.points, target.s, 1.0, k, target.theta0)
            brute.append((fk.rss + weight * k, k, fk.rss))
        best_score, best_k, best_rss = min(brute)
        assert fit.rss + weight * fit.edf <= best_score * (1.0 + 1e-4)
        if fit.lam == 0.0:
            truncated += 1
            assert fit.edf == pytest.approx(best_k) and fit.rss == pytest.approx(best_rss, rel=1e-6)
    assert truncated >= 3  # these targets' theta is a degree-5 polynomial


def test_unknown_sigma_and_unknown_clamp_angle_are_estimated():
    clean, _ = _truth(5)
    target = measure(clean, sigma=0.002, seed=1, known_sigma=False)
    target.theta0_known = False
    fit = fit_target(target)
    wrapped = (fit.theta0 - clean.theta0 + math.pi) % (2.0 * math.pi) - math.pi  # the branch is the fit's own
    assert fit.theta0_estimated and abs(wrapped) <= 0.05
    assert 0.85 <= fit.sigma / 0.002 <= 1.15


def test_fit_target_fits_once_and_refits_when_the_data_change():
    clean, _ = _truth(1)
    target = measure(clean, sigma=0.002, seed=0)
    first = fit_target(target)
    assert fit_target(target) is first
    target.sigma = 0.004  # a different noise level is a different smoothing choice
    second = fit_target(target)
    assert second is not first and second.edf <= first.edf
    assert "curve_fit" not in measure(target, sigma=0.001, seed=2).meta


def test_fit_theta_auto_is_the_same_fit_on_bare_arrays():
    clean, _ = _truth(2)
    t = measure(clean, sigma=0.002, seed=0)
    a = fit_theta_auto(t.points, t.s, t.length, t.theta0, t.sigma)
    b = fit_curve(t.points, t.s, t.length, t.theta0, t.sigma, placement="fixed")
    np.testing.assert_array_equal(a.coef, b.coef)


def test_ten_thousand_exact_points_fit():
    """scipy's smoothing-spline GCV, the old start, failed here ('the problem is ill-posed')."""
    clean = make_target("random", seed=1, n_points=10000)
    fit = fit_target(measure(clean, sigma=0.002, seed=0))
    dense = make_target("random", seed=1, n_points=4001).points
    assert 0.95 <= fit.sigma / 0.002 <= 1.05
    assert distance_to_polyline(fit.positions(np.linspace(0.0, 1.0, 2001)), dense).mean() <= 0.05 * 0.002


def test_fit_target_picks_the_placement_from_what_the_target_knows():
    clean = make_target("random", seed=0)
    exact = fit_target(measure(clean, sigma=0.002, seed=0))
    assert exact.placement == "fixed" and not exact.length_estimated
    chord_target = measure(clean, sigma=0.002, seed=0, arc_length="chord")
    chord = fit_target(chord_target)
    assert chord.placement == "project" and chord.length_estimated
    assert chord_target.length > 1.02 and abs(chord.length - 1.0) < 0.01  # the polyline is inflated, the fit not
    # every point's normal residual (the first's too: the clamp is known, the first point is a measurement)
    # and the tip's tangential one
    assert chord.n_obs == chord_target.n + 1 and np.all(np.diff(chord.stations) > -1e-3)
    camera = camera_points("letter_l", n_points=190, sigma_px=1.0, seed=3)  # from_points fitted it for theta0
    assert fit_target(camera) is camera.meta["curve_fit"][1]
