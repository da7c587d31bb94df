"""The spatial rod model (docs/physics.md "Rods in space: the model") against answers it does not compute itself:
the planar model on planar scenes, rotated scenes, the balance laws by finite differences on the output, the helix
of a constant rest Darboux vector, and tabulated section constants."""

import math

import numpy as np
import pytest
import torch

from rodnet import Scene, SolverOptions, solve
from rodnet import rotations as so3
from rodnet.models import SpatialRod
from rodnet.shooting import prepare

SPATIAL = SolverOptions(model="spatial", tol=1e-12)
PLANAR = SolverOptions(tol=1e-12)
N = 101


def _grid(n=N, length=1.0):
    return torch.linspace(0.0, length, n)


def _random_rotation(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.linalg.det(q) > 0 else -q


def _d4(v: torch.Tensor, h: float) -> torch.Tensor:
    """Fourth-order central differences along axis 1 on the interior nodes 2 .. N-3."""
    return (-v[:, 4:] + 8 * v[:, 3:-1] - 8 * v[:, 1:-3] + v[:, :-4]) / (12 * h)


# -- the plane inside space ---------------------------------------------------------------------------------------
PLANAR_BATCH = dict(eta=(0.1, 1.0, 5.0, 10.0, 15.0, 30.0), theta0=(0.0, -1.0, 0.7, math.pi / 2, 3.0, 0.0))


def _planar_shapes(s):
    return torch.stack((0 * s, 2 * math.pi + 0 * s, 12 * s, 1.5 - 4 * s + 6 * s**2 - 3 * s**3, 3 * s, 1.0 + 0 * s))


@pytest.mark.parametrize("loads", [dict(), dict(tip_force=(0.2, -0.3)), dict(gravity=(0.3, -1.0, 0.0)),
                                   dict(clamp_frame=((0.0, 0.0, 1.0), (0.6, -0.8, 0.0), (0.8, 0.6, 0.0)),
                                        theta0=None)])
def test_spatial_model_reproduces_planar_scenes(loads):
    kw = {**PLANAR_BATCH, **loads}
    if kw["theta0"] is None:
        del kw["theta0"]
    scene = Scene(**kw)
    assert scene.model == "planar"
    kappa = _planar_shapes(_grid())
    plane = solve(kappa, scene, options=PLANAR)
    space = solve(kappa, scene, options=SPATIAL)
    assert plane.model == "planar" and space.model == "spatial"
    assert plane.converged.all() and space.converged.all()
    err = (plane.positions - space.positions[..., :2]).abs().max()
    assert err <= 1e-10, f"planar vs spatial positions differ by {err:.2e}"
    assert space.z.abs().max() <= 1e-12
    assert (plane.theta - space.theta).abs().max() <= 1e-9
    assert (plane.M - space.M).abs().max() <= 1e-10


def test_planar_rest_shape_in_three_components_picks_planar_model():
    kappa = torch.zeros(2, N, 3)
    kappa[..., 0] = 2.0
    assert solve(kappa, Scene(eta=5.0)).model == "planar"
    kappa[1, :, 2] = 0.1
    assert solve(kappa, Scene(eta=5.0)).model == "spatial"


# -- invariance ---------------------------------------------------------------------------------------------------
def _spatial_u0(s):
    return torch.stack((1.0 + s, 2.0 * torch.sin(3 * s), 0.5 - s), -1)[None]


def test_rotating_the_scene_rotates_the_solution():
    frame = _random_rotation(1)  # rows d1, d2, d3
    base = dict(eta=12.0, gravity=(0.2, -1.0, 0.3), tip_force=(0.1, 0.2, -0.3), origin=(0.1, 0.2, 0.3), b2=1.5,
                twist_ratio=0.6)
    q = _random_rotation(7)
    scene = Scene(clamp_frame=frame, **base)
    turned = Scene(clamp_frame=frame @ q.T, **{**base, "gravity": tuple((q @ torch.tensor(base["gravity"])).tolist()),
                                             "tip_force": tuple((q @ torch.tensor(base["tip_force"])).tolist()),
                                             "origin": tuple((q @ torch.tensor(base["origin"])).tolist())})
    a = solve(_spatial_u0, scene, n_nodes=N, options=SPATIAL)
    b = solve(_spatial_u0, turned, n_nodes=N, options=SPATIAL)
    assert a.converged.all() and b.converged.all()
    assert (a.positions @ q.T - b.positions).abs().max() <= 1e-10
    assert (a.frame @ q.T - b.frame).abs().max() <= 1e-10


# -- the balance laws on spatial rest shapes ----------------------------------------------------------------------
SPATIAL_SCENES = {
    "gravity": dict(eta=20.0),
    "gravity_tip": dict(eta=15.0, tip_force=(0.2, 0.1, -0.3)),
    "anisotropic": dict(eta=30.0, b2=2.0, twist_ratio=0.5),
}


@pytest.mark.parametrize("name", SPATIAL_SCENES)
def test_spatial_rest_shapes_satisfy_the_balance_laws(name):
    n = 201
    scene = Scene(**SPATIAL_SCENES[name])
    sol = solve(_spatial_u0, scene, n_nodes=n, options=SPATIAL)
    assert sol.converged.all() and sol.model == "spatial"
    assert sol.z.abs().max() > 1e-2  # it left the plane
    s, h = sol.s, 1.0 / (n - 1)
    d1, d2, d3 = sol.frame.unbind(-2)
    # frame: orthonormal, the clamp at s = 0
    gram = sol.frame @ sol.frame.transpose(-1, -2)
    assert (gram - torch.eye(3)).abs().max() <= 1e-12
    assert (sol.frame[:, 0] - scene.frame_tensor(1, torch.float64, "cpu")).abs().max() <= 1e-12
    # the closed-form dead-load force, written out here
    tip = torch.tensor(SPATIAL_SCENES[name].get("tip_force", (0.0, 0.0, 0.0)))
    n_closed = tip + (1.0 - s)[:, None] * torch.tensor([0.0, -1.0, 0.0])
    assert (sol.n[0] - n_closed).abs().max() <= 1e-14
    # m(S) = 0 and m' = -d3 x n
    assert sol.m[:, -1].abs().max() <= 1e-11
    dm = _d4(sol.m, h)
    balance = dm + torch.linalg.cross(d3, n_closed[None].expand_as(d3))[:, 2:-2]
    assert balance.abs().max() <= 1e-6, f"moment balance off by {balance.abs().max():.2e}"
    # r' = d3
    assert (_d4(sol.positions, h) - d3[:, 2:-2]).abs().max() <= 1e-6
    # d_i' = omega x d_i with omega = R u, u = u0 + eta K^-1 R^T m
    k = torch.tensor([1.0, scene.b2, scene.effective_twist_ratio])
    u = _spatial_u0(s) + scene.eta * torch.stack([(sol.m * d).sum(-1) for d in (d1, d2, d3)], -1) / k
    omega = (u[..., None] * sol.frame).sum(-2)
    for d in (d1, d2, d3):
        err = (_d4(d, h) - torch.linalg.cross(omega, d)[:, 2:-2]).abs().max()
        assert err <= 1e-5, f"frame kinematics off by {err:.2e}"


def test_zero_load_gives_the_helix_of_a_constant_darboux_vector():
    u = torch.tensor([3.0, -2.0, 1.5])
    scene = Scene(eta=0.0, clamp_frame=_random_rotation(3), origin=(0.5, -0.2, 1.0))
    sol = solve(u.expand(1, 201, 3).clone(), scene, options=SPATIAL)
    assert sol.converged.all()
    norm = u.norm()
    axis = scene.frame_tensor(1, torch.float64, "cpu")[0].T @ u / norm  # omega = R u, constant in space
    rel = sol.positions[0] - torch.tensor(scene.origin)
    along = rel @ axis
    across = rel - along[:, None] * axis
    radius = u[:2].norm() / norm**2
    assert (along - sol.s * u[2] / norm).abs().max() <= 1e-9  # pitch 2 pi u3 / |u|^2 per turn
    chord = (2 * radius**2 * (1 - torch.cos(norm * sol.s))).sqrt()
    assert (across.norm(dim=-1) - chord).abs().max() <= 1e-9


# -- the model's Jacobian and the rotations -----------------------------------------------------------------------
def test_spatial_jacobian_matches_finite_differences():
    scene = Scene(eta=7.0, b2=0.7, twist_ratio=0.4, tip_force=(0.1, -0.2, 0.3), gravity=(0.1, -1.0, 0.2))
    model, _, _ = prepare(_spatial_u0, scene, SPATIAL, n_nodes=N)
    assert isinstance(model, SpatialRod)
    s = torch.tensor([0.1, 0.45, 0.8])
    coef = model.coefficients(s)
    frames = torch.stack([_random_rotation(i).T for i in range(3)])[None]  # (1, 3, 3, 3)
    state = torch.randn(1, 3, 6) * torch.tensor([1.0, 1.0, 1.0, 0.3, 0.3, 0.3])
    eta = torch.tensor([[7.0]])
    _, a = model.rhs(coef, state, eta, frames)
    eps = 1e-6
    cols = []
    for j in range(6):  # central differences, column by column
        bump = torch.zeros(6)
        bump[j] = eps
        cols.append((model.rhs(coef, state + bump, eta, frames)[0] - model.rhs(coef, state - bump, eta, frames)[0])
                    / (2 * eps))
    assert (a - torch.stack(cols, -1)).abs().max() <= 1e-8


def test_rotation_maps():
    psi = torch.randn(50, 3)
    psi = psi / psi.norm(dim=-1, keepdim=True) * torch.linspace(0.0, 3.0, 50)[:, None]  # log is asked within pi
    assert (so3.log(so3.exp(psi)) - psi).abs().max() <= 1e-12
    assert (so3.right_jacobian(psi) @ so3.right_jacobian_inv(psi) - torch.eye(3)).abs().max() <= 1e-12
    tiny = torch.randn(5, 3) * 1e-5
    assert (so3.exp(tiny) - torch.linalg.matrix_exp(so3.hat(tiny))).abs().max() <= 1e-15


# -- sections -----------------------------------------------------------------------------------------------------
def test_from_si_sections():
    round_ = Scene.from_si(youngs_modulus=1e6, density=1100.0, length=1.0, radius=2e-3, poisson=0.3)
    assert round_.b2 == 1.0 and abs(round_.effective_twist_ratio - 1 / 1.3) <= 1e-15
    # Timoshenko & Goodier: J = k a b^3 with k = 0.1406 (a/b = 1) and 0.2287 (a/b = 2); I1 = a b^3 / 12
    square = Scene.from_si(youngs_modulus=1e6, density=1100.0, length=1.0, width=2e-3, height=2e-3, poisson=0.5)
    assert square.b2 == 1.0 and abs(square.effective_twist_ratio - 0.1406 * 12 / 3.0) <= 2e-3
    ribbon = Scene.from_si(youngs_modulus=1e6, density=1100.0, length=1.0, width=4e-3, height=2e-3, poisson=0.5)
    assert abs(ribbon.b2 - 4.0) <= 1e-12
    assert abs(ribbon.effective_twist_ratio - 0.2287 * 12 / 3.0) <= 2e-3
    expect_eta = 1100.0 * 8e-6 * 9.80665 / (1e6 * 4e-3 * 2e-3**3 / 12)
    assert abs(ribbon.eta - expect_eta) <= 1e-9 * expect_eta


def test_scene_model():
    assert Scene().model == "planar"
    assert Scene(theta0=1.0, tip_force=(0.1, 0.2)).model == "planar"
    assert Scene(gravity=(0.0, -1.0, 0.1)).model == "spatial"
    assert Scene(tip_force=(0.0, 0.0, 0.1)).model == "spatial"
    assert Scene(clamp_frame=_random_rotation(0)).model == "spatial"


# -- bad input ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    (dict(clamp_frame=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.1))), "orthonormal"),
    (dict(clamp_frame=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0))), "right-handed"),
    (dict(clamp_frame=((1.0, 0.0), (0.0, 1.0))), "clamp_frame"),
    (dict(b2=0.0), "b2"),
    (dict(b2=-1.0), "b2"),
    (dict(poisson=0.6), "poisson"),
    (dict(poisson=-1.0), "poisson"),
    (dict(gravity=(0.0, 0.0, 0.0)), "gravity"),
    (dict(twist_ratio=0.0), "twist_ratio"),
    (dict(tip_force=(0.1, 0.2, 0.3, 0.4)), "tip_force"),
    (dict(tip_follower_force=0.2, gravity=(0.0, -1.0, 0.5)), "follower"),
])
def test_bad_scene_input(kw, match):
    with pytest.raises(ValueError, match=match):
        Scene(**kw)


