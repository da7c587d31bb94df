"""Calibration of eta from a rod of known natural shape hanging under gravity (`rodnet.calibrate`).

The measured rods come from an independent solver, `rodnet.reference`: scipy's `solve_bvp` on the paper's full
6-state ODE (`eq:ODE`, `eq:clamped_BC`, `eq:free_BC`), followed from eta = 0 by continuation. Nothing below uses
rodnet's solver to make its data, only to read them back.
"""

from __future__ import annotations

import functools
import json
import math
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import rodnet
from rodnet.calibrate import PARAMETERS, _Group, _spec, youngs_modulus_from_eta
from rodnet.reference import bvp_reference
from rodnet.sensitivity import parameter_jacobian
from rodnet.targets import Target, from_points, make_target
from rodnet.targets.geometry import chord_length
from rodnet.targets.image import render_stroke

NATURAL = {"straight": None, "curved": lambda s: 1.5 + 2.0 * np.asarray(s)}


@functools.cache
def hanging_rod(shape: str, eta: float, length: float = 1.0, theta0: float = 0.0):
    """The hanging rod by collocation (`rodnet.reference`): a function s -> (theta, M, V, T, x, y), cached."""
    return bvp_reference(NATURAL[shape], eta, length, theta0, n_eta=12, tol=1e-10, n_mesh=401)


def sag_points(shape: str, eta: float, n: int = 101, length: float = 1.0,
               theta0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0.0, length, n)
    q = hanging_rod(shape, eta, length, theta0)(s)
    return np.stack((q[4], q[5]), 1), s


