"""The forward solver against answers it does not compute itself."""

import math
import warnings

import numpy as np
import pytest
import torch

import rodnet
from rodnet import Scene, SolverOptions, solve
from rodnet.reference import bvp_reference

POLY = (1.5, -4.0, 6.0, -3.0)  # a fixed "random" polynomial kappa0 = sum c_k s^k


def _poly(s):
    return sum(c * s**k for k, c in enumerate(POLY))


SHAPES = {
    "straight": lambda s: 0.0 * s,
    "circle": lambda s: 2 * math.pi + 0.0 * s,
    "linear": lambda s: 12.0 * s,
    "poly": _poly,
}
ETAS = (0.1, 1.0, 5.0, 10.0, 15.0, 30.0, 100.0)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("eta", ETAS)
def test_agrees_with_collocation_oracle(shape, eta):
    # scipy solve_bvp on the paper's full 6-state BVP at tol 1e-9: an independent method and code path.
    fn = SHAPES[shape]
    ref = bvp_reference(lambda s: fn(np.asarray(s)), eta)
    sol = solve(lambda s: fn(s), Scene(eta=eta), n_nodes=201)
    assert sol.converged.all()
    r = ref(sol.s.numpy())
    err = max(np.abs(sol.x[0].numpy() - r[4]).max(), np.abs(sol.y[0].numpy() - r[5]).max())
    assert err <= 1e-6 * 1.0, f"max position difference {err:.2e}"


def test_linear_beam_limit():
    eta = 1e-3
    sol = solve(torch.zeros(1, 201), Scene(eta=eta))
    deflection = -sol.y[0, -1].item()
    assert abs(deflection - eta / 8) <= 1e-3 * eta / 8


def test_zero_load_gives_natural_shape():
    # a circle of curvature 2 pi: x = sin(2 pi s)/(2 pi), y = (1 - cos(2 pi s))/(2 pi)
    k = 2 * math.pi
    sol = solve(torch.full((1, 201), k), Scene(eta=1e-9))
    s = sol.s
    assert torch.allclose(sol.x[0], torch.sin(k * s) / k, atol=1e-8)
    assert torch.allclose(sol.y[0], (1 - torch.cos(k * s)) / k, atol=1e-8)


def _forced_general(scene_kw):
    # A zero follower force changes no physics but makes the solver carry V and T as unknown states.
    return Scene(**scene_kw, tip_follower_force=0.0)


@pytest.mark.parametrize("tip", [(0.0, 0.0), (0.3, -0.2)])
def test_internal_force_closed_form(tip):
    kw = dict(eta=8.0, theta0=0.3)
    kappa = lambda s: _poly(s)  # noqa: E731
    general = solve(kappa, _forced_general(dict(**kw, tip_force=tip)), n_nodes=201)
    assert general.converged.all()
    s, th = general.s, general.theta[0]
    px, py = tip
    t_closed = (s - 1.0) * torch.sin(th) + px * torch.cos(th) + py * torch.sin(th)
    v_closed = (1.0 - s) * torch.cos(th) + px * torch.sin(th) - py * torch.cos(th)
    assert torch.allclose(general.T[0], t_closed, atol=1e-9)
    assert torch.allclose(general.V[0], v_closed, atol=1e-9)
    reduced = solve(kappa, Scene(**kw, tip_force=tip), n_nodes=201)
    assert torch.allclose(reduced.x, general.x, atol=1e-9) and torch.allclose(reduced.y, general.y, atol=1e-9)


def test_moment_is_weight_of_hanging_part():
    # docs/physics.md §3: M(s) = -int_s^S (x(t) - x(s)) dt, by quadrature on a fine grid
    sol = solve(lambda s: _poly(s), Scene(eta=12.0), n_nodes=2001)
    x = sol.x[0].numpy()
    s = sol.s.numpy()
    from scipy.integrate import cumulative_trapezoid

    tail = cumulative_trapezoid(x[::-1], s[::-1], initial=0.0)[::-1]  # int_S^s x dt
    m_quad = tail + x * (1.0 - s)  # -int_s^S x dt + x(s)(S - s)
    assert np.abs(sol.M[0].numpy() - m_quad).max() < 1e-6


def test_tip_force_against_oracle():
    ref = bvp_reference(lambda s: 3.0 + 0 * s, 6.0, tip=(0.2, -0.3))
    sol = solve(lambda s: 3.0 + 0 * s, Scene(eta=6.0, tip_force=(0.2, -0.3)), n_nodes=201)
    r = ref(sol.s.numpy())
    assert np.abs(sol.x[0].numpy() - r[4]).max() < 1e-6 and np.abs(sol.y[0].numpy() - r[5]).max() < 1e-6


