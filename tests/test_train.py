"""scripts/train.py end to end on the real Hydra configs, shrunk to a few iterations."""

import csv
import json
import sys
import time
import warnings
from pathlib import Path

import hydra
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(ROOT / "scripts"))

from train import summary_line, train  # noqa: E402

from rodnet import IterationRecord  # noqa: E402
from rodnet.report import FIGURES, METRIC_KEYS  # noqa: E402

FAST = ["gradient=autograd", "max_iter=3", "solver.n_nodes=101", "threads=1"]


def cfg_for(*overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=[*FAST, *overrides])


def options(group):
    return sorted(p.stem for p in (CONFIGS / group).glob("*.yaml"))


def test_defaults_are_the_issue_defaults():
    cfg = cfg_for()
    assert cfg.target.kind == "random" and cfg.rod.eta == 10.0 and cfg.noise.sigma == 0.001 and cfg.seed == 0
    assert cfg.target.seed == cfg.seed == 0 and cfg_for("seed=4").target.seed == 4  # seed picks the random target
    assert cfg_for("seed=4", "target.seed=7").target.seed == 7  # unless it is given its own
    assert [e.name for e in cfg.effects] == ["gravity"] and cfg.overwrite is False
    assert cfg.optimizer._target_.endswith("GaussNewton") and cfg.surrogate._target_.endswith("PolynomialCurvature")
    assert compose_default_gradient() == "adjoint"


def test_groups_compose_along_their_own_axes():
    # a target picks its default noise and the paper's eta; loads and noise choices compose with any target
    circle = cfg_for("target=circle")
    assert circle.rod.eta == 15.0 and circle.noise.sigma == 0.002 and circle.noise.known_sigma is True
    letter = cfg_for("target=letter_a", "loads=tip_force", "noise=gaussian", "rod.eta=8")
    assert letter.target.kind == "letter_a" and letter.rod.eta == 8.0 and letter.noise.sigma == 0.001
    tip = {"name": "tip_force", "fx": 0.0, "fy": -0.3, "fz": 0.0}
    assert [OmegaConf.to_container(e) for e in letter.effects] == [{"name": "gravity"}, tip]
    assert cfg_for("target=file", "target.path=x.csv").noise.sigma == 0.0
    assert cfg_for("noise=unknown_sigma").noise.known_sigma is False
    assert cfg_for("rod=rubber").rod.si.youngs_modulus == 1.0e6
    old = cfg_for("scene=circle")  # the old group name still picks the target
    assert old.target == circle.target and old.rod.eta == 15.0 and old.noise == circle.noise


def compose_default_gradient():
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train").gradient


@pytest.mark.parametrize("name", options("surrogate"))
def test_every_surrogate_instantiates(name):
    sur = hydra.utils.instantiate(cfg_for(f"surrogate={name}").surrogate, length=1.0)
    assert sur(torch.linspace(0, 1, 11)).shape == (1, 11) and sur.n_parameters <= 101


@pytest.mark.parametrize("name", options("optimizer"))
def test_every_optimizer_instantiates(name):
    opt = hydra.utils.instantiate(cfg_for(f"optimizer={name}").optimizer)
    assert opt.name == name


@pytest.mark.parametrize("name, target", [("joblib", "JoblibLauncher"), ("slurm", "SlurmLauncher"),
                                          ("submitit_slurm", "SlurmLauncher"), ("basic", "BasicLauncher")])