def test_bad_model_requests():
    with pytest.raises(ValueError, match="model"):
        SolverOptions(model="3d")
    with pytest.raises(ValueError, match="planar"):
        solve(torch.zeros(1, N), Scene(gravity=(0.0, -1.0, 0.2)), options=SolverOptions(model="planar"))
    with pytest.raises(ValueError, match="follower"):
        solve(torch.zeros(1, N), Scene(tip_follower_force=0.1), options=SolverOptions(model="spatial"))
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        solve(torch.zeros(1, N, 2), Scene())


# -- derivatives --------------------------------------------------------------------------------------------------
def _derivative_case():
    n = 31
    s = _grid(n)
    u0 = _spatial_u0(s)
    scene = Scene(eta=12.0, tip_force=(0.1, 0.2, -0.3), b2=1.5, twist_ratio=0.6)
    dirs = torch.zeros(n, 3, 3)
    for c in range(3):  # one smooth bump in each component of u0
        dirs[:, c, c] = torch.exp(-(((s - 0.3 - 0.2 * c) / 0.15) ** 2))
    sol = solve(u0, scene, options=SPATIAL)
    eps = 1e-5
    fd = torch.stack([(solve(u0 + eps * dirs[:, :, c], scene, options=SPATIAL, init=sol).positions
                       - solve(u0 - eps * dirs[:, :, c], scene, options=SPATIAL, init=sol).positions) / (2 * eps)
                      for c in range(3)], -1)  # (1, n, 3, 3): d positions / d (kappa1, kappa2, tau) bumps
    return u0, scene, dirs, sol, fd


