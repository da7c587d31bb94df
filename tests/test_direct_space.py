"""The direct inverse in space (`rodnet.direct_space.direct_u0_space`) against the independent spatial reference
(`rodnet.reference.bvp_reference_spatial`, which shares no code with it): a design solved again reproduces its
target, a round rod's natural shape is the true one whatever the frame, and the plain-node version agrees with
the smooth one (docs/physics.md §8)."""

import numpy as np
import pytest
import torch
from scipy.integrate import cumulative_simpson
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

import rodnet.direct_space as direct_space
from rodnet.direct_space import direct_u0_space
from rodnet.reference import bvp_reference_spatial

S_EVAL = np.linspace(0.0, 1.0, 401)
FAST = {"n_eta": 6, "n_mesh": 101}
CLAMP = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix().T  # rows d1, d2, d3


def true_u0(s):
    s = np.asarray(s)
    return np.vstack([1.5 + np.sin(2.0 * s), -0.8 + 1.2 * s, 0.6 * np.cos(s)])


def smooth_target(sol):
    """The forward solution as the inverse's smooth target: s -> (r, r' = d3, r'' = omega x d3), (1, M, 3)."""
    def curve(s):
        d = sol(s.numpy())
        omega = d["u"][0] * d["d1"] + d["u"][1] * d["d2"] + d["u"][2] * d["d3"]
        return [torch.from_numpy(np.ascontiguousarray(v.T))[None]
                for v in (d["r"], d["d3"], np.cross(omega, d["d3"], axis=0))]
    return curve


def spline(inverse, k=0):
    """u0 of rod k as a numpy callable s -> (3, M) for the reference (a cubic spline through the nodes)."""
    fit = CubicSpline(inverse.s.numpy(), inverse.u0[k].numpy(), axis=0)
    return lambda s: fit(np.asarray(s)).T


SCENES = {
    "gravity alone": {"eta": 30.0},
    "gravity and a tip force": {"eta": 20.0, "tip": (0.1, 0.2, -0.15)},
    "b2 = 2, twist_ratio 0.5": {"eta": 30.0, "tip": (0.1, 0.2, -0.15), "b2": 2.0, "twist_ratio": 0.5},
}


@pytest.fixture(scope="module", params=list(SCENES))
def forward(request):
    scene = dict(SCENES[request.param], clamp_frame=CLAMP)
    return scene, bvp_reference_spatial(true_u0, **scene, **FAST)


def test_the_design_solved_again_reproduces_its_target(forward):
    scene, sol = forward
    eta, rest = scene["eta"], {k: v for k, v in scene.items() if k != "eta"}
    inverse = direct_u0_space(smooth_target(sol), eta, n_nodes=201, **rest)
    assert np.abs(inverse.frame[0, 0].numpy()[0] - CLAMP[0]).max() <= 1e-12  # the clamp's d1 starts the frame
    again = bvp_reference_spatial(spline(inverse), **dict(scene, clamp_frame=inverse.frame[0, 0].numpy()), **FAST)
    assert np.abs(again(S_EVAL)["r"] - sol(S_EVAL)["r"]).max() <= 1e-8
    # the rotation-minimising frame is the forward solve's frame (D1, D2, D3) turned about D3 by minus that
    # frame's twist integrated from the clamp (Simpson on the reference's u3); the transport is fourth order
    errors = []
    for n in (201, 401):
        fine = direct_u0_space(smooth_target(sol), eta, n_nodes=n, **rest)
        ref = sol(fine.s.numpy())
        d1 = fine.frame[0, :, 0].numpy().T
        angle = np.unwrap(np.arctan2((d1 * ref["d2"]).sum(0), (d1 * ref["d1"]).sum(0)))
        errors.append(np.abs(angle + cumulative_simpson(ref["u"][2], x=fine.s.numpy(), initial=0.0)).max())
    assert errors[0] <= 5e-8 and errors[1] <= errors[0] / 10.0, errors
    # and the statics: the reference's internal force and moment along the same curve
    ref = sol(inverse.s.numpy())
    assert np.abs(inverse.n[0].numpy().T - ref["n"]).max() <= 1e-12
    assert np.abs(inverse.m[0].numpy().T - ref["m"]).max() <= 1e-9