def test_launchers_compose_without_a_schema_warning(name, target):
    with warnings.catch_warnings():  # a local config shadowing the plugin's schema warns here
        warnings.simplefilter("error")
        with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
            cfg = compose(config_name="train", overrides=[f"hydra/launcher={name}"], return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(target)
    if name == "slurm":  # the local settings extend the plugin's schema
        assert cfg.hydra.launcher.mem_gb == 4 and cfg.hydra.launcher.timeout_min == 30


def _leaves(node, prefix=""):
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


@pytest.mark.parametrize("name", options("experiment"))
def test_experiments_compose(name):
    """Every key an experiment sets and every group it overrides is what the composed config holds."""
    spec = OmegaConf.to_container(OmegaConf.load(CONFIGS / "experiment" / f"{name}.yaml"))
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"+experiment={name}"], return_hydra_config=True)
        plain = compose(config_name="train")
    OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)
    overrides = [d for d in spec.pop("defaults", []) if isinstance(d, dict)]
    settings = dict(_leaves(spec))
    assert settings or overrides, f"experiment {name} changes nothing"
    for key, value in settings.items():
        assert OmegaConf.select(cfg, key) == value, key
    assert any(OmegaConf.select(plain, k) != v for k, v in settings.items()) or overrides, "all defaults already"
    for entry in overrides:
        ((group, choice),) = entry.items()
        group = group.removeprefix("override ").lstrip("/")
        assert cfg.hydra.runtime.choices[group] == choice