def test_follower_force_against_oracle():
    ref = bvp_reference(lambda s: 1.0 + 0 * s, 5.0, follower=0.4)
    sol = solve(lambda s: 1.0 + 0 * s, Scene(eta=5.0, tip_follower_force=0.4), n_nodes=201)
    assert sol.converged.all()
    r = ref(sol.s.numpy())
    assert np.abs(sol.x[0].numpy() - r[4]).max() < 1e-6 and np.abs(sol.y[0].numpy() - r[5]).max() < 1e-6


def test_only_needed_unknowns():
    assert solve(torch.zeros(1, 11), Scene(eta=1.0)).starts.shape[-1] == 2
    assert solve(torch.zeros(1, 11), Scene(eta=1.0, tip_force=(0, -1))).starts.shape[-1] == 2
    assert solve(torch.zeros(1, 11), Scene(eta=1.0, tip_follower_force=0.1)).starts.shape[-1] == 4


def test_batched_equals_one_at_a_time():
    g = torch.Generator().manual_seed(1)
    kappa = torch.randn(5, 101, generator=g).cumsum(-1) * 0.3
    eta = torch.tensor([0.5, 3.0, 8.0, 15.0, 25.0])
    batch = solve(kappa, Scene(eta=eta))
    assert batch.converged.all()
    for i in range(5):
        one = solve(kappa[i:i + 1], Scene(eta=float(eta[i])))
        assert torch.allclose(batch.x[i], one.x[0], atol=1e-10)
        assert torch.allclose(batch.y[i], one.y[0], atol=1e-10)


def test_rk4_converges_at_fourth_order():
    scene = Scene(eta=10.0)
    fine = solve(lambda s: _poly(s), scene, n_nodes=3201)
    errs = []
    for n in (26, 51, 101):
        sol = solve(lambda s: _poly(s), scene, n_nodes=n)
        stride = (3201 - 1) // (n - 1)
        errs.append(max((sol.x[0] - fine.x[0, ::stride]).abs().max(), (sol.y[0] - fine.y[0, ::stride]).abs().max()))
    assert errs[0] / errs[1] >= 10 and errs[1] / errs[2] >= 10, errs


def test_grid_kappa_is_fourth_order_too():
    # kappa0 given on the nodes is interpolated by local cubics, which must not spoil RK4's order
    scene = Scene(eta=10.0)
    fine = solve(lambda s: _poly(s), scene, n_nodes=3201)
    errs = []
    for n in (26, 51, 101):
        s = torch.linspace(0, 1, n)
        sol = solve(_poly(s)[None], scene)
        stride = (3201 - 1) // (n - 1)
        errs.append((sol.y[0] - fine.y[0, ::stride]).abs().max())
    assert errs[0] / errs[1] >= 10 and errs[1] / errs[2] >= 10, errs


def test_dopri5_agrees_with_rk4():
    kappa = lambda s: _poly(s)  # noqa: E731
    a = solve(kappa, Scene(eta=10.0), n_nodes=1601)
    b = solve(kappa, Scene(eta=10.0), n_nodes=101, options=SolverOptions(method="dopri5", rtol=1e-10, atol=1e-12))
    assert b.converged.all()
    assert (a.y[0, ::16] - b.y[0]).abs().max() < 1e-8


HARD = {
    "straight_eta100": (lambda s: 0.0 * s, 100.0),
    "circle_eta15": (lambda s: 2 * math.pi + 0.0 * s, 15.0),
    "two_turn_spiral_eta30": (lambda s: 8 * math.pi * s, 30.0),
}


@pytest.mark.parametrize("case", HARD)
def test_hard_cases_stable_branch(case):
    fn, eta = HARD[case]
    sol = solve(lambda s: fn(s), Scene(eta=eta), n_nodes=401)
    assert sol.converged.all() and sol.residual.max() <= 1e-10
    assert torch.isfinite(sol.x).all() and torch.isfinite(sol.theta).all()
    ref = bvp_reference(lambda s: fn(np.asarray(s)), eta, n_eta=80)  # follows the loading path from eta = 0
    r = ref(sol.s.numpy())
    assert np.abs(sol.x[0].numpy() - r[4]).max() < 1e-6 and np.abs(sol.y[0].numpy() - r[5]).max() < 1e-6


def test_float32_works():
    sol = solve(torch.zeros(2, 101, dtype=torch.float32), Scene(eta=torch.tensor([5.0, 15.0])))
    ref = solve(torch.zeros(2, 101), Scene(eta=torch.tensor([5.0, 15.0])))
    assert sol.x.dtype == torch.float32 and sol.converged.all()
    assert (sol.y.double() - ref.y).abs().max() < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("curved", [False, True])
