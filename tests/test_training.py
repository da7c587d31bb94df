"""Training a neural surrogate from scratch: schedules, the Adam -> L-BFGS preset, MLPs as people use them, and
the from-scratch runs reaching the noise floor (docs/physics.md §6) on paper-protocol targets, with continuation
(docs/design.md §8; the default from zero and random starts) on the seeds that defeat every plain run. The tests of
the optimisers' own machinery (schedules, records) run them plain (continuation=None).

The targets are `measure(make_target("random", seed=k), sigma=0.002, seed=k)` at eta = 10 with known s, for
seeds whose from-zero path is not cut by a fold of the equilibrium branch (docs/results/training.md:
from zero even Levenberg-Marquardt stalls in a local minimum on some targets).
"""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

import rodnet
from rodnet.inverse import OPTIMIZERS, Adam, AdamLBFGS, Continuation
from rodnet.inverse.continuation import level_settings
from rodnet.inverse.problem import Problem
from rodnet.inverse.schedules import Schedule
from rodnet.surrogates import MLPCurvature, PolynomialCurvature, fourier_features
from rodnet.targets import make_target, measure

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SIGMA, ETA = 0.002, 10.0
FLOOR = 1.2533 * SIGMA  # docs/physics.md §6.2, exact s


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def paper_target(k: int):
    return measure(make_target("random", seed=k), sigma=SIGMA, seed=k)


def at_the_floor(r) -> bool:
    return r.chosen == "iterate" and r.e / FLOOR <= 1.05 and r.e_clean <= 0.5 * SIGMA


def first_at_floor(r) -> int | None:
    return next((i for i, e in zip(r.history["iteration"], r.history["e"]) if e / FLOOR <= 1.05), None)


# -- schedules -----------------------------------------------------------------------------------------------------
def test_warmup_then_cosine_reaches_lr_min_at_the_horizon():
    st = Adam(lr=0.1, lr_min=1e-3, warmup=10, schedule="cosine")
    sched = Schedule(st, 1, horizon=110)
    lrs = [float(sched.step(torch.tensor([0]))[0]) for _ in range(120)]
    np.testing.assert_allclose(lrs[:10], 0.1 * np.arange(1, 11) / 10, rtol=1e-12)
    t = (np.arange(11, 111) - 10) / 100
    np.testing.assert_allclose(lrs[10:110], 1e-3 + (0.1 - 1e-3) * 0.5 * (1 + np.cos(np.pi * t)), rtol=1e-12)
    assert lrs[109] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-3)  # stays at lr_min past the horizon


def test_plateau_decays_per_rod():
    sched = Schedule(Adam(lr=1.0, schedule="plateau", plateau=2, factor=0.5, lr_min=0.1, warmup=0), 2, horizon=100)
    both = torch.arange(2)
    lrs = []
    for k in range(12):
        lrs.append(sched.step(both).tolist())
        # rod 0 keeps improving, rod 1 never does after its first step
        sched.observe(both, torch.tensor([1.0 / (k + 1), 1.0]))
    assert all(lr[0] == 1.0 for lr in lrs)
    assert [lr[1] for lr in lrs] == [1.0] * 4 + [0.5] * 3 + [0.25] * 3 + [0.125] * 2
    sched = Schedule(Adam(lr=1.0, schedule="plateau", plateau=1, factor=0.1, lr_min=0.05, warmup=0), 1, horizon=10)
    for _ in range(10):
        lr = sched.step(torch.tensor([0]))
        sched.observe(torch.tensor([0]), torch.tensor([1.0]))
    assert float(lr[0]) == 0.05  # never below lr_min