def noisy(points: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    p = points + sigma * np.random.default_rng(seed).standard_normal(points.shape)
    return p - p[0]  # the frame's origin is the first measured point, as every loader puts it


# -- recovery ------------------------------------------------------------------------------------------------

def test_recovers_eta_from_independent_sag_data():
    """Straight and curved rods, eta in {2, 10, 40}, sigma in {0, 0.001}, exact arc lengths: one batch."""
    cases, targets, naturals = [], [], []
    for shape in NATURAL:
        for eta in (2.0, 10.0, 40.0):
            pts, s = sag_points(shape, eta)
            for sigma in (0.0, 0.001):
                cases.append((shape, eta, sigma))
                targets.append(Target(points=noisy(pts, sigma, seed=int(eta)), s=s, length=1.0, theta0=0.0))
                naturals.append(NATURAL[shape])
    results = rodnet.calibrate(targets, natural=naturals)
    for (shape, eta, sigma), res in zip(cases, results):
        err = abs(res.eta / eta - 1)
        assert res.converged, (shape, eta, sigma, res.stop_reason, res.message)
        assert res.placement == "fixed" and res.length_source == "given" and res.theta0_source == "given"
        if sigma == 0:
            assert err <= 1e-6, (shape, eta, err)
            assert res.sigma_estimated <= 1e-8
        else:
            assert err <= 0.02, (shape, eta, err)
            assert res.sigma_estimated == pytest.approx(sigma, rel=0.2)
            assert res.eta_ci95[0] < res.eta < res.eta_ci95[1]
            assert res.eta_stderr / res.eta < 0.01
        assert res.eta_L3 == pytest.approx(res.eta * res.length**3)


def test_chord_length_points_with_an_unknown_length_and_a_natural_shape_from_csv(tmp_path):
    """Real data: positions along the rod unknown, the length unknown; kappa0 read from natural.path."""
    path = tmp_path / "kappa0.csv"
    s_tab = np.linspace(0.0, 1.2, 61)
    np.savetxt(path, np.column_stack((s_tab, NATURAL["curved"](s_tab))), delimiter=",", header="s,kappa0",
               comments="")
    pts, _ = sag_points("curved", 10.0)
    targets = [Target(points=noisy(pts, sigma, seed=4), theta0=0.0, length_known=False) for sigma in (0.0, 0.001)]
    assert all(t.s_is_chord for t in targets)
    clean, rough = rodnet.calibrate(targets, natural=str(path))
    for res in (clean, rough):
        assert res.converged and res.placement == "project" and res.length_source == "estimated"
        assert "log_length" in res.parameters
    assert clean.eta == pytest.approx(10.0, rel=1e-6)
    assert clean.length == pytest.approx(1.0, rel=1e-7)
    assert rough.eta == pytest.approx(10.0, rel=0.02)
    assert rough.length == pytest.approx(1.0, abs=3 * rough.length_stderr)
    assert rough.sigma_estimated == pytest.approx(0.001, rel=0.2)


def test_clamp_angle_is_estimated_when_asked():
    pts, s = sag_points("curved", 10.0, theta0=-0.3)
    target = Target(points=pts, s=s, length=1.0, theta0=0.0, theta0_known=False)
    res = rodnet.calibrate(target, natural=NATURAL["curved"])
    assert res.converged and res.theta0_source == "estimated" and "theta0" in res.parameters
    assert res.theta0 == pytest.approx(-0.3, abs=1e-8)
    assert res.eta == pytest.approx(10.0, rel=1e-6)
    fixed = rodnet.calibrate(target, natural=NATURAL["curved"], theta0=-0.3)  # given: not estimated
    assert fixed.theta0_source == "given" and fixed.eta == pytest.approx(10.0, rel=1e-6)


def test_the_95_percent_interval_covers_the_truth_over_50_seeds():
    """50 seeds x two protocols (exact s and known length; chord-length s and unknown length), two batches."""
    eta, sigma = 10.0, 0.001
    pts, s = sag_points("straight", eta)
    exact = [Target(points=noisy(pts, sigma, seed), s=s, length=1.0, theta0=0.0) for seed in range(50)]
    chord = [Target(points=noisy(pts, sigma, seed), theta0=0.0, length_known=False) for seed in range(50)]
    results = rodnet.calibrate(exact + chord)
    for name, part in (("exact", results[:50]), ("chord", results[50:])):
        assert all(r.converged for r in part)
        covered = sum(r.eta_ci95[0] <= eta <= r.eta_ci95[1] for r in part)
        assert 44 <= covered <= 49, (name, covered)  # 88 % to 98 % of 50
        z = np.array([(r.eta - eta) / r.eta_stderr for r in part])
        assert abs(z.mean()) < 0.5 and 0.6 < z.std() < 1.4, (name, z.mean(), z.std())


def test_a_photo_of_a_sagging_straight_rod_calibrates_eta_within_3_percent(tmp_path):
    """A phone-camera-like image (blur, uneven light, noise, JPEG, specks) of a 0.5 m rod, eta L^3 = 8."""
    from PIL import Image

    length, eta = 0.5, 64.0
    dense, _ = sag_points("straight", eta, n=2001, length=length)
    img, drawn = render_stroke(dense, shape=(720, 720), width_px=7.0, specks=4, seed=5)
    path = tmp_path / "rod.jpg"
    Image.fromarray(img).save(path, quality=90)
    px_to_m = length / chord_length(drawn)[-1]
    target = make_target("image", path=str(path), px_to_m=px_to_m)
    res = rodnet.calibrate(target, theta0=0.0)
    assert res.converged, res.message
    assert res.eta == pytest.approx(eta, rel=0.03)
    assert res.length == pytest.approx(length, rel=0.01)
    assert res.eta_ci95[0] < res.eta < res.eta_ci95[1]


# -- derivatives ---------------------------------------------------------------------------------------------

def test_parameter_jacobian_matches_finite_differences():
    """d Gamma / d(eta, theta0, kappa0 direction) from autograd through the implicit step, against central
    differences of whole solves (float64, eps = 1e-6)."""
    n_nodes = 101
    u = torch.linspace(0.0, 1.0, n_nodes)
    kappa0 = torch.stack((torch.zeros(n_nodes), 1.5 + 2.0 * u))
    direction = torch.stack((torch.cos(3 * u), 1.0 + u**2))
    scene = rodnet.Scene(eta=torch.tensor([10.0, 40.0]), theta0=torch.tensor([0.0, -0.3]))
    s = torch.linspace(0.0, 1.0, 37).expand(2, -1).contiguous()
    sol = rodnet.solve(kappa0, scene)
    pos, jac = parameter_jacobian(kappa0, scene, s, sol, direction)

    def curve(k, e, t):
        sl = rodnet.solve(k, rodnet.Scene(eta=e, theta0=t))
        return rodnet.gradients.hermite_curve(1.0 / (n_nodes - 1), sl.x, sl.y, sl.theta, s)

    eps = 1e-6
    eta, th = scene.eta.clone(), scene.theta0.clone()
    fd = torch.stack(((curve(kappa0, eta + eps, th) - curve(kappa0, eta - eps, th)) / (2 * eps),
                      (curve(kappa0, eta, th + eps) - curve(kappa0, eta, th - eps)) / (2 * eps),
                      (curve(kappa0 + eps * direction, eta, th) - curve(kappa0 - eps * direction, eta, th))
                      / (2 * eps)), -1)
    assert torch.allclose(pos, curve(kappa0, eta, th), atol=1e-13)
    scale = fd.abs().amax((1, 2), keepdim=True)
    assert ((jac - fd).abs() / scale).max() < 1e-6


def test_calibration_jacobian_with_length_and_clamp_matches_finite_differences():
    """The least-squares Jacobian in (log eta, theta0, log L, x0, y0), the length's three parts included."""
    pts, s = sag_points("curved", 10.0)
    target = Target(points=pts, s=s, length=1.0, theta0=0.0)
    spec = _spec(target, NATURAL["curved"], None, None, True, "fixed", None)
    spec.length = None  # estimate it, but keep the points at their exact s
    free = np.ones(5, dtype=bool)
    group = _Group([spec], free, 101, None, None)
    idx = torch.arange(1)
    x = torch.tensor([[math.log(9.0), 0.05, math.log(1.02), 0.01, -0.02]])
    group.segments_for(x)

    def residual(xv):
        sol = group.solve(xv, idx, None)
        u = group.stations(xv, idx, sol, None)
        return group.residuals(xv, idx, sol, u), sol, u

    (r, _, normal), sol, u = residual(x)
    jac = group.jacobian(x, idx, sol, u, normal)[0]
    eps = 1e-6
    for k in range(5):
        step = torch.zeros(1, 5)
        step[0, k] = eps
        fd = (residual(x + step)[0][0] - residual(x - step)[0][0])[0] / (2 * eps)
        assert torch.allclose(jac[:, k], fd, atol=1e-6 * fd.abs().max()), PARAMETERS[k]


# -- material --------------------------------------------------------------------------------------------------

def test_youngs_modulus_reverses_eta_from_si():
    e, rho, r = 1.2e6, 1100.0, 2e-3
    eta = rodnet.eta_from_si(e, rho, radius=r)
    assert youngs_modulus_from_eta(eta, rho, radius=r) == pytest.approx(e, rel=1e-12)
    area, inertia = 3e-6, 2e-12
    eta = rodnet.eta_from_si(e, rho, area=area, second_moment=inertia)
    assert youngs_modulus_from_eta(eta, rho, area=area, second_moment=inertia) == pytest.approx(e, rel=1e-12)
    pts, s = sag_points("straight", 10.0)
    res = rodnet.calibrate(Target(points=noisy(pts, 0.001, 1), s=s, length=1.0, theta0=0.0))
    mod = res.youngs_modulus(rho, radius=r)
    assert mod["youngs_modulus"] == pytest.approx(youngs_modulus_from_eta(res.eta, rho, radius=r))
    lo, hi = mod["youngs_modulus_ci95"]
    assert lo < mod["youngs_modulus"] < hi
    with pytest.raises(ValueError, match="radius, or both area and second_moment"):
        youngs_modulus_from_eta(eta, rho)


# -- bad input -------------------------------------------------------------------------------------------------

def test_bad_input_gets_a_clear_error(tmp_path):
    pts, s = sag_points("straight", 10.0, n=21)
    target = Target(points=pts, s=s, length=1.0, theta0=0.0)
    with pytest.raises(ValueError, match="eta_guess must be a finite number > 0"):
        rodnet.calibrate(target, eta_guess=-2.0)
    with pytest.raises(ValueError, match="eta_bounds low must be a finite number > 0"):
        rodnet.calibrate(target, eta_bounds=(0.0, 10.0))
    with pytest.raises(ValueError, match="low < high"):
        rodnet.calibrate(target, eta_bounds=(20.0, 10.0))
    with pytest.raises(ValueError, match="at least 5 distinct points"):
        rodnet.calibrate(pts[:3])
    with pytest.raises(ValueError, match="no such file"):
        rodnet.calibrate(target, natural=str(tmp_path / "missing.csv"))
    bad = tmp_path / "bad.csv"
    bad.write_text("t,curvature\n0,1\n1,2\n")
    with pytest.raises(ValueError, match="columns s,kappa0"):
        rodnet.calibrate(target, natural=str(bad))
    short = tmp_path / "short.csv"
    short.write_text("s,kappa0\n0,1\n0.5,1\n")
    with pytest.raises(ValueError, match="covers s in"):
        rodnet.calibrate(target, natural=str(short))
    with pytest.raises(ValueError, match="placement must be one of"):
        rodnet.calibrate(target, placement="scale")
    with pytest.raises(ValueError, match="natural has 2 entries for 1 targets"):
        rodnet.calibrate([target], natural=[None, None])
    with pytest.raises(ValueError, match="length must be a finite number > 0"):
        rodnet.calibrate(target, length=-1.0)


# -- the script ------------------------------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]


def compose_calibrate(*overrides: str):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="calibrate", overrides=["tensorboard.enabled=false", *overrides])