def test_train_end_to_end_writes_every_output(tmp_path):
    cfg = cfg_for("tensorboard.every=1", "stopping.discrepancy=null")
    m = train(cfg, tmp_path, progress=False, name="seed=0")
    for name in ("config.yaml", "metrics.json", "natural_shape.csv", "deformed_shape.csv", *FIGURES):
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(metrics) and metrics == m
    assert metrics["sigma"] == 0.001 and metrics["n_points"] == 101 and metrics["interrupted"] is False
    assert metrics["e"] <= metrics["e_init"] + 1e-15 and metrics["e_clean"] is not None
    with (tmp_path / "natural_shape.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 101 and set(rows[0]) == {"s", "kappa0", "x", "y", "theta0"}
    with (tmp_path / "deformed_shape.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 101 and set(rows[0]) == {"s", "x", "y", "x_measured", "y_measured"}
    scalars, images = tensorboard_tags(tmp_path / "tensorboard" / "seed=0")  # the run is named by its overrides
    assert {"loss", "e", "grad_norm", "optimizer/damping", "solver/newton_iterations"} <= scalars
    assert "lr" not in scalars and "optimizer/step_size" not in scalars  # LM has a damping, not a step size
    if "trials" in IterationRecord.__dataclass_fields__:
        assert "optimizer/accepted_step_ratio" in scalars
    assert any(t.startswith("shape/") for t in images)
    OmegaConf.load(tmp_path / "config.yaml")


def tensorboard_tags(log_dir: Path) -> tuple[set, set]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = list(log_dir.rglob("events.out.tfevents.*"))
    assert events, f"no TensorBoard events under {log_dir}"
    scalars, images = set(), set()
    for ev in events:
        acc = EventAccumulator(str(ev.parent))
        acc.Reload()
        scalars |= set(acc.Tags()["scalars"])
        images |= set(acc.Tags()["images"])
    return scalars, images


def final_images(log_dir: Path) -> dict:
    """{tag: (step, RGB array)} of the last image of each tag in the run's event file."""
    import io

    from PIL import Image
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(next(log_dir.rglob("events.out.tfevents.*")).parent), size_guidance={"images": 0})
    acc.Reload()
    return {tag: (acc.Images(tag)[-1].step,
                  np.asarray(Image.open(io.BytesIO(acc.Images(tag)[-1].encoded_image_string)).convert("RGB")))
            for tag in acc.Tags()["images"]}


def test_the_final_tensorboard_images_are_the_pngs_of_the_run(tmp_path):
    """One rendering serves deformed_shape.png and kappa0.png and the event file's final images; without the
    PNGs (figures=false) the callback draws its final images itself."""
    from PIL import Image

    train(cfg_for("tensorboard.every=100", "stopping.discrepancy=null", "max_iter=2"), tmp_path / "a",
          progress=False)
    last = final_images(tmp_path / "a" / "tensorboard")
    for tag, png in (("shape/deformed", "deformed_shape.png"), ("shape/kappa0", "kappa0.png")):
        step, image = last[tag]
        assert step == 2
        assert np.array_equal(image, np.asarray(Image.open(tmp_path / "a" / png).convert("RGB"))), tag
    train(cfg_for("tensorboard.every=100", "stopping.discrepancy=null", "max_iter=2", "figures=false"),
          tmp_path / "b", progress=False)
    assert not list((tmp_path / "b").glob("*.png"))
    last = final_images(tmp_path / "b" / "tensorboard")
    assert {tag: step for tag, (step, _) in last.items()} == {"shape/deformed": 2, "shape/kappa0": 2}


def test_first_order_optimizers_log_their_step_size(tmp_path):
    train(cfg_for("optimizer=adam", "max_iter=2", "stopping.discrepancy=null"), tmp_path, progress=False)
    scalars, _ = tensorboard_tags(tmp_path / "tensorboard")
    assert "optimizer/step_size" in scalars and "optimizer/damping" not in scalars


@pytest.mark.parametrize("method", ["theory", "direct"])
def test_baseline_methods_are_scored_like_a_design(tmp_path, method, monkeypatch):
    import train as train_module

    real = getattr(train_module, f"{method}_inverse")

    def slow_inverse(*args, **kwargs):  # the baseline's own cost must count in wall_time_s
        time.sleep(0.3)
        return real(*args, **kwargs)

    monkeypatch.setattr(train_module, f"{method}_inverse", slow_inverse)
    m = train(cfg_for(f"method={method}"), tmp_path, progress=False)
    assert m["iterations"] == 0 and m["stop_reason"] == method and m["wall_time_s"] >= 0.3
    assert m["stable"] is not None and m["reached_by_loading"] is not None  # the stability verdict
    assert (tmp_path / "deformed_shape.png").is_file()
    scalars, images = tensorboard_tags(tmp_path / "tensorboard")
    assert {"loss", "e"} <= scalars and "shape/deformed" in images
    assert summary_line(m).startswith("random-0 eta=10 sigma=0.001") and f"{method} baseline scored" in summary_line(m)


def test_a_start_that_meets_the_stop_says_so(tmp_path):
    m = train(cfg_for("tensorboard.enabled=false"), tmp_path, progress=False)
    assert m["iterations"] == 0 and m["stop_reason"] == "discrepancy" and m["converged"]
    assert "the initial (direct) design already meets the discrepancy stop; no iterations needed" in summary_line(m)


def test_overrides_from_the_issue(tmp_path):
    cfg = cfg_for("rod.eta=15", "noise.sigma=0.002", "surrogate=mlp", "optimizer=lbfgs", "seed=3", "target=circle",
                  "dtype=float32", "max_iter=2")
    m = train(cfg, tmp_path, progress=False)
    assert m["eta"] == 15 and m["surrogate"] == "MLPCurvature" and m["optimizer"] == "lbfgs"
    assert m["sigma"] == pytest.approx(0.002)


@pytest.mark.parametrize("overrides, error, match", [
    (["optimizer._target_=rodnet.Nope"], Exception, r"Error locating target 'rodnet\.Nope'"),
    (["init=guess"], ValueError, r"unknown init 'guess'"),
    (["method=magic"], ValueError, r"method must be one of \('learn', 'theory', 'direct'\), got 'magic'"),
    (["dtype=float16"], ValueError, r"dtype must be one of \['float32', 'float64'\], got 'float16'"),
    (["target.n_points=10"], ValueError, r"fewer points than the design's 15 parameters"),
    (["noise.sigma=-1"], ValueError, r"sigma must be a finite number >= 0, got -1"),
    (["target=file"], ValueError, r"target kind 'file' needs path=\.\.\., got '\?\?\?'"),
    (["rod.length=-2"], ValueError, r"rod.length must be a number > 0 or null, got -2"),
    (["solver.method=euler"], ValueError, r"method must be one of \('rk4', 'dopri5'\), got 'euler'"),
])
def test_bad_config_errors_before_solving(tmp_path, overrides, error, match, monkeypatch):
    import rodnet.shooting

    def no_solve(*a, **k):
        raise AssertionError("solved before validating")

    monkeypatch.setattr(rodnet.shooting.Shooter, "evaluate", no_solve)  # every forward integration
    with pytest.raises(error, match=match) as err:
        train(cfg_for(*overrides), tmp_path, progress=False)
    assert err.type is not AssertionError


def test_exact_data_from_an_independent_solver_converge(tmp_path):
    """Issue 18's exact data: a noise-free target from scipy's solve_bvp (rodnet.reference) is designed to the
    model's resolution (docs/design.md §5), which is converged: no noise level to meet, no first-order test
    above round-off, and yet an exact fit."""
    import numpy as np

    from rodnet.reference import bvp_reference as bvp_oracle

    shape = bvp_oracle(lambda s: 3.0 + 2.0 * np.cos(4.0 * s), 8.0, theta0=-0.3, n_eta=6, tol=1e-10)
    s = np.linspace(0.0, 1.0, 101)
    q = shape(s)
    path = tmp_path / "exact.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y"])
        w.writerows([[f"{x:.17g}", f"{y:.17g}"] for x, y in zip(q[4], q[5])])
    m = train(cfg_for("target=file", f"target.path={path}", "rod.eta=8", "max_iter=50", "tensorboard.enabled=false"),
              tmp_path / "run", progress=False)
    assert m["converged"] and m["e"] < 1e-6, (m["e"], m["stop_reason"], m["events"][-3:])
    assert "NOT" not in summary_line(m)


