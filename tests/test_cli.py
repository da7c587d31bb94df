"""The command line as a user meets it: --help, the options it lists, exit statuses, run directories, sweeps.

Subprocess tests run scripts/train.py itself (a few seconds each, mostly torch's import); the option runs call
train(cfg) in-process on a shrunk config.
"""

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(ROOT / "scripts"))

from train import train  # noqa: E402

import rodnet  # noqa: E402
from rodnet.report import loss_figure, shape_figure  # noqa: E402
from rodnet.targets import make_target, save_points  # noqa: E402
from rodnet.targets.image import render_stroke  # noqa: E402

SMALL = ["max_iter=2", "solver.n_nodes=101", "threads=1", "tensorboard.enabled=false"]


def run_cli(*args, script="train.py", cwd=None):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, env=env, timeout=300)


@pytest.fixture(scope="module")
def help_text():
    out = run_cli("--help")
    assert out.returncode == 0, out.stderr
    return out.stdout


def listed(help_text: str, group: str) -> list[str]:
    """The options --help lists for a group: the words of its entry that name a config in configs/<group>/."""
    block = re.search(rf"^  {re.escape(group)} +(.*?)(?=^  \S|^\s*$)", help_text, re.M | re.S).group(1)
    words = [w for w in re.findall(r"[a-z_0-9]+", block) if (CONFIGS / group / f"{w}.yaml").is_file()]
    return list(dict.fromkeys(words))


def test_help_says_what_the_app_does_lists_the_groups_and_gives_examples(help_text):
    assert help_text.startswith("rodnet train: design the natural curvature kappa0(s)")
    assert "Groups (GROUP=OPTION" in help_text and "Examples:" in help_text and "$" not in help_text
    for group in ("target", "loads", "noise", "surrogate", "optimizer", "solver", "experiment", "hydra/launcher"):
        assert re.search(rf"^  {re.escape(group)} ", help_text, re.M), group
    assert len(re.findall(r"^  python scripts/train.py ", help_text, re.M)) == 3
    # every target, load and noise option is in the help, and nothing the help lists is missing
    for group in ("target", "loads", "noise", "surrogate", "optimizer", "solver", "experiment"):
        assert sorted(listed(help_text, group)) == sorted(p.stem for p in (CONFIGS / group).glob("*.yaml")), group
    assert listed(help_text, "hydra/launcher") == ["slurm"]  # with the plugins' joblib and Hydra's basic


def test_a_letter_takes_any_eta():
    assert make_target("letter_a", eta=8.0).eta == 8.0  # not only the paper's 5, 10 and 15 (designed: the example)
    with pytest.raises(ValueError, match=r"eta must be a finite number > 0 \(the paper uses"):
        make_target("letter_a", eta=-1.0)


def cfg_for(*overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=[*SMALL, *overrides])


@pytest.fixture(scope="module")
def data_files(tmp_path_factory):
    """A points file and a photo of a letter, for target=file and target=image."""
    root = tmp_path_factory.mktemp("data")
    letter = make_target("letter_u", n_points=400)
    save_points(root / "points.csv", letter.points)
    image, _ = render_stroke(letter.points, shape=(300, 300), width_px=5.0, camera=False)
    from PIL import Image

    Image.fromarray(image).save(root / "photo.png")
    return {"file": ["target.path=" + str(root / "points.csv")], "image": ["target.path=" + str(root / "photo.png")]}


GROUP_OPTIONS = [(g, p.stem) for g in ("target", "loads", "noise", "surrogate", "optimizer", "solver", "experiment")
                 for p in sorted((CONFIGS / g).glob("*.yaml"))]


@pytest.mark.parametrize("group, option", GROUP_OPTIONS)
def test_every_listed_option_runs(tmp_path, group, option, data_files):
    extra = data_files.get(option, []) if group == "target" else []
    choice = f"+{group}={option}" if group == "experiment" else f"{group}={option}"
    m = train(cfg_for(choice, *extra), tmp_path, progress=False)
    assert np.isfinite(m["e"]) and (tmp_path / "metrics.json").is_file()
    config = (tmp_path / "config.yaml").read_text()
    if group == "loads" and option != "gravity":
        assert f"name: {'tip_follower_force' if option == 'tip_follower' else option}" in config


def test_the_help_examples_run(help_text, tmp_path):
    examples = re.findall(r"^  python scripts/train.py (.*?)\s+#", help_text, re.M)
    single = [e.split() for e in examples if not e.startswith("-m")]
    assert len(single) == 2
    for k, args in enumerate(single):
        m = train(cfg_for(*args), tmp_path / str(k), progress=False)
        assert np.isfinite(m["e"])