def calibrate_script():
    sys.path.insert(0, str(ROOT / "scripts"))
    import calibrate as script

    return script


@pytest.fixture(scope="module")
def sag_file(tmp_path_factory):
    """A 0.5 m straight rod, eta L^3 = 8, measured with sigma = 0.5 mm at unknown positions, in millimetres."""
    pts, _ = sag_points("straight", 64.0, length=0.5)
    path = tmp_path_factory.mktemp("data") / "sag_mm.txt"
    np.savetxt(path, 1000.0 * noisy(pts, 0.0005, seed=2))
    return path


def test_script_writes_the_calibration_outputs(sag_file, tmp_path):
    script = calibrate_script()
    cfg = compose_calibrate(f"target.path={sag_file}", "target.scale=0.001", "rod.si={density: 1100, radius: 0.002}",
                            "tensorboard.enabled=true")
    m = script.calibrate_run(cfg, tmp_path)
    for key in ("eta", "eta_stderr", "eta_ci95", "sigma_estimated", "converged", "eta_L3", "youngs_modulus"):
        assert key in m
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["converged"] and saved["eta_ci95"][0] < 64.0 < saved["eta_ci95"][1]
    assert saved["units"] == "m" and saved["length_source"] == "estimated"
    assert saved["eta_L3"] == pytest.approx(8.0, rel=0.03)
    assert saved["youngs_modulus"] == pytest.approx(youngs_modulus_from_eta(saved["eta"], 1100.0, radius=0.002))
    for name in ("calibration.csv", "fitted_rod.csv", "calibration.png", "config.yaml"):
        assert (tmp_path / name).is_file()
    assert any((tmp_path / "tensorboard").iterdir())
    table = np.genfromtxt(tmp_path / "calibration.csv", delimiter=",", names=True)
    assert table.dtype.names == ("s", "x_measured", "y_measured", "x_fitted", "y_fitted", "distance")
    assert script.summary_line(m).startswith(f"file:{sag_file}: eta = ")


