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


# -- curve_jacobian through the node cotangents, against the dense implementation it replaced ----------------

def _reference_curve_jacobian(kappa0, scene, s, options=None, init=None):
    """The former curve_jacobian, verbatim in substance: one adjoint backward with all 2n point cotangents.

    Kept here only as the reference: it builds eye(2n) and repeats the whole adjoint state (propagators, model
    Jacobian, forcing) for every cotangent, so its memory grows as n^2.
    """
    from torchdiffeq import odeint

    from rodnet.adjoint import _GAUSS_U, _GAUSS_W, _Saved
    from rodnet.curvature import GridCurvature
    from rodnet.gradients import check_query, converged_solution, hermite_curve
    from rodnet.shooting import prepare

    s = check_query(kappa0, scene, s)
    sol = converged_solution(kappa0, scene, options, init)
    model, _, sh = prepare(kappa0.detach(), scene, options)
    saved = _Saved(sh, model, sol, s)
    b, nq = s.shape
    grad_out = torch.eye(2 * nq, dtype=kappa0.dtype).view(2 * nq, nq, 2).repeat(b, 1, 1)
    bb = grad_out.shape[0]
    reps = bb // b
    d, k, m, n, h = sh.d, sh.k, sh.m, sh.n, sh.h
    dtype = grad_out.dtype
    eta = sh.eta.repeat_interleave(reps)
    length = sh.length
    with torch.enable_grad():
        xg, yg, tg = (v.detach().repeat_interleave(reps, 0).requires_grad_(True) for v in (sol.x, sol.y, sol.theta))
        curve = hermite_curve(h, xg, yg, tg, saved.s_query.repeat_interleave(reps, 0))
        gx, gy, gth = torch.autograd.grad(curve, (xg, yg, tg), grad_out)
    tail = lambda v: torch.flip(torch.cumsum(torch.flip(v[:, 1:], (1,)), 1), (1,))  # noqa: E731
    mux, muy, hj = tail(gx), tail(gy), tail(gth)
    x, y = (v.repeat_interleave(reps, 0) for v in (sol.x, sol.y))
    dx, dy = x[:, 1:] - x[:, :-1], y[:, 1:] - y[:, :-1]
    f_step = -mux * dy + muy * dx
    f_nodes = torch.cat((torch.flip(torch.cumsum(torch.flip(f_step, (1,)), 1), (1,)), f_step.new_zeros(bb, 1)), 1)
    e_nodes = torch.cat((hj.new_zeros(bb, 1), -eta[:, None] * h * torch.cumsum(hj, 1)), 1)
    states = torch.stack((sol.theta, sol.M, sol.V, sol.T), -1)[..., :d].repeat_interleave(reps, 0)
    state_interp = GridCurvature(states.permute(0, 2, 1).reshape(bb * d, n), length)
    theta_nodes = sol.theta.repeat_interleave(reps, 0)
    interp_kappa = GridCurvature(model.kappa0.values.repeat_interleave(reps, 0), length)

    def fields(sq):
        q = state_interp(sq).view(bb, d, -1).permute(0, 2, 1)
        coef = tuple(interp_kappa(sq) if i == 0 else c for i, c in enumerate(model.coefficients(sq)))
        _, a = model.rhs(coef, q, eta[:, None])
        sc = sq.clamp(0.0, length)
        j = torch.floor(sc / h).long().clamp(0, n - 2)
        pos = hermite_curve(h, x, y, theta_nodes, sc.expand(bb, -1))
        jj = j.expand(bb, -1)
        at = lambda v, idx: torch.gather(v, 1, idx)  # noqa: E731
        f = (at(f_nodes, jj + 1) - at(mux, jj) * (at(y, jj + 1) - pos[..., 1])
             + at(muy, jj) * (at(x, jj + 1) - pos[..., 0]))
        e = at(e_nodes, jj) - eta[:, None] * at(hj, jj) * (sc - j * h)
        inside = (sq <= length * (1 + 1e-12)).to(dtype)
        return q, a * inside[:, None, None], f * inside, e * inside

    def func(tau, state):
        _, a, f, e = fields(sh.seg_start + tau)
        lam, psi = state[..., :d], state[..., d:].unflatten(-1, (d, d))
        at = a.transpose(-1, -2)
        shifted = lam.clone()
        shifted[..., 1] = shifted[..., 1] + e
        dlam = -(at @ shifted[..., None])[..., 0]
        dlam[..., 1] = dlam[..., 1] - eta[:, None] * f
        return torch.cat((dlam, (-(at @ psi)).flatten(-2)), -1)

    gauss = _GAUSS_U.to(dtype)
    inner = (torch.arange(m, dtype=dtype)[:, None] + (gauss + 1) / 2).flatten()
    local = torch.cat((torch.arange(m + 1, dtype=dtype), inner))
    local, order = torch.sort(local * h, descending=True)
    y0 = torch.cat((grad_out.new_zeros(bb, k, d), torch.eye(d, dtype=dtype).expand(bb, k, d, d).flatten(-2)), -1)
    if sh.opts.method == "rk4":
        out = odeint(func, y0, local, method="rk4", options=dict(step_size=h, interp="cubic"))
    else:
        out = odeint(func, y0, local, method="dopri5", rtol=sh.opts.rtol, atol=sh.opts.atol)
    out = torch.empty_like(out).index_copy_(0, order, out)
    node_out, gauss_out = out[: m + 1], out[m + 1:].unflatten(0, (m, 3))
    jac = sol.newton_matrix.repeat_interleave(reps, 0)
    xi = torch.linalg.solve(jac.transpose(-1, -2), -node_out[0, ..., :d].reshape(bb, k * d)).view(bb, k, d)
    _, dg = model.tip_residual(states[:, -1, :])
    nu = xi.clone()
    nu[:, -1] = (dg.transpose(-1, -2) @ xi[:, -1, 1:, None])[..., 0]
    lam_g = (gauss_out[..., d:].unflatten(-1, (d, d)) @ nu[..., None])[..., 0] + gauss_out[..., :d]
    s_flat = (sh.seg_start[:, None, None] + (torch.arange(m, dtype=dtype)[:, None] + (gauss + 1) / 2) * h).reshape(-1)
    q, _, f, _ = fields(s_flat)
    lam_flat = lam_g.permute(2, 3, 0, 1, 4).reshape(bb, -1, d)
    j = torch.floor(s_flat.clamp(0.0, length) / h).long().clamp(0, n - 2)
    density = lam_flat[..., 0] + f + hj[:, j]
    if d == 4:
        density = density + lam_flat[..., 2] * q[..., 3] - lam_flat[..., 3] * q[..., 2]
    weights = (_GAUSS_W.to(dtype) * h / 2).repeat(k * m)
    valid = (s_flat <= length * (1 + 1e-12)).to(dtype)
    idx, phi = interp_kappa.stencil(s_flat)
    grad = grad_out.new_zeros(bb, n)
    grad.index_add_(1, idx.reshape(-1), ((density * weights * valid)[..., None] * phi).reshape(bb, -1))
    return grad.view(b, nq, 2, -1), sol