def test_a_tip_load_design_runs_from_the_cli_and_accounts_for_the_load(tmp_path):
    run = tmp_path / "run"
    out = run_cli("target=letter_a", "rod.eta=8", "loads=tip_force", "effects.1.fy=-0.5", "max_iter=30",
                  "tensorboard.enabled=false", f"hydra.run.dir={run}")
    assert out.returncode == 0, out.stderr
    assert re.search(r"^letter_a eta=8 sigma=0.*converged", out.stdout, re.M)
    nat = np.genfromtxt(run / "natural_shape.csv", delimiter=",", names=True)
    dfm = np.genfromtxt(run / "deformed_shape.csv", delimiter=",", names=True)
    # an independent forward solve of the designed kappa0 under gravity + the tip load lands on the design
    scene = rodnet.Scene(eta=8.0, theta0=float(json.loads((run / "metrics.json").read_text())["theta0"]),
                         effects=(rodnet.Gravity(), rodnet.TipForce(0.0, -0.5)))
    sol = rodnet.solve(torch.as_tensor(nat["kappa0"])[None], scene)
    xy = np.stack((np.interp(dfm["s"], sol.s.numpy(), sol.x[0].numpy()),
                   np.interp(dfm["s"], sol.s.numpy(), sol.y[0].numpy())), 1)
    assert np.abs(xy - np.stack((dfm["x"], dfm["y"]), 1)).max() < 1e-3
    unloaded = rodnet.solve(torch.as_tensor(nat["kappa0"])[None], rodnet.Scene(eta=8.0, theta0=scene.theta0))
    assert (unloaded.positions - sol.positions).abs().max() > 0.05  # the load matters: without it, elsewhere


@pytest.mark.parametrize("args, message", [
    (["init=guess"], r"error: unknown init 'guess'"),
    (["target=nope"], r"error: In 'train': Could not find 'target/nope' \(options: circle, cross, file"),
    (["scene=tip_force"], r"error: .*Could not find 'scene/tip_force': scene=tip_force is now loads=tip_force"),
])
def test_a_config_error_is_one_line_exit_1_and_leaves_no_run_dir(tmp_path, args, message):
    run = tmp_path / "run"
    out = run_cli(*args, f"hydra.run.dir={run}")
    assert out.returncode == 1
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and not ln.startswith("design:")]
    assert len(lines) == 1 and re.match(message, lines[0]), out.stderr
    assert "Traceback" not in out.stderr and not run.exists()


def test_a_run_dir_that_holds_a_run_is_refused_unless_overwrite(tmp_path):
    run = tmp_path / "run"
    first = run_cli("method=direct", f"hydra.run.dir={run}")
    assert first.returncode == 0, first.stderr
    before = (run / "metrics.json").read_bytes()
    events = lambda: sorted((run / "tensorboard").rglob("events.out.tfevents.*"))  # noqa: E731
    first_events = events()
    again = run_cli("method=direct", "seed=1", f"hydra.run.dir={run}")
    assert again.returncode == 1 and "already holds a run" in again.stderr and "overwrite=true" in again.stderr
    assert (run / "metrics.json").read_bytes() == before and events() == first_events
    over = run_cli("method=direct", "seed=1", "overwrite=true", f"hydra.run.dir={run}")
    assert over.returncode == 0, over.stderr
    assert json.loads((run / "metrics.json").read_text())["seed"] == 1
    assert {e.parent.name for e in events()} == {"method=direct,seed=1"}  # one run, named by its overrides


