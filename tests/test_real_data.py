"""Real measured data: chord-length positions, unknown sigma, rod length and clamp angle, S != 1, many points.

Every target here is made the way a user's data arrive (`rodnet.targets.synthetic`): points at unknown
positions along the curve (their chord length), rounded to pixels or noisy, scaled to unit polyline length,
with no sigma, length or clamp angle given. The truth (`meta["truth"]`) is used only to score.
Floors (docs/physics.md §6): with every point at its nearest point of the curve, the true curve itself scores
floor_distance (about 0.80 sigma for Gaussian noise); a design cannot honestly do much better.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import rodnet
from rodnet.gradients import hermite_curve
from rodnet.targets import Target, from_points, make_target, measure, save_points
from rodnet.targets.curvefit import fit_curve
from rodnet.targets.geometry import chord_length, distance_to_polyline
from rodnet.targets.synthetic import camera_points, chord_protocol

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def truth_distance(res, target) -> float:
    """Mean distance from the true curve (dense) to the designed deformed rod, in the target's units."""
    sol = res.solution
    n = sol.x.shape[1]
    fine = torch.linspace(0.0, res.length, 8 * (n - 1) + 1, dtype=sol.x.dtype)[None]
    curve = hermite_curve(res.length / (n - 1), sol.x, sol.y, sol.theta, fine)[0].numpy()
    return float(distance_to_polyline(target.meta["truth"]["clean_dense"], curve).mean())


# -- camera-like strokes with near-corners ---------------------------------------------------------------------
CAMERA = [("letter_l", 180, 0.0), ("letter_l", 220, 1.0), ("letter_a", 250, 0.0), ("letter_a", 200, 1.0),
          ("letter_u", 150, 1.0), ("letter_c", 200, 0.0)]


@pytest.mark.parametrize("kind, n, sigma_px", CAMERA)
def test_camera_like_stroke_designs_to_its_floor(kind, n, sigma_px):
    target = camera_points(kind, n_points=n, pixels=1000, sigma_px=sigma_px, seed=3)
    truth = target.meta["truth"]
    assert target.s_is_chord and target.sigma is None and not target.length_known
    res = rodnet.design(target, 10.0)
    assert res.converged and res.placement == "project" and res.length_source == "estimated"
    assert res.e <= min(res.e_theory or math.inf, res.e_direct) * (1 + 1e-12)  # no worse than its baselines
    distance = res.e * res.length
    if sigma_px > 0:
        assert distance <= 1.1 * truth["floor_distance"], (distance / truth["floor_distance"])
    else:  # pixel rounding only: the paper reports 1e-4 to 2.5e-3 on its camera-captured letters
        assert res.e <= 5e-4
    assert abs(res.length / truth["length"] - 1) < 5e-3
    assert 0.7 <= res.sigma_estimated / truth["sigma"] <= 1.4


def test_design_is_never_worse_than_its_baselines_even_when_it_stops_at_once():
    target = camera_points("letter_l", n_points=200, sigma_px=1.0, seed=5)
    res = rodnet.design(target, 10.0, max_iter=0)
    assert res.iterations == 0
    assert res.e <= min(res.e_theory or math.inf, res.e_direct, res.e_init) * (1 + 1e-12)


# -- the paper's chord protocol --------------------------------------------------------------------------------
def test_chord_protocol_reaches_the_floor_and_estimates_sigma():
    """Noisy chord-length targets from the paper's generator, scaled to unit polyline length as its code does,
    no sigma given: 3 eta x 4 sigma, one seed per cell."""
    ratios, truths, sigmas = [], [], []
    for i, (eta, sigma) in enumerate([(e, s) for e in (5.0, 10.0, 15.0) for s in (0.0005, 0.001, 0.002, 0.003)]):
        target = chord_protocol(seed=i % 5, sigma=sigma)
        res = rodnet.design(target, eta)
        sig = target.meta["truth"]["sigma"]
        assert res.converged and res.e <= res.e_direct * (1 + 1e-12)
        ratios.append(res.e * res.length / (math.sqrt(math.pi / 2) * sig))
        truths.append(truth_distance(res, target) / sig)
        sigmas.append(res.sigma_estimated / sig)
    assert np.median(ratios) <= 0.85, ratios
    assert np.median(truths) <= 0.5, truths
    assert min(sigmas) >= 0.7 and max(sigmas) <= 1.4, sigmas