def _jacobian_case(eta, n_points, batch, length=2.5, n_nodes=81, seed=0, **scene_kw):
    """kappa0 (B, N), a scene and per-rod points s (B, n) in [0, S]: both ends, a node, the rest random."""
    g = torch.linspace(0, 1, n_nodes)
    kappa = torch.stack([(1.0 + 2 * g - g**2) / length, (0.5 - 1.5 * g) / length])[:batch]
    scene = Scene(eta=torch.tensor([eta, eta / 3])[:batch], length=length, **scene_kw)
    s = torch.rand(batch, n_points, generator=torch.Generator().manual_seed(seed)) * length
    s[:, 0], s[:, -1] = 0.0, length
    s[:, n_points // 2] = 7 * length / (n_nodes - 1)  # exactly on a node (interval boundary)
    if batch > 1:
        s[1] = s[1].flip(0) ** 2 / length  # the second rod gets its own, differently spread points
    return kappa, scene, s


@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("n_points", [7, 101])
@pytest.mark.parametrize("eta", [1.0, 10.0, 30.0])
def test_curve_jacobian_matches_dense_reference(eta, n_points, batch):
    # the node-cotangent Jacobian is the same linear map as the 2n point cotangents, summed in another order:
    # they agree to roundoff (measured 2e-16..4e-15)
    kappa, scene, s = _jacobian_case(eta, n_points, batch)
    jac, sol = curve_jacobian(kappa, scene, s)
    ref, _ = _reference_curve_jacobian(kappa, scene, s)
    assert jac.shape == ref.shape == (batch, n_points, 2, 81) and jac.dtype == ref.dtype
    assert jac.is_contiguous() and isinstance(sol, rodnet.Solution)
    assert _rel(jac, ref) <= 1e-9
    # the clamp point does not move
    assert (s == 0).sum() == batch and jac[s == 0].abs().max() == 0.0


def test_curve_jacobian_general_model_matches_dense_reference():
    # follower + dead tip force: the 4-state model (kappa0 enters V', T' too), unit length
    kappa, scene, s = _jacobian_case(10.0, 31, 2, length=1.0, n_nodes=61, tip_follower_force=0.4,
                                     tip_force=(0.2, -0.3))
    assert scene.needs_general_shooting
    jac, _ = curve_jacobian(kappa, scene, s)
    ref, _ = _reference_curve_jacobian(kappa, scene, s)
    assert _rel(jac, ref) <= 1e-9


def test_curve_jacobian_dopri5_matches_dense_reference():
    # dopri5 picks its steps from the error norm of the whole batched state, so two ways of batching the
    # cotangents differ at the integration tolerance: measured ~1e-8 at the default rtol 1e-9, 7e-11 at 1e-12
    kappa, scene, s = _jacobian_case(10.0, 7, 1, length=1.0, n_nodes=41)
    opts = rodnet.SolverOptions(method="dopri5", rtol=1e-12, atol=1e-14)
    jac, sol = curve_jacobian(kappa, scene, s, options=opts)
    ref, _ = _reference_curve_jacobian(kappa, scene, s, options=opts, init=sol)
    assert _rel(jac, ref) <= 1e-9


def test_curve_jacobian_rows_do_not_depend_on_the_other_points():
    # the node Jacobian is computed once whatever the points; each row only reads its own interval
    kappa, scene, s = _jacobian_case(10.0, 2000, 2, n_nodes=101)
    jac, _ = curve_jacobian(kappa, scene, s)
    pick = torch.tensor([0, 3, 1000, 1999])
    sub, _ = curve_jacobian(kappa, scene, s[:, pick])
    assert _rel(jac[:, pick], sub) <= 1e-14
    one, _ = curve_jacobian(kappa[1:], Scene(eta=scene.eta[1:], length=scene.length), s[1:, pick[:2]])
    assert _rel(jac[1:, pick[:2]], one) <= 1e-14


_MEMORY_SCRIPT = r"""
import sys, time
import torch
torch.set_num_threads(1)
torch.set_default_dtype(torch.float64)
import rodnet
from rodnet.adjoint import curve_jacobian

def mib(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) / 1024

grid = torch.linspace(0, 1, 201)
kappa = (1.0 + 2 * grid - grid**2)[None]
scene = rodnet.Scene(eta=10.0)
sol = rodnet.solve(kappa, scene)
curve_jacobian(kappa, scene, grid[None, :7], init=sol)  # warm up
for n in map(int, sys.argv[1:]):
    s = torch.linspace(0, 1, n)
    open("/proc/self/clear_refs", "w").write("5")  # reset the peak RSS (VmHWM) to the current RSS
    before = mib("VmRSS")
    t = time.perf_counter()
    jac, _ = curve_jacobian(kappa, scene, s, init=sol)
    seconds = time.perf_counter() - t
    peak = mib("VmHWM") - before  # read before the checks below, which allocate themselves
    assert jac.shape == (1, n, 2, 201) and bool(torch.isfinite(jac).all())
    print(n, peak, seconds, flush=True)
    del jac
"""


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/clear_refs"), reason="needs Linux /proc")
def test_curve_jacobian_memory_is_bounded_for_many_points():
    # the dense version needed eye(2n) and 2n copies of the adjoint state: 0.9 GB at n = 1000, > 24 GB at
    # n = 10 000. Now: node Jacobian O(N^2) + output 2n*N doubles (32 MB at n = 10 000, 320 MB at 100 000).
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, "10000", "100000"], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    peaks = {int(n): (float(mb), float(sec)) for n, mb, sec in (line.split() for line in run.stdout.splitlines())}
    assert peaks[10000][0] < 1536 and peaks[100000][0] < 1536, peaks