def test_real_soft_rod(curved):
    # a 1 m rubber rod of 2 mm radius: eta*L^3 ~ 1e4
    scene = Scene.from_si(youngs_modulus=1e6, density=1100.0, radius=2e-3, length=1.0)
    assert 0.9e4 < scene.eta < 1.2e4
    fn = (lambda s: 4 * math.pi * s) if curved else (lambda s: 0.0 * s)
    coarse = solve(fn, scene, n_nodes=1001)
    fine = solve(fn, scene, n_nodes=2001)
    assert coarse.converged.all() and fine.converged.all() and fine.residual.max() <= 1e-10
    assert (coarse.y[0] - fine.y[0, ::2]).abs().max() < 1e-5  # grid-converged
    assert fine.y[0, -1] < -0.9  # it hangs down


def test_si_conversion():
    e, rho, r, g = 2e9, 1200.0, 1e-3, 9.81
    expect = rho * math.pi * r**2 * g / (e * math.pi * r**4 / 4)
    assert math.isclose(rodnet.eta_from_si(e, rho, radius=r, g=g), expect, rel_tol=1e-12)


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: Scene(eta=-1.0), "eta"),
        (lambda: Scene(eta=1.0, length=0.0), "length"),
        (lambda: solve(torch.tensor([[0.0, float("nan"), 0.0]]), Scene()), "non-finite"),
        (lambda: solve(torch.zeros(1, 1), Scene()), "2 nodes"),
        (lambda: Scene(effects=("gravity", "magnetism")), "magnetism"),
        (lambda: rodnet.eta_from_si(-1.0, 1000.0, radius=1e-3), "youngs_modulus"),
        (lambda: SolverOptions(method="euler"), "method"),
    ],
)
def test_bad_input_names_the_problem(call, word):
    with pytest.raises(ValueError, match=word):
        call()


def test_not_found_is_reported_not_converged():
    opts = SolverOptions(max_newton=2, max_load_steps=2)
    sol = solve(lambda s: 8 * math.pi * s, Scene(eta=60.0), n_nodes=201, options=opts)
    assert not sol.converged.any()
    assert (sol.residual > 1e-10).all()


def test_warm_start_across_segment_counts():
    # one rod (short segments) warm-starts a batch of 100 (longer segments): Newton from the shape, no continuation
    kappa = (3 - 4 * torch.linspace(0, 1, 101))[None]
    one = solve(kappa, Scene(eta=10.0))
    many = solve(kappa.repeat(100, 1), Scene(eta=10.0), init=one)
    assert one.starts.shape[1] != many.starts.shape[1]
    assert (many.load_steps == 0).all() and many.converged.all()
    assert (many.x - one.x).abs().max() < 1e-12


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_refused_naming_the_dtype(dtype):
    with pytest.raises(ValueError, match=rf"kappa0's dtype is {dtype}; the solver works in torch.float64 or"):
        solve(torch.zeros(1, 11, dtype=dtype), Scene())
    with pytest.raises(ValueError, match=rf"dtype is {dtype}"):
        solve(lambda s: 0 * s, Scene(), n_nodes=11, dtype=dtype)


def test_unavailable_device_is_refused_naming_the_device():
    missing = f"cuda:{torch.cuda.device_count()}"  # one past the last CUDA device: never there
    with pytest.raises(ValueError, match=rf"device '{missing}' is not available: torch sees"):
        solve(torch.zeros(1, 11), Scene(), device=missing)
    with pytest.raises(ValueError, match=rf"device '{missing}' is not available"):
        solve(lambda s: 0 * s, Scene(), n_nodes=11, device=missing)
    with pytest.raises(ValueError, match="device 'gpu' is not a torch device"):
        solve(lambda s: 0 * s, Scene(), n_nodes=11, device="gpu")


def test_a_grid_too_coarse_for_kappa0_warns_and_names_the_n_that_resolves_it():
    # kappa0 = 1e3 with no load: the analytic answer is the natural coil of radius 1 mm
    kappa, scene = 1e3, Scene(eta=0.0)

    def coil_error(sol):
        s = sol.s
        exact = torch.stack((torch.sin(kappa * s), 1 - torch.cos(kappa * s)), -1) / kappa
        return float((sol.positions[0] - exact).norm(dim=-1).max())

    with pytest.warns(UserWarning, match=r"h\*max\|kappa0\| = 10 rad per interval on N = 101 .* n_nodes >= 501"):
        coarse = solve(torch.full((1, 101), kappa), scene)
    assert coil_error(coarse) > 0.5 / kappa  # why it warns: the shape is off by half the coil's radius
    with warnings.catch_warnings():  # the N it names: no warning, and the coil within 2 % of its radius
        warnings.simplefilter("error")
        fine = solve(torch.full((1, 501), kappa), scene)
    assert coil_error(fine) < 0.02 / kappa