def test_restart_begins_a_cosine_from_the_current_step():
    """A restart: the lr falls from its new peak along a cosine over the new horizon, with no warm-up, while the
    step count (Adam's bias correction) goes on."""
    sched = Schedule(Adam(lr=0.1, lr_min=1e-3, warmup=10), 2, horizon=110)
    both = torch.arange(2)
    for _ in range(30):
        sched.step(both)
    sched.restart(torch.tensor([1]), horizon=20, lr=0.05)
    lrs = torch.stack([sched.step(both) for _ in range(25)]).numpy()
    t = np.minimum(np.arange(1, 26) / 20, 1.0)
    np.testing.assert_allclose(lrs[:, 1], 1e-3 + (0.05 - 1e-3) * 0.5 * (1 + np.cos(np.pi * t)), rtol=1e-12)
    t0 = (np.arange(31, 56) - 10) / 100  # rod 0 did not restart: its cosine over the first horizon goes on
    np.testing.assert_allclose(lrs[:, 0], 1e-3 + (0.1 - 1e-3) * 0.5 * (1 + np.cos(np.pi * t0)), rtol=1e-12)
    assert sched.steps.tolist() == [55.0, 55.0]


@pytest.mark.parametrize("kw, match", [
    (dict(schedule="linear"), "schedule must be one of"), (dict(loss_scale="sigma"), "loss_scale must be one of"),
    (dict(lr=0.0), "lr > 0"), (dict(lr_min=1.0, lr=0.1), "lr_min <= lr"), (dict(warmup=-1), "warmup must be"),
    (dict(decay_iter=0), "decay_iter must be"), (dict(factor=1.0), "factor must be in"),
    (dict(final_lr=0.0), "final_lr must be None or > 0"), (dict(final_betas=(0.97, 1.0)), "final_betas must be"),
    (dict(final_space="weights"), "final_space must be one of"), (dict(function_damping=0.0), "function_damping must"),
])
def test_bad_schedule_settings_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        Adam(**kw)


def test_configs_are_the_settings_defaults():
    """configs/optimizer/{adam,adam_lbfgs}.yaml and configs/surrogate/mlp.yaml say what the API's defaults are."""
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        adam = instantiate(compose(config_name="train", overrides=["optimizer=adam"]).optimizer)
        preset = instantiate(compose(config_name="train", overrides=["optimizer=adam_lbfgs"]).optimizer)
        mlp = instantiate(compose(config_name="train", overrides=["surrogate=mlp"]).surrogate)
    assert adam == Adam() and preset == AdamLBFGS() and OPTIMIZERS["adam_lbfgs"] is AdamLBFGS
    default = MLPCurvature()
    for key in ("width", "depth", "activation", "first_layer_scale", "output_scale", "fourier"):
        assert getattr(mlp, key) == getattr(default, key), key
    assert default.n_parameters == 97  # 1 x 32: under the 101 points of the paper's targets


# -- MLPs ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("activation, fourier", [("tanh", 0), ("sin", 0), ("silu", 2), ("gelu", 0),
                                                 ("softplus", 1)])
def test_mlp_jacobian_is_autograd(activation, fourier):
    s = torch.linspace(0.0, 1.0, 7)
    mlp = MLPCurvature(2, width=5, depth=2, activation=activation, fourier=fourier, output_scale=3.0,
                       generator=torch.Generator().manual_seed(1))
    jac = mlp.jacobian(s)
    params = list(mlp.parameters())
    rows = []
    for j in range(s.numel()):
        g = torch.autograd.grad(mlp(s)[:, j].sum(), params)
        rows.append(torch.cat([gi.reshape(2, -1) for gi in g], 1))
    torch.testing.assert_close(jac, torch.stack(rows, 1), rtol=1e-12, atol=1e-12)
    assert jac.shape == (2, 7, mlp.n_parameters)


def test_siren_initialisation_keeps_unit_preactivations():
    """SIREN's rule: first layer +-omega_0 / fan_in, hidden +-sqrt(6 / fan_in); the sines' inputs keep a spread of
    order one through depth, where nn.Linear's +-1/sqrt(fan_in) would shrink them layer by layer."""
    mlp = MLPCurvature(1, width=256, depth=4, activation="sin", generator=torch.Generator().manual_seed(0))
    mlp.requires_grad_(False)
    assert float(mlp.weights[0].abs().max()) <= 3.0 and float(mlp.weights[0].abs().max()) > 2.9
    bound = math.sqrt(6.0 / 256)
    for w in list(mlp.weights)[1:-1]:
        assert float(w.abs().max()) <= bound and float(w.abs().max()) > 0.99 * bound
    h = mlp.features(torch.linspace(0.0, 1.0, 501))
    for w, b in zip(list(mlp.weights)[:-1], list(mlp.biases)[:-1]):
        z = torch.baddbmm(b, h, w)
        assert 0.4 < float(z.std()) < 2.5
        h = torch.sin(z)