def test_sigma_and_length_estimates_on_chord_targets():
    for seed, sigma in ((0, 0.001), (1, 0.002), (2, 0.003), (3, 0.0005)):
        target = chord_protocol(seed=seed, sigma=sigma)
        fit = fit_curve(target.points)
        truth = target.meta["truth"]
        assert 0.7 <= fit.sigma / truth["sigma"] <= 1.4
        # the polyline is inflated by ~ (n-1)^2 sigma^2; the fitted length is not
        assert abs(fit.length / truth["length"] - 1) < 0.005
        assert abs(target.length / truth["length"] - 1) < 0.005
        assert chord_length(target.points)[-1] > truth["length"] * (1 + 0.3 * (100 * sigma) ** 2)


# -- S != 1 ------------------------------------------------------------------------------------------------------
def known_rod_points(length=2.5, eta=0.8, n=161, sigma=0.004, seed=0):
    """Points of a known rod of length S (physical units) hanging under gravity, noisy, chord-length s."""
    s_nodes = torch.linspace(0.0, length, 201, dtype=torch.float64)
    kappa = (1.2 - 1.5 * s_nodes / length + 2.0 * (s_nodes / length) ** 2)[None] / length
    sol = rodnet.solve(kappa, rodnet.Scene(eta=eta, length=length, theta0=0.4))
    s = torch.linspace(0.0, length, n, dtype=torch.float64)[None]
    clean = hermite_curve(length / 200, sol.x, sol.y, sol.theta, s)[0].numpy()
    dense = hermite_curve(length / 200, sol.x, sol.y, sol.theta,
                          torch.linspace(0.0, length, 4001, dtype=torch.float64)[None])[0].numpy()
    noisy = clean + sigma * np.random.default_rng(seed).standard_normal(clean.shape)
    noisy[0] = 0.0  # the clamp is where the rod is held
    return noisy, clean, dense


@pytest.mark.parametrize("length_known", [True, False])
def test_design_on_a_rod_of_length_other_than_one(length_known):
    """e is a distance divided by S once: dividing twice, or stopping at 3x the discrepancy level, fails."""
    length, sigma = 2.5, 0.004
    noisy, clean, dense = known_rod_points(length=length, sigma=sigma)
    target = from_points(noisy, units="physical", length=length if length_known else None, theta0=0.4)
    res = rodnet.design(target, 0.8)
    assert res.converged
    assert res.length == pytest.approx(length, rel=1e-12 if length_known else 5e-3)
    floor = float(distance_to_polyline(noisy, dense).mean())
    assert 0.85 <= res.e * res.length / floor <= 1.05
    pts = target.points  # the design's frame: the user's, the clamp (estimated) at the origin
    assert np.allclose(target.meta["frame"].to_user(pts), noisy, rtol=0, atol=1e-12)
    assert res.e == pytest.approx(float(np.linalg.norm(res.curve.numpy() - pts, axis=1).mean()) / res.length)
    assert 0.7 <= res.sigma_estimated / sigma <= 1.4


