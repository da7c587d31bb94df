"""The device and dtype paths that a GPU run takes, guarded on the CPU: a batched design in float32 against the
same batch in float64, a torch.device object against its name, train.py's refusal of cuda where there is none
(one target or many), and benchmarks/bench_gpu.py on a CPU-only machine."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import rodnet
from rodnet.targets import make_target, measure, save_points

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from train import train  # noqa: E402


def batch(n: int = 3) -> list:
    return [measure(make_target("random", seed=k, n_points=41, coef_range=3.0), sigma=0.002, seed=k)
            for k in range(n)]


def test_a_float32_batch_designs_what_float64_designs():
    """float32 runs the whole batched engine (fits in float64, solves, Jacobians and verdicts in float32): its
    designs are the float64 ones to single precision's solver tolerance (1e-6), far inside the noise."""
    ts, kw = batch(), dict(max_iter=3, n_nodes=101)
    d64 = rodnet.design(ts, 10.0, **kw)
    d32 = rodnet.design(ts, 10.0, dtype=torch.float32, device=torch.device("cpu"), **kw)
    for a, b in zip(d64, d32):
        assert b.kappa0.dtype == torch.float32 and b.curve.dtype == torch.float32 and b.converged == a.converged
        assert b.stable == a.stable and b.chosen == a.chosen
        assert abs(b.e - a.e) <= 1e-3 * a.e
        assert float((b.kappa0.double() - a.kappa0).abs().max()) <= 1e-3 * float(a.kappa0.abs().max())


def test_a_device_object_and_its_name_design_alike():
    ts = batch(2)
    by_name = rodnet.design(ts, 10.0, max_iter=2, n_nodes=101, device="cpu")
    by_object = rodnet.design(ts, 10.0, max_iter=2, n_nodes=101, device=torch.device("cpu"))
    for a, b in zip(by_name, by_object):
        assert torch.equal(a.kappa0, b.kappa0) and a.kappa0.device.type == "cpu"


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
@pytest.mark.parametrize("many", [False, True])
def test_cuda_without_cuda_is_a_config_error_before_any_file_is_read(tmp_path, many, monkeypatch):
    import rodnet.targets

    for k in range(2):
        save_points(tmp_path / f"t{k}.txt", make_target("random", seed=k, n_points=41, coef_range=3.0).points)
    path = str(tmp_path / ("*.txt" if many else "t0.txt"))
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["target=file", f"target.path={path}", "device=cuda",
                                                      "tensorboard.enabled=false"])

    def no_read(*a, **k):
        raise AssertionError("read a file before validating the device")

    monkeypatch.setattr(rodnet.targets, "load_points", no_read)
    with pytest.raises(ValueError, match="device='cuda' was asked for, but torch sees no CUDA device"):
        train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_the_gpu_benchmark_runs_on_a_cpu_only_machine():
    env = {k: v for k, v in os.environ.items()}
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_gpu.py"), "--n", "8", "--max-iter", "1"],
                         capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    rows = {ln.split()[0]: ln.split() for ln in out.stdout.splitlines() if ln.startswith(("cpu ", "cuda "))}
    assert "cpu" in rows and int(rows["cpu"][1]) == 8 and float(rows["cpu"][2]) > 0
    if torch.cuda.is_available():
        assert "cuda" in rows and "max |kappa0(cuda) - kappa0(cpu)|" in out.stdout
    else:
        assert "cuda: skipped (torch sees no CUDA device" in out.stdout and "cuda" not in rows
    assert np.isfinite(float(rows["cpu"][3]))