def test_fourier_features_and_sizes():
    u = torch.linspace(-1.0, 1.0, 9)
    f = fourier_features(u, 3)
    assert f.shape == (9, 7)
    torch.testing.assert_close(f[:, 0], u)
    torch.testing.assert_close(f[:, 3], torch.sin(4 * math.pi * u))
    torch.testing.assert_close(f[:, 6], torch.cos(4 * math.pi * u))
    mlp = MLPCurvature(1, width=16, depth=2, fourier=3)
    assert mlp.n_parameters == 7 * 16 + 16 + 16 * 16 + 16 + 16 + 1
    with pytest.raises(ValueError, match="fourier must be an integer >= 0"):
        MLPCurvature(fourier=-1)
    with pytest.raises(ValueError, match="output_scale must be a finite number > 0"):
        MLPCurvature(output_scale=0.0)


def test_output_scale_scales_the_output_and_its_fit():
    s = torch.linspace(0.0, 1.0, 51)
    a = MLPCurvature(1, generator=torch.Generator().manual_seed(0))
    b = MLPCurvature(1, output_scale=10.0, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(b(s), 10.0 * a(s))
    target = 12.0 * torch.sin(3 * s)
    assert float(b.fit(target, s, steps=0).max()) < 0.05 * 12.0


# -- the design API ------------------------------------------------------------------------------------------------
def test_default_mlp_designs_a_paper_target():
    r = rodnet.design(paper_target(4), ETA, surrogate="mlp")
    assert r.n_parameters == 97 and r.n_points == 101 and r.optimizer == "gauss_newton" and r.converged


def test_levenberg_marquardt_refuses_an_overparameterised_mlp_and_adam_takes_it():
    t = paper_target(4)
    big = dict(width=64, depth=2)
    with pytest.raises(ValueError, match=r"fewer points than the design's 4353 parameters.*first-order optimiser"):
        rodnet.design(t, ETA, surrogate="mlp", surrogate_options=big)
    r = rodnet.design(t, ETA, surrogate="mlp", surrogate_options=big, optimizer="adam", init="zero", max_iter=3,
                      baselines=False, verify=False, discrepancy=None)
    assert r.n_parameters == 4353 and r.iterations == 3


@pytest.mark.parametrize("surrogate", ["poly", "mlp"])
def test_random_init_is_seeded_and_starts_off_zero(surrogate):
    t = paper_target(4)
    kw = dict(surrogate=surrogate, optimizer="adam", init="random", max_iter=2, baselines=False, verify=False,
              discrepancy=None)
    a, b, c = (rodnet.design(t, ETA, seed=seed, **kw) for seed in (1, 1, 2))
    zero = rodnet.design(t, ETA, **dict(kw, init="zero", max_iter=0))
    assert a.history["loss"] == b.history["loss"] and a.history["loss"] != c.history["loss"]
    assert a.history["loss"][0] != zero.history["loss"][0]
    batch = rodnet.design([t, t], ETA, seed=1, **kw)  # every rod starts from the same seeded parameters
    for r in batch:  # to round-off: a batched solve sums in another order
        np.testing.assert_allclose(r.history["loss"], a.history["loss"], rtol=1e-10)


def test_recorded_lr_is_the_scheduled_one():
    st = Adam(lr=0.1, warmup=5, schedule="cosine", lr_min=1e-3)
    r = rodnet.design(paper_target(4), ETA, surrogate="poly", optimizer=st, init="zero", max_iter=12,
                      baselines=False, verify=False, discrepancy=None, continuation=None)
    sched = Schedule(st, 1, horizon=12)
    expect = [float(sched.step(torch.tensor([0]))[0]) for _ in range(12)]
    np.testing.assert_allclose(r.history["lr"][1:], expect, rtol=1e-12)


# -- from scratch to the floor -------------------------------------------------------------------------------------
# one batched call per surrogate (rods share every solve, so two targets cost little more than one)
EASY = (2, 4)  # seeds whose from-zero path reaches the floor for every optimiser (docs/results/training.md)


@pytest.mark.parametrize("surrogate", ["poly", "mlp"])
def test_adam_lbfgs_from_zero_reaches_the_floor(surrogate):
    """The default suite's representative of the sweep: Adam -> L-BFGS from zero within 500 iterations."""
    rs = rodnet.design([paper_target(4)], ETA, surrogate=surrogate, optimizer="adam_lbfgs", init="zero",
                       max_iter=500, baselines=False, verify=False)
    for k, r in zip([4], rs):
        assert at_the_floor(r), (k, r.e / FLOOR, r.e_clean / SIGMA, r.stop_reason)
        assert r.iterations <= 500 and r.stop_reason == "discrepancy"


@pytest.mark.parametrize("optimizer", ["adam", AdamLBFGS(adam_iter=3)])
def test_training_from_scratch_is_deterministic(optimizer):
    kw = dict(surrogate="mlp", optimizer=optimizer, init="zero", max_iter=6, baselines=False, verify=False,
              discrepancy=None, continuation=None)
    a, b = rodnet.design(paper_target(4), ETA, **kw), rodnet.design(paper_target(4), ETA, **kw)
    assert a.history["loss"] == b.history["loss"] and torch.equal(a.kappa0, b.kappa0)
    assert a.history["lr"][1:4] != a.history["lr"][4:7]  # Adam's warm-up, then L-BFGS's step


@pytest.mark.slow
@pytest.mark.parametrize("init", ["zero", "random"])
@pytest.mark.parametrize("surrogate", ["poly", "mlp"])
def test_adam_from_scratch_reaches_the_floor(surrogate, init):
    rs = rodnet.design([paper_target(k) for k in EASY], ETA, surrogate=surrogate, optimizer="adam", init=init,
                       max_iter=3000, baselines=False, verify=False)
    for k, r in zip(EASY, rs):
        assert at_the_floor(r), (k, r.e / FLOOR, r.e_clean / SIGMA, r.stop_reason)


@pytest.mark.slow
@pytest.mark.parametrize("surrogate", ["poly", "mlp"])
def test_adam_lbfgs_from_a_random_start_reaches_the_floor(surrogate):
    rs = rodnet.design([paper_target(k) for k in EASY], ETA, surrogate=surrogate, optimizer="adam_lbfgs",
                       init="random", max_iter=500, baselines=False, verify=False)
    for k, r in zip(EASY, rs):
        assert at_the_floor(r), (k, r.e / FLOOR, r.e_clean / SIGMA, r.stop_reason)


@pytest.mark.slow
def test_an_overparameterised_mlp_trains_with_adam():
    """2 x 64 (4353 parameters for 101 points): Levenberg-Marquardt refuses it, Adam trains it to the floor."""
    rs = rodnet.design([paper_target(k) for k in (4, 6)], ETA, surrogate="mlp", optimizer="adam", init="zero",
                       max_iter=3000, surrogate_options=dict(width=64, depth=2), baselines=False, verify=False)
    for r in rs:
        assert r.n_parameters == 4353 and at_the_floor(r), (r.e / FLOOR, r.e_clean / SIGMA, r.stop_reason)


def test_tensorboard_records_a_from_scratch_run(tmp_path):
    """The floor scalars, the scheduled lr as it changes, the gradient norm and the shape every k iterations."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from rodnet.report import FLOOR as RAYLEIGH_MEAN
    from rodnet.report import TensorBoardCallback

    tb = TensorBoardCallback(tmp_path, every=3)
    r = rodnet.design(paper_target(4), ETA, surrogate="mlp", optimizer="adam", init="zero", max_iter=7,
                      baselines=False, verify=False, discrepancy=None, callbacks=[tb], continuation=None)
    tb.close()
    acc = EventAccumulator(str(tmp_path), size_guidance={"images": 0})
    acc.Reload()
    scalars = {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}
    lr = scalars["optimizer/step_size"]
    assert [s for s, _ in lr] == list(range(1, 8))
    np.testing.assert_allclose([v for _, v in lr], r.history["lr"][1:], rtol=1e-6)
    assert lr[1][1] > lr[0][1]  # the warm-up
    ratio = [v for _, v in scalars["floor/e_over_floor"]]
    np.testing.assert_allclose(ratio, np.array(r.history["e"]) / (RAYLEIGH_MEAN * SIGMA), rtol=1e-6)
    np.testing.assert_allclose([v for _, v in scalars["floor/loss_over_floor"]],
                               np.array(r.history["loss"]) / (2 * SIGMA**2), rtol=1e-6)
    assert len(scalars["grad_norm"]) == 8 and all(v > 0 for _, v in scalars["grad_norm"])
    assert [e.step for e in acc.Images("shape/deformed")] == [3, 6, 7]  # every 3 (not at 0), and the last


# -- continuation: from zero on the seeds that defeat every plain from-scratch row -----------------------------------
HARD = (0, 1, 5)  # their from-zero path crosses a fold of the equilibrium branch (docs/design.md §8)


def learned_at_the_floor(r) -> bool:
    return r.chosen == "iterate" and r.learned_converged and r.e / FLOOR <= 1.05


def walk(init="zero", **kw):
    return dict(init=init, baselines=False, verify=False, continuation=Continuation(**kw))


def test_continuation_takes_levenberg_marquardt_from_zero_to_the_floor():
    """Seed 0: plain Levenberg-Marquardt from zero stalls far above the floor; walked, the learned design is
    at the floor."""
    r = rodnet.design(paper_target(0), ETA, surrogate="poly", optimizer="gauss_newton", max_iter=500, **walk())
    assert learned_at_the_floor(r) and r.converged, (r.e / FLOOR, r.stop_reason, r.chosen)
    assert r.continuation_stages == Continuation().stages and r.iterations <= 500


@pytest.mark.slow
def test_continuation_from_zero_on_the_hard_seeds_levenberg_marquardt():
    rs = rodnet.design([paper_target(k) for k in HARD], ETA, surrogate="poly", optimizer="gauss_newton",
                       max_iter=500, **walk())
    for k, r in zip(HARD, rs):
        assert learned_at_the_floor(r), (k, r.e / FLOOR, r.stop_reason)


@pytest.mark.slow
def test_continuation_from_zero_on_the_hard_seeds_mlp_adam_lbfgs():
    rs = rodnet.design([paper_target(k) for k in HARD], ETA, surrogate="mlp", optimizer="adam_lbfgs", max_iter=500,
                       **walk())
    for k, r in zip(HARD, rs):
        assert learned_at_the_floor(r) and r.iterations <= 500, (k, r.e / FLOOR, r.stop_reason)


@pytest.mark.slow
@pytest.mark.parametrize("k", HARD)
def test_continuation_from_zero_on_the_hard_seeds_mlp_adam(k):
    r = rodnet.design(paper_target(k), ETA, surrogate="mlp", optimizer="adam", max_iter=3000, **walk())
    assert learned_at_the_floor(r), (k, r.e / FLOOR, r.stop_reason)


@pytest.mark.slow
def test_continuation_from_a_random_start():
    r = rodnet.design(paper_target(1), ETA, surrogate="mlp", optimizer="adam_lbfgs", max_iter=500,
                      **walk(init="random"))
    assert learned_at_the_floor(r), (r.e / FLOOR, r.stop_reason)


def test_adam_restarts_its_schedule_on_the_problem_asked():
    """Under continuation Adam's levels follow one schedule over max_iter in its own steps; the problem asked
    restarts it from final_lr over the iterations left, with final_betas (docs/design.md §8)."""
    st = Adam(lr=0.1, warmup=2, lr_min=1e-3, final_lr=0.02)
    r = rodnet.design(paper_target(4), ETA, surrogate="poly", optimizer=st, max_iter=12, discrepancy=None,
                      **walk(stages=2, stage_iter=3))
    assert r.history["iteration"] == list(range(13)) and r.history["level"][7:] == [1.0] * 6
    sched = Schedule(st, 1, horizon=12)
    below = [float(sched.step(torch.tensor([0]))[0]) for _ in range(6)]
    np.testing.assert_allclose(r.history["lr"][1:7], below, rtol=1e-12)
    t = np.arange(1, 7) / 6
    np.testing.assert_allclose(r.history["lr"][7:], 1e-3 + (0.02 - 1e-3) * 0.5 * (1 + np.cos(np.pi * t)), rtol=1e-12)
    assert level_settings(st, 2, last=True).betas == (0.97, 0.97) and level_settings(st, 1).betas == (0.9, 0.9)
    assert level_settings(replace(st, final_lr=None), 2, last=True).betas == (0.9, 0.9)


def _two_rods(surrogate, gradient: str = "adjoint") -> Problem:
    """A Problem of two rods on the points of one paper target, in the unit frame, with the surrogate's own
    kappa0 (no offset); the first solve is cold (by loading)."""
    t = paper_target(4)
    kw = dict(dtype=torch.float64)
    pts = torch.as_tensor(t.points, **kw)[None].expand(2, -1, -1).clone()
    return Problem(surrogate, torch.linspace(0.0, 1.0, 41, **kw), pts, torch.ones(2, t.n, **kw),
                   torch.as_tensor(t.s, **kw)[None].expand(2, -1).clone(), torch.zeros(2, dtype=torch.bool),
                   torch.full((2,), 3.0, **kw), torch.full((2,), float(t.theta0), **kw), (rodnet.Gravity(),),
                   rodnet.SolverOptions(), gradient, torch.zeros(2, 41, **kw), None)


def test_the_function_space_gradient_is_the_derivative_of_the_loss():
    """State.kgrad (Adam's gradient in function space) against central differences of the loss in kappa0 at
    single nodes (through the discrete solve: autograd), and chained through the surrogate's Jacobian it is the
    parameter gradient."""
    mlp = MLPCurvature(2, width=6, output_scale=2.0, generator=torch.Generator().manual_seed(3)).double()
    prob = _two_rods(mlp, gradient="autograd")
    idx = torch.arange(2)
    st = prob.score(idx, with_grad=True)
    assert bool(st.ok.all())
    torch.testing.assert_close(st.grad, (mlp.jacobian(prob.s_nodes).transpose(1, 2) @ st.kgrad[..., None])[..., 0],
                               rtol=1e-10, atol=1e-14)
    h = 1e-4  # the solves converge to about 1e-10: a smaller h leaves their error in the differences
    for node in (0, 7, 20, 40):
        bump = torch.zeros_like(st.kappa)
        bump[:, node] = h
        up, down = prob.score(idx, kappa=st.kappa + bump), prob.score(idx, kappa=st.kappa - bump)
        fd = (up.loss - down.loss) / (2 * h)
        torch.testing.assert_close(st.kgrad[:, node], fd, rtol=1e-6, atol=1e-6 * float(st.kgrad.abs().max()))


def test_a_function_space_step_is_the_least_squares_parameter_change():
    """Problem.parameter_step: a kappa0 change the Legendre basis spans comes back as its coefficients; one
    orthogonal to the basis moves nothing; the damping shortens the step."""
    poly = PolynomialCurvature(2, degree=4)
    poly.double()
    prob = _two_rods(poly)
    idx = torch.arange(2)
    basis = poly.basis(prob.s_nodes).detach()  # (N, P)
    c = torch.tensor([[0.5, -1.0, 2.0, 0.25, -0.75], [1.0, 0.0, 0.0, 0.0, 3.0]], dtype=torch.float64)
    torch.testing.assert_close(prob.parameter_step(idx, c @ basis.T, 1e-12), c, rtol=1e-8, atol=1e-10)
    q, _ = torch.linalg.qr(torch.cat((basis, torch.randn(41, 1, dtype=torch.float64,
                                                         generator=torch.Generator().manual_seed(0))), 1))
    off = q[:, -1].expand(2, -1)
    assert float(prob.parameter_step(idx, off, 1e-12).abs().max()) < 1e-10
    damped = prob.parameter_step(idx, c @ basis.T, 1e-3)
    assert bool((damped.norm(dim=1) < c.norm(dim=1)).all())


def test_a_function_space_step_with_more_parameters_than_nodes_is_the_same_step():
    """A network with more weights than nodes (193 > 41): the step solved in the nodes' dimension equals the
    damped normal equations in the weights'."""
    mlp = MLPCurvature(2, width=64, generator=torch.Generator().manual_seed(2)).double()
    prob = _two_rods(mlp)
    idx = torch.arange(2)
    dk = torch.randn(2, 41, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    jk = mlp.jacobian(prob.s_nodes)
    assert jk.shape[2] > jk.shape[1]
    a = jk.transpose(1, 2) @ jk
    lam = 1e-3 * a.diagonal(dim1=1, dim2=2).mean(1)
    primal = torch.linalg.solve(a + lam[:, None, None] * torch.eye(a.shape[-1], dtype=a.dtype),
                                (jk.transpose(1, 2) @ dk[..., None])[..., 0])
    torch.testing.assert_close(prob.parameter_step(idx, dk, 1e-3), primal, rtol=1e-8, atol=1e-10)


def test_the_problem_asked_takes_function_space_for_a_network_and_coefficients_for_legendre():
    """final_space "auto": an MLP's problem asked steps in function space, the levels below it do not; the
    Legendre series keeps its coefficients (docs/design.md §8)."""
    def run(surrogate, space):
        return rodnet.design(paper_target(4), ETA, surrogate=surrogate, optimizer=Adam(final_space=space),
                             max_iter=12, discrepancy=None, **walk(stages=2, stage_iter=3))

    mlp = {space: run("mlp", space) for space in ("auto", "function", "parameters")}
    said = [any("Adam steps in function space" in e for e in r.events) for r in mlp.values()]
    assert said == [True, True, False]
    assert mlp["auto"].history["loss"] == mlp["function"].history["loss"]
    levels, asked = slice(0, 7), slice(7, None)
    assert mlp["function"].history["loss"][levels] == mlp["parameters"].history["loss"][levels]
    assert mlp["function"].history["loss"][asked] != mlp["parameters"].history["loss"][asked]
    poly = {space: run("poly", space) for space in ("auto", "parameters")}
    assert poly["auto"].history["loss"] == poly["parameters"].history["loss"]
    assert not any("function space" in e for e in poly["auto"].events)


def test_continuation_levels_are_recorded(tmp_path):
    """The level of each iteration in the history's records and in TensorBoard; each level stops by its own rules
    and the problem asked gets the rest of max_iter."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from rodnet.report import TensorBoardCallback

    tb = TensorBoardCallback(tmp_path, every=100)
    seen = []

    class Levels(rodnet.Callback):
        def on_iteration(self, record):
            seen.append((record.iteration, record.load))

    r = rodnet.design(paper_target(4), ETA, max_iter=9, discrepancy=None, callbacks=[tb, Levels()],
                      **walk(stages=2, stage_iter=3))
    tb.close()
    assert r.iterations == 9 and r.continuation_stages == 2
    assert [t for _, t in seen] == [1.0] + [pytest.approx(1 / 3)] * 3 + [pytest.approx(2 / 3)] * 3 + [1.0] * 3
    acc = EventAccumulator(str(tmp_path))
    acc.Reload()
    levels = [(e.step, e.value) for e in acc.Scalars("continuation/level")]
    assert [s for s, _ in levels] == list(range(1, 10))
    np.testing.assert_allclose([v for _, v in levels], [t for _, t in seen[1:]], rtol=1e-6)
    with pytest.raises(ValueError, match="continuation.stages"):
        Continuation(stages=-1)