def test_file_target_in_physical_units_with_given_length(tmp_path):
    length, sigma = 2.5, 0.004
    noisy, _, dense = known_rod_points(length=length, sigma=sigma)
    path = save_points(tmp_path / "rod_mm.txt", noisy * 1000.0)  # millimetres in the file
    run = tmp_path / "run"
    out = subprocess.run([sys.executable, "scripts/train.py", "scene=file", f"target.path={path}",
                          "target.units=physical", "target.scale=0.001", "target.theta0=0.4", "rod.eta=0.8",
                          f"rod.length={length}", "noise.sigma=0", "tensorboard.enabled=false",
                          f"hydra.run.dir={run}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    m = json.loads((run / "metrics.json").read_text())
    assert m["converged"] and m["length"] == pytest.approx(length) and m["length_source"] == "given"
    assert m["sigma_source"] == "estimated" and 0.7 <= m["sigma_estimated"] / sigma <= 1.4
    floor = float(distance_to_polyline(noisy, dense).mean())
    assert 0.85 <= m["e"] / floor <= 1.05  # a distance in the user's units (m)
    assert "(estimated)" in out.stdout and "length 2.5 (given)" in out.stdout


# -- far starts ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("placement", ["fixed", "project"])
def test_levenberg_marquardt_from_a_far_start_reaches_the_floor(placement):
    """From the theory baseline's kappa0 as the surrogate fits it (far above the floor on noisy data)."""
    clean = make_target("random", seed=1)
    target = measure(clean, sigma=0.002, seed=1, arc_length="known" if placement == "fixed" else "chord",
                     known_sigma=False)
    res = rodnet.design(target, 10.0, init="theory", placement=placement, baselines=False, max_iter=100,
                        keep_remainder=False)
    assert res.e_init > 1.5 * res.e  # it really had to move
    assert res.converged and res.chosen == "iterate" and res.iterations >= 1
    floor = 1.2533 * 0.002 if placement == "fixed" else 0.80 * 0.002
    assert res.e * res.length <= 1.1 * floor


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam", "paper"])
def test_first_order_optimisers_from_a_start_off_the_floor(optimizer):
    """From the paper's theory baseline (well above the floor on noisy data) with a perturbed kappa0."""
    clean = make_target("random", seed=2)
    target = measure(clean, sigma=0.002, seed=4, arc_length="chord", known_sigma=False)
    settings = {"lbfgs": rodnet.LBFGS(), "adam": rodnet.Adam(lr=0.02),
                "paper": rodnet.PaperAdam(lr=0.02, min_iter=400)}[optimizer]
    res = rodnet.design(target, 10.0, init="theory", optimizer=settings, max_iter=400, baselines=False,
                        surrogate_options=dict(degree=10), keep_remainder=False)
    assert res.e_init > 1.5 * res.e
    # they stop at the discrepancy level, 1.05 x the smooth fit's RMS (rodnet/inverse/setup.py), just under it
    assert res.chosen == "iterate" and res.e * res.length <= 1.15 * 0.80 * 0.002


# -- many points, unordered points, honest exits ---------------------------------------------------------------------
def test_ten_thousand_points_design_in_bounded_memory(tmp_path):
    code = (
        "import resource, torch, numpy as np, rodnet\n"
        "torch.set_num_threads(1)\n"
        "from rodnet.targets import make_target, measure, from_points\n"
        "t = measure(make_target('random', seed=1, n_points=10000), sigma=0.002, seed=0, arc_length='chord')\n"
        "f = from_points(t.points)\n"
        "r = rodnet.design(f, 10.0)\n"
        "peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024\n"
        "print(r.converged, r.e, r.sigma_estimated / f.meta['frame'].factor, 1 / f.meta['frame'].factor, peak)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    converged, e, sig, length, peak_mb = out.stdout.split()
    assert converged == "True" and peak_mb and float(peak_mb) < 2048
    # the polyline of 10 000 noisy points is ~20x the rod of length 1; the fit is not fooled: the rod length
    # (which from_points divides by, units="unit") and sigma, in the file's units
    assert abs(float(length) - 1.0) < 0.005 and 0.7 <= float(sig) / 0.002 <= 1.4


def test_unordered_points_are_refused_with_a_clear_error():
    pts = make_target("letter_u", n_points=200).points
    shuffled = pts[np.random.default_rng(0).permutation(len(pts))]
    with pytest.raises(ValueError, match="not in order along a curve"):
        from_points(shuffled)
    from_points(pts)  # in order: fine


def test_a_run_that_does_not_converge_exits_non_zero_and_says_why(tmp_path):
    run = tmp_path / "run"
    # the discrepancy level 0.5 sigma is out of reach, and 2 iterations reach no first-order optimum
    out = subprocess.run([sys.executable, "scripts/train.py", "init=zero", "max_iter=2", "noise.sigma=0.002",
                          "stopping.discrepancy=0.5",
                          "tensorboard.enabled=false", f"hydra.run.dir={run}"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 2
    assert "NOT CONVERGED" in out.stderr and "max_iter" in out.stderr
    m = json.loads((run / "metrics.json").read_text())
    assert m["converged"] is False and m["stop_reason"] == "max_iter"
    assert all((run / f).exists() for f in ("deformed_shape.png", "loss.png", "natural_shape.csv"))


def test_unknown_sigma_stays_unknown_and_a_file_has_no_clean_curve():
    target = from_points(make_target("letter_c").points)
    measured = measure(target, sigma=0.0)
    assert measured.sigma is None and measured.clean is None
    assert isinstance(target, Target) and not target.theta0_known