def test_spatial_tangents_and_adjoint_match_central_differences():
    from rodnet.spatial_derivatives import spatial_positions, spatial_tangents

    u0, scene, dirs, sol, fd = _derivative_case()
    tan = spatial_tangents(sol, scene, dirs, SPATIAL)
    for c in range(3):
        rel = (tan[..., c] - fd[..., c]).abs().max() / fd[..., c].abs().max()
        assert rel <= 1e-6, f"tangent of u0 component {c}: relative error {rel:.2e}"
    u = u0.clone().requires_grad_(True)
    w = torch.randn(1, u0.shape[1], 3)
    (grad,) = torch.autograd.grad((spatial_positions(u, scene, SPATIAL) * w).sum(), u)
    for c in range(3):
        got = (grad * dirs[:, :, c]).sum()
        want = (fd[..., c] * w).sum()
        assert abs(got - want) <= 1e-6 * abs(want), f"adjoint of u0 component {c}: {got:.10g} vs {want:.10g}"
        # the two routes are both the derivative of the discrete solve: they agree to round-off
        assert abs(got - (tan[..., c] * w).sum()) <= 1e-10 * abs(want)


# -- Newton's linear algebra by blocks ----------------------------------------------------------------------------
@pytest.mark.parametrize("options", [PLANAR, SPATIAL])
def test_block_elimination_solves_the_shooting_matrix(options, monkeypatch):
    from rodnet import blocks

    scene = Scene(eta=(3.0, 40.0), theta0=(0.3, -1.2), tip_force=(0.1, -0.2))
    kappa = torch.stack((2.0 + 0 * _grid(), 6 * _grid() - 2))
    sol = solve(kappa, scene, options=options)
    jac, c = sol.newton_matrix, (3 if sol.model == "spatial" else 1)
    rhs = torch.randn(2, jac.shape[-1], 3)
    f = blocks.factor(sol.newton_blocks, c)
    assert f.ok.all()
    for x, mat in ((blocks.solve(f, rhs), jac), (blocks.solve_transpose(f, rhs), jac.transpose(-1, -2))):
        assert (mat @ x - rhs).abs().max() <= 1e-10 * (1 + mat.abs().max() * x.abs().max())
    monkeypatch.setattr(blocks, "DENSE_MAX", -1)  # every Newton step by blocks
    by_blocks = solve(kappa, scene, options=options)
    assert by_blocks.converged.all()
    assert (by_blocks.positions - sol.positions).abs().max() <= 1e-12


