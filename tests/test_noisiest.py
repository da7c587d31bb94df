"""The noisiest target (issue 32 §1): the paper's random path at sigma = 0.003, 100 points, sigma not given.

What went wrong, and what each test pins (docs/results/noisiest.md):
- feet on the wrong stretch: where the curled tip passes close to the rod, the fit put a few noisy points'
  feet on the other stretch (their nearest point), and the design, which moves feet only by local Newton
  steps, started from them (the stations made monotone held every later point at the jump): RMS residual
  2.75x sigma_hat, no Levenberg-Marquardt step decreased it, exit 2. `in_order` puts such feet back;
- the smooth fit's smoothing: the P-spline's one weight smoothed the steep tip away (sigma_hat up to 2.6x);
  short Legendre series now compete with it (`_best_fit`).
Every check is against the clean curve the points came from (plain distances), never the fit's own output.
"""

import importlib.util
import statistics
import sys
from pathlib import Path

import numpy as np
import pytest

from rodnet.score import distances
from rodnet.targets import from_points, random_target
from rodnet.targets.curvefit import OUT_OF_ORDER, fit_curve, in_order

ROOT = Path(__file__).resolve().parents[1]
SIGMA = 0.003
PATH_SEED = 9  # benchmarks/noisiest.py's path: bending from 4 to 75 per unit length towards a curled tip


def noisy_copy(k: int) -> tuple[np.ndarray, np.ndarray]:
    clean = random_target(seed=PATH_SEED, n_points=100).points
    return clean + SIGMA * np.random.default_rng(k).standard_normal(clean.shape), clean


def test_in_order_puts_back_feet_that_jumped_and_keeps_ordered_ones():
    u = np.linspace(0.0, 1.0, 40)
    assert np.array_equal(in_order(u), u)
    noisy = u + 0.3 * (u[1] - u[0]) * np.random.default_rng(0).standard_normal(40)  # within a spacing: kept
    assert np.array_equal(in_order(noisy), noisy)
    jumped = u.copy()
    jumped[20:23] = [0.9, 0.91, 0.99]  # three feet on another stretch, a third of the rod away
    fixed = in_order(jumped)
    assert np.allclose(fixed, u, atol=1e-12)  # put back between their neighbours (linear here)
    assert np.array_equal(np.delete(fixed, [20, 21, 22]), np.delete(u, [20, 21, 22]))


def test_fit_keeps_the_feet_of_a_curled_tip_in_order_and_estimates_sigma():
    """Copy 4: with feet by nearest point alone, points 75-77 took feet 0.17-0.29 of the rod further on."""
    pts, clean = noisy_copy(4)
    fit = fit_curve(pts, origin=None)
    spacing = fit.length / (len(pts) - 1)
    back = np.maximum.accumulate(fit.stations) - fit.stations
    assert back.max() < OUT_OF_ORDER * spacing  # no foot behind an earlier one by more than noise moves it
    curve = fit.positions(np.linspace(0.0, fit.length, 4001))
    assert distances(clean, curve).mean() < 0.4 * SIGMA
    assert 0.85 < fit.sigma / SIGMA < 1.2


def test_design_of_the_curled_tip_meets_the_discrepancy_level():
    """Copy 4 stopped at no_decrease, RMS 0.0102 against a level of 0.0037, at commit 99decd2 (before both fixes;
    either alone lets it through here, so the mechanisms are pinned by the tests above and below)."""
    pts, clean = noisy_copy(4)
    import rodnet

    target = from_points(pts)
    res = rodnet.design(target, 15.0, verify=False)
    assert res.converged and res.stop_reason == "discrepancy"
    frame = target.meta["frame"]
    sol = res.solution
    curve = frame.to_user(np.column_stack((sol.x[0].numpy(), sol.y[0].numpy())))
    assert distances(clean, curve).mean() < 0.5 * SIGMA