def test_script_takes_train_loader_presets_and_a_known_length(sag_file, tmp_path):
    script = calibrate_script()
    m = script.calibrate_run(compose_calibrate("target=file", f"target.path={sag_file}", "target.units=physical",
                                               "target.scale=0.001", "rod.length=0.5"), tmp_path)
    assert m["length_source"] == "given" and m["length"] == 0.5 and m["converged"]
    assert m["eta"] == pytest.approx(64.0, rel=0.02)
    old = compose_calibrate("scene=file", f"target.path={sag_file}")  # old command lines: scene=file
    assert old.target.kind == "file" and old.target.units == "unit"


@pytest.mark.parametrize("overrides, match", [
    ((), "target.path is required"),
    (("target.path=/no/such/file.csv",), "no such file"),
    (("target.path=SAG", "natural.path=/no/such/kappa0.csv"), "no such file"),
    (("target.path=SAG", "rod.eta_guess=-3"), "rod.eta_guess must be a number > 0"),
    (("target.path=SAG", "rod.si={density: 1100}"), "radius, or both area and second_moment"),
    (("target.path=SAG", "target.units=unit", "rod.si={density: 1100, radius: 0.002}"), "needs a target in metres"),
    (("target.path=SAG", "target.kind=random"), "target.kind must be auto, file or image"),
])
def test_script_bad_config_errors_before_solving(sag_file, tmp_path, overrides, match):
    script = calibrate_script()
    cfg = compose_calibrate(*(o.replace("SAG", str(sag_file)) for o in overrides))
    with pytest.raises(ValueError, match=match):
        script.calibrate_run(cfg, tmp_path)
    assert not (tmp_path / "metrics.json").exists()