# -- against the independent 13-state collocation (rodnet.reference.bvp_reference_spatial) ------------------------
def _np_u0(s):
    s = np.asarray(s)
    return np.vstack((1.0 + s, 2.0 * np.sin(3 * s), 0.5 - s))


@pytest.mark.parametrize("name", SPATIAL_SCENES)
def test_spatial_model_agrees_with_the_13_state_collocation(name):
    from rodnet.reference import bvp_reference_spatial

    kw = SPATIAL_SCENES[name]
    scene = Scene(**kw)
    sol = solve(_spatial_u0, scene, n_nodes=201, options=SPATIAL)
    assert sol.converged.all()
    ref = bvp_reference_spatial(_np_u0, kw["eta"], b2=scene.b2, twist_ratio=scene.effective_twist_ratio,
                                gravity=(0.0, -1.0, 0.0), clamp_frame=scene.frame_tensor(1, torch.float64, "cpu")[0]
                                .numpy(), tip=kw.get("tip_force", (0.0, 0.0, 0.0)), tol=1e-10, n_eta=8,
                                n_mesh=201)(sol.s.numpy())
    err = np.abs(sol.positions[0].numpy() - ref["r"].T).max()
    assert err <= 1e-8, f"{name}: positions differ from the collocation by {err:.2e}"