def test_a_round_rods_natural_shape_is_the_true_one():
    """b2 = 1: the inverse writes u0 on its own (untwisted) frame, not the true one, yet the natural shape it
    describes, integrated at eta = 0 from the clamp, is the true natural shape."""
    scene = {"tip": (0.2, -0.1, 0.3), "twist_ratio": 0.5, "clamp_frame": CLAMP}
    sol = bvp_reference_spatial(true_u0, 20.0, **scene, **FAST)
    inverse = direct_u0_space(smooth_target(sol), 20.0, n_nodes=201, **scene)
    natural = bvp_reference_spatial(spline(inverse), 0.0, clamp_frame=inverse.frame[0, 0].numpy(), n_mesh=201)
    truth = bvp_reference_spatial(true_u0, 0.0, clamp_frame=CLAMP, n_mesh=201)
    assert np.abs(natural(S_EVAL)["r"] - truth(S_EVAL)["r"]).max() <= 1e-8
    u0 = inverse.u0[0].numpy().T
    assert np.abs(u0[2] - true_u0(inverse.s.numpy())[2]).max() > 0.1  # a different gauge: the twist moved
    bend = np.hypot(*true_u0(inverse.s.numpy())[:2])
    assert np.abs(np.hypot(u0[0], u0[1]) - bend).max() <= 1e-8  # |(kappa1, kappa2)| is the frame's invariant


def test_node_positions_give_the_smooth_targets_design(forward):
    scene, sol = forward
    eta, rest = scene["eta"], {k: v for k, v in scene.items() if k != "eta"}
    smooth = direct_u0_space(smooth_target(sol), eta, n_nodes=201, **rest)
    nodes = torch.from_numpy(np.ascontiguousarray(sol(smooth.s.numpy())["r"].T))[None]
    plain = direct_u0_space(nodes, eta, **rest)
    assert float((plain.u0 - smooth.u0).abs().max()) <= 1e-6
    assert float((plain.frame - smooth.frame).abs().max()) <= 1e-8


def test_a_helix_of_nodes_has_its_curvature_and_no_twist():
    """Closed form, eta = 0: the helix r = (a cos t, a sin t, c t), t = s / sqrt(a^2 + c^2), has curvature
    a / (a^2 + c^2); its rotation-minimising frame has no twist, so u0 = (kappa1, kappa2, 0), |.| = kappa."""
    a, c = 0.3, 0.2
    s = torch.linspace(0.0, 1.0, 101, dtype=torch.float64)
    t = s / np.hypot(a, c)
    r = torch.stack([a * torch.cos(t), a * torch.sin(t), c * t], -1)[None]
    out = direct_u0_space(r, 0.0)
    assert float((out.u0[0, :, :2].norm(dim=-1) - a / (a * a + c * c)).abs().max()) <= 1e-8
    assert float(out.u0[0, :, 2].abs().max()) <= 1e-12


def test_a_batch_is_each_alone_and_turns_with_the_scene(forward, monkeypatch):
    scene, sol = forward
    eta, rest = scene["eta"], {k: v for k, v in scene.items() if k != "eta"}
    s = np.linspace(0.0, 1.0, 51)
    one = torch.from_numpy(np.ascontiguousarray(sol(s)["r"].T))
    batch = torch.stack([one, 0.9 * one, one.flip(-1)])
    monkeypatch.setattr(direct_space, "CHUNK", 2)  # a batch split over passes
    together = direct_u0_space(batch, eta, **rest)
    for k in range(3):
        alone = direct_u0_space(batch[k:k + 1], eta, **rest)
        assert float((together.u0[k] - alone.u0[0]).abs().max()) <= 1e-10  # round-off of r'' / h^2
    q = torch.from_numpy(Rotation.random(random_state=np.random.default_rng(3)).as_matrix())
    turned = direct_u0_space(one[None] @ q.T, eta, **dict(rest, gravity=q @ torch.tensor([0.0, -1.0, 0.0]),
                                                          tip=q @ torch.tensor(rest.get("tip", (0.0, 0.0, 0.0))),
                                                          clamp_frame=torch.from_numpy(CLAMP) @ q.T))
    plain = direct_u0_space(one[None], eta, **rest)
    assert float((turned.u0 - plain.u0).abs().max()) <= 1e-10
    assert float((turned.m - plain.m @ q.T).abs().max()) <= 1e-12


GOOD = torch.stack([torch.linspace(0, 1, 5), torch.zeros(5), torch.zeros(5)], -1)[None].double()
HOLED = GOOD.clone()
HOLED[0, 2, 1] = float("nan")