def test_joblib_sweep_has_no_hydra_warning_and_writes_one_summary(tmp_path):
    sweep = tmp_path / "sweep"
    env_args = ["-W", "error::DeprecationWarning"]
    out = subprocess.run([sys.executable, *env_args, str(ROOT / "scripts" / "train.py"), "-m",
                          "hydra/launcher=joblib", "seed=0,1", *SMALL, f"hydra.sweep.dir={sweep}"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env={k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"})
    assert out.returncode == 0, out.stderr
    assert "warn" not in out.stderr.lower() and "deprecat" not in out.stderr.lower(), out.stderr
    with (sweep / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["job"] for r in rows] == ["0", "1"]
    assert [r["overrides"].split()[0] for r in rows] == ["seed=0", "seed=1"]
    assert all(r["status"] == "converged" and float(r["e"]) > 0 for r in rows)
    md = (sweep / "summary.md").read_text().splitlines()
    assert md[0].startswith("| job | overrides | status") and len(md) == 2 + 2


def test_a_sweep_with_a_bad_job_goes_on_and_reports_it(tmp_path):
    sweep = tmp_path / "sweep"
    out = run_cli("-m", "method=direct,magic", "tensorboard.enabled=false", f"hydra.sweep.dir={sweep}")
    assert out.returncode == 1
    with (sweep / "summary.csv").open() as fh:
        rows = {r["overrides"].split()[0]: r for r in csv.DictReader(fh)}
    assert rows["method=direct"]["status"] == "converged"
    assert rows["method=magic"]["status"].startswith("error: method must be one of")


def test_import_rodnet_keeps_the_matplotlib_backend(tmp_path):
    code = ("import matplotlib; matplotlib.use('svg'); b = matplotlib.get_backend(); import rodnet, rodnet.report; "
            "import numpy as np; from rodnet.report import loss_figure, save_figure; "
            f"save_figure(loss_figure(dict(iteration=[0], loss=[1.0], e=[1.0]), sigma=0.1), {str(tmp_path)!r} + "
            "'/loss.png'); assert matplotlib.get_backend() == b == 'svg', matplotlib.get_backend()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "loss.png").stat().st_size > 0


def test_loss_plot_of_a_zero_iteration_run_shows_the_point_and_the_noise_floor():
    fig = loss_figure(dict(iteration=[0], loss=[1.8e-6], e=[1.2e-3]), sigma=0.001, length=1.0)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert lines["e"].get_marker() == "o" and lines["loss"].get_marker() == "o"
    floor = next(ln for label, ln in lines.items() if label.startswith("e floor"))
    assert np.allclose(floor.get_ydata(), np.sqrt(np.pi / 2) * 0.001)
    assert ax.get_ylabel() and ax.get_xlim()[1] - ax.get_xlim()[0] >= 2.0


def test_shape_plot_lists_a_clean_target_only_when_there_is_one():
    pts = np.stack((np.linspace(0, 1, 20), np.zeros(20)), 1)
    labels = lambda fig: [t.get_text() for t in fig.axes[0].get_legend().get_texts()]  # noqa: E731
    assert not any("clean" in label for label in labels(shape_figure(pts, pts, None)))
    assert not any("clean" in label for label in labels(shape_figure(pts, pts, pts.copy())))  # same as measured
    assert any("clean" in label for label in labels(shape_figure(pts, pts + 0.01, pts)))


def test_shape_plot_title_gives_eta_and_sigma():
    from types import SimpleNamespace

    from rodnet.report import shape_title

    given = SimpleNamespace(eta=15.0, sigma=0.002, sigma_estimated=None, e=0.0025, length=1.0, interrupted=False)
    assert shape_title(given, "circle").startswith("circle: eta = 15, sigma = 0.002 (given)\ne = 0.0025, e/floor")
    estimated = SimpleNamespace(**{**vars(given), "sigma": None, "sigma_estimated": 0.0012})
    assert "sigma = 0.0012 (estimated)" in shape_title(estimated, "file:points.csv")
    clean = SimpleNamespace(**{**vars(given), "sigma": 0.0})
    assert "sigma = 0 (no noise)" in shape_title(clean, "letter_a")


def test_the_hard_case_table_needs_nothing_from_tests(tmp_path):
    script = str(ROOT / "benchmarks" / "hard_cases.py")  # -I: no PYTHONPATH, and the cwd is not tests/
    out = subprocess.run([sys.executable, "-I", script, "--only", "few_points_12", "--out", str(tmp_path / "hard.md")],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "| few_points_12 | forward+gradient | yes |" in (tmp_path / "hard.md").read_text()


def test_a_finished_run_leaves_without_the_teardown_with_its_status_and_every_output(tmp_path):
    """scripts/common.py `leave`: a single run ends by os._exit (the atexit hook a sitecustomize registers never
    runs) with the run's status, its outputs and log complete; RODNET_FAST_EXIT=0 ends the usual way, alike."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import atexit, os, sys\n"
        "def mark():\n"
        "    if sys.argv[0].endswith('train.py'):  # the run, not its figure worker\n"
        "        open(os.environ['TEARDOWN_MARK'], 'w').close()\n"
        "atexit.register(mark)\n")
    outs = {}
    for fast in ("1", "0"):
        mark, run = tmp_path / f"teardown{fast}", tmp_path / f"run{fast}"
        env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
        env.update(RODNET_FAST_EXIT=fast, TEARDOWN_MARK=str(mark),
                   PYTHONPATH=os.pathsep.join((str(hook), env.get("PYTHONPATH", ""))))
        out = subprocess.run([sys.executable, str(ROOT / "scripts" / "train.py"), *SMALL, "init=zero",
                              "continuation.stages=0", "strict_method=true", f"hydra.run.dir={run}"],
                             capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
        assert out.returncode == 2, out.stderr  # strict_method: the optimiser's own result failed
        assert mark.exists() == (fast == "0")
        metrics = json.loads((run / "metrics.json").read_text())
        log = (run / "train.log").read_text()
        assert "not converged" in out.stderr.lower() and log.strip()
        outs[fast] = ({k: v for k, v in metrics.items() if "time" not in k and k != "events"},
                      sorted(p.name for p in run.iterdir()), len(log.splitlines()))
    assert outs["1"] == outs["0"]
