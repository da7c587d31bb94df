"""scripts/train.py end to end on the real Hydra configs, shrunk to a few iterations."""

import csv
import json
import sys
from pathlib import Path

import hydra
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(ROOT / "scripts"))

from train import train  # noqa: E402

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
    assert cfg.optimizer._target_.endswith("GaussNewton") and cfg.surrogate._target_.endswith("PolynomialCurvature")
    assert compose_default_gradient() == "adjoint"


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


@pytest.mark.parametrize("name", options("hydra/launcher"))
def test_launcher_configs_compose(name):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"hydra/launcher={name}"], return_hydra_config=True)
    assert cfg.hydra.launcher._target_.startswith("hydra_plugins.")


@pytest.mark.parametrize("name", options("experiment"))
def test_experiments_compose(name):
    cfg = cfg_for(f"+experiment={name}")
    OmegaConf.to_container(cfg, resolve=True)


def test_train_end_to_end_writes_every_output(tmp_path):
    cfg = cfg_for("tensorboard.every=1", "stopping.discrepancy=null")
    m = train(cfg, tmp_path, progress=False)
    for name in ("config.yaml", "metrics.json", "natural_shape.csv", "deformed_shape.csv", *FIGURES):
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(metrics) and metrics == m
    assert metrics["sigma"] == 0.001 and metrics["n_points"] == 101 and metrics["interrupted"] is False
    assert metrics["e"] <= metrics["e_init"] + 1e-15 and metrics["e_clean"] is not None
    with (tmp_path / "natural_shape.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 101 and set(rows[0]) == {"s", "kappa0", "x", "y"}
    with (tmp_path / "deformed_shape.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 101 and set(rows[0]) == {"s", "x", "y", "x_measured", "y_measured"}
    events = list((tmp_path / "tensorboard").rglob("events.out.tfevents.*"))
    assert events
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for ev in events:
        acc = EventAccumulator(str(ev.parent))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"]) | set(acc.Tags()["images"])
    assert {"loss", "e", "grad_norm", "lr", "solver/residual", "solver/newton_iterations"} <= tags
    assert any(t.startswith("shape/") for t in tags)
    OmegaConf.load(tmp_path / "config.yaml")


@pytest.mark.parametrize("method", ["theory", "direct"])
def test_baseline_methods_write_the_same_outputs(tmp_path, method):
    m = train(cfg_for(f"method={method}"), tmp_path, progress=False)
    assert m["iterations"] == 0 and m["stop_reason"] == method
    assert (tmp_path / "deformed_shape.png").is_file()


def test_overrides_from_the_issue(tmp_path):
    cfg = cfg_for("rod.eta=15", "noise.sigma=0.002", "surrogate=mlp", "optimizer=lbfgs", "seed=3", "scene=circle",
                  "dtype=float32", "max_iter=2")
    m = train(cfg, tmp_path, progress=False)
    assert m["eta"] == 15 and m["surrogate"] == "MLPCurvature" and m["optimizer"] == "lbfgs"
    assert m["sigma"] == pytest.approx(0.002)


@pytest.mark.parametrize("overrides, match", [
    (["optimizer._target_=rodnet.inverse_design.Nope"], "Nope|rodnet.inverse_design"),
    (["init=guess"], "unknown init"),
    (["method=magic"], "method must be"),
    (["dtype=float16"], "dtype must be"),
    (["target.n_points=10"], "parameters"),
    (["noise.sigma=-1"], "sigma must be"),
])
def test_bad_config_errors_before_solving(tmp_path, overrides, match, monkeypatch):
    import rodnet.inverse_design

    def no_solve(*a, **k):
        raise AssertionError("solved before validating")

    monkeypatch.setattr(rodnet.inverse_design, "solve", no_solve)
    monkeypatch.setattr(rodnet.inverse_design, "deformed_curve", no_solve)
    with pytest.raises(Exception, match=match):
        train(cfg_for(*overrides), tmp_path, progress=False)