def test_script_exits_2_when_not_converged_and_overwrite_replaces_an_old_run(sag_file, tmp_path):
    (tmp_path / "metrics.json").write_text('{"old": true}')  # a run was here; overwrite=true replaces it
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "calibrate.py"), f"target.path={sag_file}",
                          "target.scale=0.001", "fit.max_iter=1", "rod.eta_guess=1", "tensorboard.enabled=false",
                          f"hydra.run.dir={tmp_path}", "overwrite=true"], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 2, run.stderr
    assert "NOT CONVERGED" in run.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["converged"] is False and "old" not in metrics


def run_in_process(monkeypatch, capsys, *args) -> tuple[int, str]:
    """scripts/calibrate.py's command line, run in this process as `python scripts/calibrate.py ARGS` runs it
    (as `__main__`: `cli(main)`, the same code path as train.py's): the exit status and stderr."""
    path = str(ROOT / "scripts" / "calibrate.py")
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.setattr(sys, "argv", [path, "tensorboard.enabled=false", *args])
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(path, run_name="__main__")
    return stop.value.code, capsys.readouterr().err


def test_script_gives_one_error_line_for_a_key_it_does_not_know(monkeypatch, capsys, tmp_path):
    status, err = run_in_process(monkeypatch, capsys, "target.path=x.csv", "nope=1", f"hydra.run.dir={tmp_path}")
    assert status == 1 and err.startswith("error: Could not override 'nope'") and err.count("\n") == 1, err
    assert "Traceback" not in err


def test_script_refuses_a_used_run_directory_unless_told_to_overwrite(monkeypatch, capsys, sag_file, tmp_path):
    (tmp_path / "metrics.json").write_text('{"old": true}')
    status, err = run_in_process(monkeypatch, capsys, f"target.path={sag_file}", f"hydra.run.dir={tmp_path}")
    assert status == 1 and "already holds a run (metrics.json)" in err and "overwrite=true" in err, err
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"old": True}  # untouched
    # overwrite=true: the old run's outputs go; a bad value then fails in one line, leaving nothing behind
    status, err = run_in_process(monkeypatch, capsys, f"target.path={sag_file}", "rod.eta_guess=-3", "overwrite=true",
                                 f"hydra.run.dir={tmp_path}")
    assert status == 1 and err == "error: rod.eta_guess must be a number > 0 or null, got -3\n", err
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


# -- the user's frame: theta0 and the clamp estimated by default, lack of fit (issue 18) -------------------------