def test_the_result_says_whose_it_is_and_strict_method_never_returns_a_baseline(tmp_path):
    """From zero with 3 iterations the optimiser cannot converge: without strict_method the direct baseline is
    returned and said so (chosen: direct, learned_converged: false; converged describes the direct design);
    with it the run returns the optimiser's own design, not converged, so scripts/train.py exits 2."""
    args = ("init=zero", "noise.sigma=0.002", "seed=0", "tensorboard.enabled=false")
    m = train(cfg_for(*args), tmp_path / "plain", progress=False)
    assert m["chosen"] == "direct" and m["learned_converged"] is False and m["converged"] is True
    line = summary_line(m)
    assert "chosen: direct" in line and "learned_converged: false" in line and "NOT converged (" in line
    saved = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    assert saved["chosen"] == "direct" and saved["learned_converged"] is False
    m = train(cfg_for(*args, "strict_method=true"), tmp_path / "strict", progress=False)
    assert m["chosen"] == "iterate" and m["converged"] is False and m["learned_converged"] is False
    assert m["strict_method"] is True and m["e"] > 2 * m["e_direct"]
    # the learned design's own numbers, in metrics.json and the summary line of the run that returned a baseline,
    # are those of the strict run, which returned that very design (the same seeded optimisation)
    assert saved["e_learned"] == pytest.approx(m["e"], rel=1e-9) and saved["e_learned"] > saved["e"]
    assert saved["e_over_floor_learned"] == pytest.approx(m["e_over_floor"], rel=1e-9)
    assert saved["e_over_floor_learned"] == pytest.approx(saved["e_learned"] / (1.2533141373155 * 0.002), rel=1e-9)
    assert saved["stop_reason_learned"] == m["stop_reason"] == "max_iter"
    assert f"e_learned = {saved['e_learned']:.4g}" in line and "stop_reason_learned: max_iter" in line


