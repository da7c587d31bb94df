"""Gradient checks: the adjoint against finite differences, autograd, torchdiffeq's adjoint and gradcheck."""

import math

import pytest
import torch

import rodnet
from rodnet import Scene, deformed_curve
from rodnet.adjoint import curve_jacobian


class Legendre(torch.nn.Module):
    """kappa0(s) = sum_k c_k P_k(2s/S - 1): a small polynomial surrogate for the checks."""

    def __init__(self, coeffs):
        super().__init__()
        self.c = torch.nn.Parameter(torch.as_tensor(coeffs, dtype=torch.float64))

    def forward(self, s):
        u = 2 * s - 1
        p = [torch.ones_like(u), u]
        for k in range(1, len(self.c) - 1):
            p.append(((2 * k + 1) * u * p[k] - k * p[k - 1]) / (k + 1))
        return sum(c * pk for c, pk in zip(self.c, p))[None]


class TinyMLP(torch.nn.Module):
    def __init__(self, width=8, seed=0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.w1 = torch.nn.Parameter(torch.randn(width, 1, generator=g))
        self.b1 = torch.nn.Parameter(torch.randn(width, generator=g))
        self.w2 = torch.nn.Parameter(torch.randn(1, width, generator=g) * 2)
        self.b2 = torch.nn.Parameter(torch.tensor([1.0]))

    def forward(self, s):
        return (torch.tanh(s[:, None] @ self.w1.T + self.b1) @ self.w2.T + self.b2).T


TARGETS = {  # measured points (n, 2) at arc length s_i: two shapes, off the solver's nodes
    "arc": lambda s: torch.stack((torch.sin(2.5 * s) / 2.5, (torch.cos(2.5 * s) - 1) / 2.5), -1),
    "hook": lambda s: torch.stack((s - 0.3 * s**3, -0.8 * s**2), -1),
}


def _loss_fn(module, scene, n_nodes, s_query, target, gradient):
    grid = torch.linspace(0, scene.length, n_nodes)

    def loss():
        curve = deformed_curve(module(grid), scene, s_query, gradient=gradient)
        return ((curve - target) ** 2).sum(-1).mean()
    return loss


def _fd_grad(module, loss, eps=1e-5):
    grads = []
    with torch.no_grad():
        for p in module.parameters():
            g = torch.zeros_like(p)
            for i in range(p.numel()):
                old = p.view(-1)[i].item()
                p.view(-1)[i] = old + eps
                up = loss().item()
                p.view(-1)[i] = old - eps
                down = loss().item()
                p.view(-1)[i] = old
                g.view(-1)[i] = (up - down) / (2 * eps)
            grads.append(g)
    return torch.cat([g.flatten() for g in grads])


def _adjoint_grad(module, loss):
    module.zero_grad()
    loss().backward()
    return torch.cat([p.grad.flatten() for p in module.parameters()])


def _rel(a, b):
    return ((a - b).abs().max() / b.abs().max()).item()


@pytest.mark.parametrize("eta", [1.0, 10.0, 30.0])
@pytest.mark.parametrize("shape", TARGETS)
@pytest.mark.parametrize("surrogate", ["poly", "mlp"])
def test_adjoint_matches_central_differences(eta, shape, surrogate):
    # Tolerance 1e-6: central differences with eps = 1e-5 carry O(eps^2) ~ 1e-10 truncation and ~1e-11 roundoff;
    # the adjoint is the continuous adjoint of an RK4 solve, O(h^4) ~ 1e-10 apart from the discrete derivative at
    # N = 401 (measured 1e-11..6e-10). So 1e-6 leaves room, yet catches any missing term.
    module = Legendre([2.0, -1.5, 1.0, 0.5]) if surrogate == "poly" else TinyMLP()
    s_query = torch.linspace(0.02, 1.0, 41)
    loss = _loss_fn(module, Scene(eta=eta), 401, s_query, TARGETS[shape](s_query), "adjoint")
    assert _rel(_adjoint_grad(module, loss), _fd_grad(module, loss)) <= 1e-6


def test_adjoint_matches_autograd_and_odeint_adjoint():
    module = Legendre([1.0, 2.0, -1.0, 0.3])
    s_query = torch.rand(1, 30).sort(-1).values
    target = TARGETS["hook"](s_query)
    grads = {g: _adjoint_grad(module, _loss_fn(module, Scene(eta=10.0), 401, s_query, target, g))
             for g in ("adjoint", "autograd", "odeint_adjoint")}
    # autograd is the exact derivative of the discrete solve; the continuous adjoint is O(h^4) ~ 1e-10 from it
    assert _rel(grads["adjoint"], grads["autograd"]) <= 1e-8
    # torchdiffeq's adjoint integrates its own continuous adjoint with RK4 on the same grid: also O(h^4)
    assert _rel(grads["odeint_adjoint"], grads["autograd"]) <= 1e-6


def test_gradcheck_float64():
    # gradcheck perturbs single grid nodes; on a smooth parametrisation the adjoint is exact to O(h^4)
    coeffs = torch.tensor([1.0, -0.5, 0.7], requires_grad=True)
    grid = torch.linspace(0, 1, 41)
    s_query = torch.tensor([0.1, 0.35, 0.6, 0.95])

    def f(c):
        return deformed_curve((c[0] + c[1] * grid + c[2] * grid**2)[None], Scene(eta=5.0), s_query)

    assert torch.autograd.gradcheck(f, (coeffs,), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_unused_parameters_get_exact_zero():
    # With no load (eta = 0), kappa0 beyond the last measured point cannot move it: exactly zero gradient there.
    n = 101
    kappa = torch.full((1, n), 1.0, requires_grad=True)
    s_query = torch.tensor([0.1, 0.2, 0.3])
    deformed_curve(kappa, Scene(eta=0.0), s_query).sum().backward()
    assert (kappa.grad[0, 40:] == 0).all() and kappa.grad[0, 5:30].abs().min() > 0
    # and a dead MLP unit (zero outgoing weight) gives its incoming weights exactly zero gradient
    mlp = TinyMLP()
    with torch.no_grad():
        mlp.w2[0, 3] = 0.0
    grid = torch.linspace(0, 1, 101)
    deformed_curve(mlp(grid), Scene(eta=10.0), s_query).sum().backward()
    assert mlp.w1.grad[3].item() == 0.0 and mlp.b1.grad[3].item() == 0.0


HARD = {
    "eta100": ([0.0, 0.3, 0.0, 0.0], 100.0, None),
    "circle": ([2 * math.pi, 0.2, 0.0, 0.0], 15.0, None),
    "two_turn_spiral": ([4 * math.pi, 4 * math.pi, 0.0, 0.0], 30.0, None),
    "clustered_at_clamp": ([2.0, -1.0, 0.5, 0.0], 10.0, torch.linspace(0.0, 0.1, 40) ** 2 * 10),
}


@pytest.mark.parametrize("case", HARD)
def test_hard_cases_gradient(case):
    # tolerance 1e-5 (stated by the issue); soft rods amplify the O(h^4) adjoint/discrete gap, still far below
    coeffs, eta, s_query = HARD[case]
    module = Legendre(coeffs)
    s_query = torch.linspace(0.05, 1.0, 33) if s_query is None else s_query.clamp(0, 1)
    scene = Scene(eta=eta)
    with torch.no_grad():
        target = deformed_curve(module(torch.linspace(0, 1, 401)) * 1.05, scene, s_query) + 0.01
    loss = _loss_fn(module, scene, 401, s_query, target, "adjoint")
    g = _adjoint_grad(module, loss)
    assert torch.isfinite(g).all()
    assert _rel(g, _fd_grad(module, loss, eps=1e-6)) <= 1e-5


def test_float32_gradient():
    s_query = torch.linspace(0.1, 1.0, 20)
    grid = torch.linspace(0, 1, 201)
    k64 = (1.0 + 2 * grid - grid**2)[None].requires_grad_(True)
    k32 = k64.detach().float().requires_grad_(True)
    for k in (k64, k32):
        deformed_curve(k, Scene(eta=10.0), s_query.to(k.dtype))[..., 1].sum().backward()
    assert k32.grad.dtype == torch.float32
    assert _rel(k32.grad.double(), k64.grad) <= 1e-3


def test_jacobian_matches_vjps():
    grid = torch.linspace(0, 1, 101)
    kappa = (1.0 + grid)[None].repeat(2, 1)
    kappa[1] *= -1
    s_query = torch.tensor([0.3, 0.7, 1.0])
    scene = Scene(eta=torch.tensor([4.0, 12.0]))
    jac, _ = curve_jacobian(kappa, scene, s_query)
    assert jac.shape == (2, 3, 2, 101)
    w = torch.randn(2, 3, 2)
    vjp = {}
    for g in ("adjoint", "autograd"):
        k = kappa.clone().requires_grad_(True)
        (deformed_curve(k, scene, s_query, gradient=g) * w).sum().backward()
        vjp[g] = k.grad
    # all 2n cotangents in one backward are the same adjoint as one cotangent at a time
    assert _rel(torch.einsum("bqcn,bqc->bn", jac, w), vjp["adjoint"]) <= 1e-12
    # against the exact discrete derivative, along a smooth direction of kappa0 (see test_gradcheck_float64)
    direction = torch.cos(3 * grid)
    assert _rel(torch.einsum("bqcn,bqc,n->b", jac, w, direction), vjp["autograd"] @ direction) <= 1e-6


@pytest.mark.parametrize(
    "args, word",
    [
        ((torch.zeros(2, 11), Scene(), torch.zeros(3, 4)), "s must have shape"),
        ((torch.zeros(1, 11), Scene(), torch.tensor([0.1, float("nan")])), "non-finite"),
        ((torch.zeros(1, 11), Scene(), torch.tensor([0.1, 1.5])), r"\[0, S\]"),
        ((torch.zeros(11), Scene(), torch.tensor([0.1])), "shape \\(B, N\\)"),
        ((torch.full((1, 11), float("inf")), Scene(), torch.tensor([0.1])), "kappa0"),
    ],
)
def test_bad_input(args, word):
    with pytest.raises(ValueError, match=word):
        deformed_curve(*args)


def test_unknown_gradient_method():
    with pytest.raises(ValueError, match="gradient"):
        deformed_curve(torch.zeros(1, 11), Scene(), torch.tensor([0.5]), gradient="magic")


def test_not_converged_raises():
    opts = rodnet.SolverOptions(max_newton=1, max_load_steps=1)
    with pytest.raises(rodnet.NotConvergedError):
        deformed_curve(torch.full((1, 101), 25.0), Scene(eta=60.0), torch.tensor([0.5]), options=opts)