@pytest.fixture(scope="module")
def clamped_at_angle(tmp_path_factory):
    """Sag data of a straight rod, eta = 7, clamped at theta0 = +-0.3 at (0.2, -0.1), sigma = 0.001 on every
    point (the first too), at unknown positions: what a user's points file holds."""
    files = {}
    for theta0 in (0.3, -0.3):
        pts, _ = sag_points("straight", 7.0, theta0=theta0)
        measured = pts + [0.2, -0.1] + 0.001 * np.random.default_rng(7).standard_normal(pts.shape)
        path = tmp_path_factory.mktemp("angle") / f"sag_{theta0:+.1f}.txt"
        np.savetxt(path, measured)
        files[theta0] = path
    return files


@pytest.mark.parametrize("theta0", [0.3, -0.3])
def test_script_estimates_the_clamp_angle_and_position_by_default(clamped_at_angle, tmp_path, theta0):
    script = calibrate_script()
    m = script.calibrate_run(compose_calibrate(f"target.path={clamped_at_angle[theta0]}"), tmp_path)
    assert m["converged"] and m["theta0_source"] == "estimated", m["message"]
    assert m["eta"] == pytest.approx(7.0, rel=0.02) and m["eta_ci95"][0] < 7.0 < m["eta_ci95"][1]
    assert m["theta0"] == pytest.approx(theta0, abs=0.02)
    assert np.allclose(m["origin"], [0.2, -0.1], atol=0.003)  # in the file's coordinates


def test_a_wrong_clamp_angle_is_a_lack_of_fit_and_exits_2(clamped_at_angle, tmp_path):
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "calibrate.py"),
                          f"target.path={clamped_at_angle[0.3]}", "rod.theta0=0.0", "tensorboard.enabled=false",
                          f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 2, run.stderr
    assert "lack of fit" in run.stderr and "clamp angle" in run.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["converged"] is False and m["message"].startswith("lack of fit")


def test_lack_of_fit_sees_a_trend_near_the_clamp():
    """Points of the first tenth of the rod pushed up to 6 sigma off to one side (a fixture traced as rod): the
    whole-rod RMS barely moves, the windowed trend test names it."""
    pts, s = sag_points("straight", 10.0, n=201)
    sigma = 0.001
    measured = pts + sigma * np.random.default_rng(3).standard_normal(pts.shape)
    clean_fit = rodnet.calibrate(from_points(measured, units="physical", length=1.0), theta0=0.0)
    assert clean_fit.converged, clean_fit.message
    measured[:20, 1] += 6 * sigma * np.linspace(1.0, 0.0, 20)
    res = rodnet.calibrate(from_points(measured, units="physical", length=1.0), theta0=0.0)
    assert not res.converged and res.message.startswith("lack of fit: the residuals trend")


def test_lack_of_fit_sees_a_residual_well_above_the_noise_without_a_trend():
    """A wavy wire: a normal ripple of 5 sigma amplitude with a period of 20 points (the trend test's window, so
    every window's mean of it is zero) on a straight rod's sag, sigma = 0.001. The smooth fit follows the ripple
    and sees the noise (sigma ~ 0.001); a straight rod under gravity cannot, so its residual sigma is about
    sqrt(sigma^2 + (5 sigma)^2 / 2) = 3.7 sigma: not converged, by the ratio test alone (docs/calibration.md §2.6)."""
    pts, _ = sag_points("straight", 10.0, n=201)
    sigma = 0.001
    tangent = np.gradient(pts, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.stack((-tangent[:, 1], tangent[:, 0]), 1)
    ripple = 5 * sigma * np.sin(2 * np.pi * np.arange(len(pts)) / 20)
    measured = pts + sigma * np.random.default_rng(3).standard_normal(pts.shape) + ripple[:, None] * normal
    res = rodnet.calibrate(from_points(measured, units="physical", length=1.0), theta0=0.0)
    assert 3.0 * sigma <= res.sigma_estimated <= 4.5 * sigma
    assert not res.converged and res.message.startswith("lack of fit: the residual sigma"), res.message