@pytest.mark.parametrize("target, kwargs, match", [
    (HOLED, {}, "finite"),
    (GOOD[:, :3], {}, "N >= 4"),
    (GOOD[..., :2], {}, r"\(B, N, 3\)"),
    (GOOD, {"b2": 0.0}, "b2"),
    (GOOD, {"b2": -1.0}, "b2"),
    (GOOD, {"twist_ratio": 0.0}, "twist_ratio"),
    (GOOD, {"eta": -1.0}, "eta"),
    (GOOD, {"clamp_frame": np.diag([1.0, 1.0, -1.0])}, "right-handed"),
    (GOOD, {"clamp_frame": 2.0 * np.eye(3)}, "orthonormal"),
    (GOOD, {"clamp_frame": np.eye(3)[:2]}, "clamp_frame"),
    (GOOD, {"gravity": (0.0, np.nan, 0.0)}, "gravity"),
    (lambda s: None, {}, "n_nodes"),
    (GOOD, {"order": 5}, "order"),
])
def test_bad_input_is_named(target, kwargs, match):
    kwargs = dict({"eta": 1.0}, **kwargs)
    with pytest.raises(ValueError, match=match):
        direct_u0_space(target, kwargs.pop("eta"), **kwargs)


def test_a_planar_target_gives_the_planar_kappa0_in_the_default_frame():
    """The paper's rod: a known kappa0 solved by the planar reference (6 states), its curve inverted in space with
    no clamp frame: d1 = ez throughout, and u0 = (kappa0, 0, 0) whatever b2 (docs/physics.md §8.1)."""
    from rodnet.reference import bvp_reference

    def kappa0(s):
        return 1.0 + 2.0 * np.cos(3.0 * np.asarray(s))

    eta, theta0, tip = 10.0, -0.4, (0.2, -0.3)
    ref = bvp_reference(kappa0, eta, theta0=theta0, tip=tip, tol=1e-10, n_eta=8, n_mesh=201)

    def curve(s):
        th, m, _, _, x, y = ref(s.numpy())
        k = eta * m + kappa0(s.numpy())
        zero = 0 * th
        cols = (np.stack([x, y, zero], -1), np.stack([np.cos(th), np.sin(th), zero], -1),
                np.stack([-k * np.sin(th), k * np.cos(th), zero], -1))
        return [torch.from_numpy(c)[None] for c in cols]

    out = direct_u0_space(curve, eta, n_nodes=201, b2=0.5, tip=(tip[0], tip[1], 0.0))
    assert float((out.frame[0, :, 0] - torch.tensor([0.0, 0.0, 1.0])).abs().max()) <= 1e-14
    want = torch.stack([torch.from_numpy(kappa0(out.s.numpy())), torch.zeros(201), torch.zeros(201)], -1)
    assert float((out.u0[0] - want).abs().max()) <= 1e-8


def test_node_positions_of_a_longer_planar_rod_off_the_origin_give_its_kappa0():
    """The plain-node version on the planar reference's positions (S = 1.7, clamp at (0.1, 0.2)): kappa0 to 1e-8."""
    from rodnet.reference import bvp_reference

    def kappa0(s):
        return 0.5 + np.sin(np.asarray(s))

    length, eta = 1.7, 2.0
    ref = bvp_reference(kappa0, eta, length=length, theta0=0.3, tol=1e-10, n_eta=8, n_mesh=201)
    s = np.linspace(0.0, length, 301)
    _, _, _, _, x, y = ref(s)
    pos = torch.from_numpy(np.stack([x + 0.1, y + 0.2, 0 * x], -1))[None]
    out = direct_u0_space(pos, eta, length=length)
    assert float((out.u0[0, :, 0] - torch.from_numpy(kappa0(s))).abs().max()) <= 1e-8
    assert float(out.u0[0, :, 1:].abs().max()) <= 1e-8


@pytest.mark.parametrize("forward", ["b2 = 2, twist_ratio 0.5"], indirect=True)
def test_node_positions_alone_solved_again_reproduce_the_target(forward):
    """The measured-data version end to end: positions at 201 nodes of the b2 = 2 scene, designed, solved again."""
    scene, sol = forward
    eta, rest = scene["eta"], {k: v for k, v in scene.items() if k != "eta"}
    nodes = torch.from_numpy(np.ascontiguousarray(sol(np.linspace(0.0, 1.0, 201))["r"].T))[None]
    inverse = direct_u0_space(nodes, eta, **rest)
    again = bvp_reference_spatial(spline(inverse), **dict(scene, clamp_frame=inverse.frame[0, 0].numpy()), **FAST)
    assert np.abs(again(S_EVAL)["r"] - sol(S_EVAL)["r"]).max() <= 1e-8