def _study():
    spec = importlib.util.spec_from_file_location("noisiest", ROOT / "benchmarks" / "noisiest.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["noisiest"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_thirty_noisy_copies_through_train_py_meet_issue_32(tmp_path):
    """The must-hold of issue 32 §1, scored by rodnet.score from what scripts/train.py wrote (about 6 minutes)."""
    study = _study()
    clean = random_target(seed=PATH_SEED, n_points=100).points
    rows = [study.case(f"copy{k}", noisy_copy(k)[0], clean, SIGMA, 15.0, tmp_path, []) for k in range(30)]
    assert sum(r["exit"] == 0 for r in rows) >= 29
    assert 0.9 <= statistics.median(r["sigma_ratio"] for r in rows) <= 1.15
    assert statistics.median(r["truth"] for r in rows) <= 0.4
    assert max(r["truth"] for r in rows) <= 0.7


def test_design_puts_back_feet_that_jumped_to_another_stretch():
    """The design's own guard: a fit whose feet 75-77 sit on the curled tip's other stretch (as the fit put them
    before `in_order`) still designs to the discrepancy level; with those stations made monotone as they were,
    every later point was held at the jump (RMS 2.75x sigma_hat, no_decrease, exit 2)."""
    from dataclasses import replace

    import rodnet
    from rodnet.targets import cache_fit

    pts, clean = noisy_copy(4)
    target = from_points(pts)
    fit = target.meta["curve_fit"][1]
    jumped = fit.stations.copy()
    jumped[75:78] = np.array([0.88, 0.887, 0.999]) * fit.length
    cache_fit(target, replace(fit, stations=jumped))
    res = rodnet.design(target, 15.0, verify=False)
    assert res.converged and res.stop_reason == "discrepancy"
    sol = res.solution
    curve = target.meta["frame"].to_user(np.column_stack((sol.x[0].numpy(), sol.y[0].numpy())))
    assert distances(clean, curve).mean() < 0.5 * SIGMA


def _sigma_too_small_target():
    """The paper's random target at sigma = 0.002 (known arc length), told sigma = 0.0016: the discrepancy level
    is out of reach, the least-squares optimum sits at an RMS of about 1.17 sigma_told (under LACK_OF_FIT)."""
    from rodnet.targets import make_target, measure

    t = measure(make_target("random", seed=0), sigma=0.002, seed=0, arc_length="known")
    t.sigma = 0.0016
    return t


def test_a_stall_at_a_stationary_point_is_converged_and_says_its_rms_over_sigma():
    import rodnet

    t = _sigma_too_small_target()
    res = rodnet.design(t, 10.0, rel_tol=1e-4, verify=False, baselines=False)  # stalls before gtol's first_order
    assert res.stop_reason == "stationary" and res.converged
    assert "x sigma 0.0016" in res.message and "RMS residual" in res.message
    # independently: going on to the first-order optimum buys no more than the model's resolution (1.7e-8)
    full = rodnet.design(t, 10.0, rel_tol=1e-14, verify=False, baselines=False)
    assert full.stop_reason == "first_order"
    rms = np.sqrt(res.loss / 2.0)  # loss: the mean squared residual per point, two components each (fixed)
    assert np.sqrt(full.loss / 2.0) > rms - 1e-7
    assert rms > 0.0016  # above the discrepancy level: converged only as a stationary point


def test_a_stall_that_is_not_stationary_is_not_converged():
    import rodnet

    t = _sigma_too_small_target()
    res = rodnet.design(t, 10.0, rel_tol=0.5, verify=False, baselines=False)  # a stall two steps in
    assert res.stop_reason == "rel_tol" and not res.converged
    full = rodnet.design(t, 10.0, rel_tol=1e-14, verify=False, baselines=False)
    # it was not stationary: going on lowers the RMS residual by far more than the model's resolution
    assert np.sqrt(full.loss / 2.0) < np.sqrt(res.loss / 2.0) - 1e-6