def test_a_clean_target_at_the_model_resolution_converges(tmp_path, monkeypatch):
    """A clean generated target (noise=none, seed 3) with a first-order test tighter than round-off (gtol 1e-12;
    the default 1e-6 passes it, at iteration 6): Levenberg-Marquardt stalls at an RMS residual of about 2e-10,
    with no noise level to meet. That is the model's own resolution, so the design is converged: its stall is
    stationary within it (`stationary`, where it stopped with no_decrease before), by the documented floor
    EXACT_RMS, and by the re-solve at 2N - 1 alone (docs/design.md §5); without either it would not be."""
    import rodnet.inverse.result as result

    cfg = cfg_for("noise=none", "seed=3", "solver.n_nodes=201", "max_iter=100", "tensorboard.enabled=false",
                  "+optimizer.gtol=1e-12")
    m = train(cfg, tmp_path / "a", progress=False)
    assert m["converged"] and m["stop_reason"] == "stationary" and m["e"] < 1e-9, (m["stop_reason"], m["e"])
    monkeypatch.setattr(result, "EXACT_RMS", 1e-16)  # the re-solve at 2N - 1 alone
    assert train(cfg, tmp_path / "b", progress=False)["converged"]
    monkeypatch.setattr(result, "resolution", lambda prob, st, rows: torch.zeros(rows.numel(), dtype=st.rss.dtype))
    assert not train(cfg, tmp_path / "c", progress=False)["converged"]


def test_the_coarse_grid_warning_is_printed_once_by_the_summary_line(tmp_path, caplog):
    """A design too sharp for its grid (from zero, 3 iterations, N = 101: max|kappa0| ~ 1.8e3) is warned about
    once: in the result's warning, which the summary line prints; not as a UserWarning from the design's
    internals as well, nor as an INFO log line beside it."""
    import logging

    cfg = cfg_for("init=zero", "noise.sigma=0.002", "seed=0", "tensorboard.enabled=false", "strict_method=true",
                  "figures=false")
    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.INFO):
        warnings.simplefilter("always")
        m = train(cfg, tmp_path / "run", progress=False)
    assert "the grid is too coarse" in (m["warning"] or "")
    assert not [w for w in caught if "the grid is too coarse" in str(w.message)], [str(w.message) for w in caught]
    assert not [r for r in caplog.records if r.levelno >= logging.INFO and "too coarse" in r.getMessage()]
    assert summary_line(m).count("the grid is too coarse") == 1
    assert any("too coarse" in e for e in m["events"])  # the record keeps it


def test_unknown_sigma_on_a_generated_target_is_estimated_and_stops_at_the_discrepancy_level(tmp_path):
    """noise=unknown_sigma: the random target at sigma = 0.001, not told. sigma is estimated by the smooth fit as for
    a points file, recorded, and the design stops at the discrepancy level, not at a first-order optimum inside
    the noise (docs/design.md §5): its clean truth within 0.1 sigma, as when sigma is told."""
    m = train(cfg_for("noise=unknown_sigma", "max_iter=20", "figures=false", "tensorboard.enabled=false"), tmp_path,
              progress=False)
    assert m["sigma_source"] == "estimated" and m["sigma_estimated"] == pytest.approx(0.001, rel=0.15)
    assert m["sigma"] == m["sigma_estimated"]
    assert m["e_over_floor"] == pytest.approx(m["e"] / (1.2533 * m["sigma_estimated"]), rel=1e-3)
    assert m["stop_reason"] == "discrepancy" and m["converged"], m["message"]
    assert m["e_clean"] <= 0.1 * 0.001
    assert "(estimated)" in summary_line(m)


def test_a_follower_load_run_records_its_stability_verdict(tmp_path):
    """loads=tip_follower: metrics.json holds stable, reached_by_loading and min_eigenvalue from the linearised
    dynamics and the load path (docs/physics.md §3.7), not nulls; the summary line shows them."""
    m = train(cfg_for("loads=tip_follower", "figures=false", "tensorboard.enabled=false"), tmp_path, progress=False)
    assert m["stable"] is True and m["reached_by_loading"] is True and m["min_eigenvalue"] > 0
    assert m["loading_distance"] is not None and m["warning"] is None
    assert "stable=True, reached_by_loading=True" in summary_line(m)
