"""The spatial stability verdict (rodnet/stability_space.py) against closed forms and finite differences.

Independent answers used here: Greenhill's self-weight column (first zero of J_{-1/3}) at eta / b2 for the
out-of-plane mode; Prandtl's lateral-torsional buckling of a cantilever under its own weight, (q L^3)_cr =
12.854 sqrt(B2 C) for a stiff plane of loading (Timoshenko & Gere, Theory of Elastic Stability, §6.3; the constant
is the first eigenvalue of C phi'' + q^2 (L - x)^4 / (4 B2) phi = 0, solved here by scipy); and finite differences
of a discrete rod energy (rotation vectors by scipy's Rotation, positions and moments by scipy quadrature) at an
equilibrium built by the direct statics inverse.
"""

import math

import numpy as np
import pytest
import torch
from scipy.integrate import cumulative_trapezoid, solve_ivp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation
from scipy.special import jv

import rodnet
from rodnet import Scene, blockband, stability
from rodnet.loading_space import _natural_frames, _Path, _turn, planar_loading_space, spatial_loading
from rodnet.reference import bvp_reference_spatial
from rodnet.stability import _operator, reached_by_loading
from rodnet.stability_space import operator, out_of_plane, planar_frame, space_loads, stability_space

UP = math.pi / 2


def greenhill() -> float:
    return (1.5 * brentq(lambda x: jv(-1.0 / 3.0, x), 1.0, 2.5)) ** 2


def prandtl() -> float:
    """q L^3 / sqrt(B2 C) at which a cantilever under a uniform load buckles sideways (a stiff loading plane)."""

    def end(q):
        sol = solve_ivp(lambda x, y: [y[1], -q * q * (1 - x) ** 4 / 4 * y[0]], [0, 1], [0.0, 1.0], rtol=1e-12,
                        atol=1e-14)
        return sol.y[1, -1]

    return brentq(end, 5.0, 20.0)


def column(eta, b2, n=101, twist_ratio=2 / 3, spatial=False):
    """The lowest eigenvalue of a straight column standing up against gravity, out of the plane (or all modes)."""
    scene = Scene(eta=eta, theta0=UP)
    if spatial:
        return stability_space(planar_frame(np.full((1, n), UP)), scene, b2=b2, twist_ratio=twist_ratio)
    return out_of_plane(torch.full((n,), UP), scene, b2=b2, twist_ratio=twist_ratio)


@pytest.mark.parametrize("b2", [0.5, 1.0, 2.0])
def test_column_buckles_at_greenhill_times_min_one_b2(b2):
    # all modes: the first crossing is at eta S^3 = 7.837 min(1, b2); tolerance 1e-5 relative (the issue asks 0.01)
    crit = brentq(lambda e: float(column(e, b2, spatial=True).min_eigenvalue[0]), 1.0, 30.0, xtol=1e-12)
    assert abs(crit / (greenhill() * min(1.0, b2)) - 1) < 1e-5
    # out of the plane alone: at 7.837 b2, in the metric weighted by b2 the eigenvalue at eta is the in-plane one
    # at eta / b2
    crit = brentq(lambda e: float(column(e, b2).min_eigenvalue[0]), 1.0, 30.0, xtol=1e-12)
    assert abs(crit / (greenhill() * b2) - 1) < 1e-5


def test_soft_ribbon_column_falls_out_of_the_plane_the_planar_check_cannot_see():
    # b2 = 0.5 at eta S^3 = 6: in-plane stable (6 < 7.837), out of the plane unstable (6 > 3.919)
    n = 101
    scene = Scene(eta=6.0, theta0=UP)
    planar = stability(torch.zeros(n), scene, torch.full((n,), UP))
    assert bool(planar.stable[0]) and planar.min_eigenvalue[0] > 0.1
    space = column(6.0, 0.5, spatial=True)
    assert not bool(space.stable[0]) and space.min_eigenvalue[0] < -0.1 and space.family == ["bend-d2"]
    assert int(space.morse_index[0]) == 1
    side = column(6.0, 0.5)
    assert not bool(side.stable[0]) and side.family == ["bend-d2"]
    verdict = rodnet.verify_design(torch.zeros(n), scene, _designed(torch.full((n,), UP), torch.zeros(n)), b2=0.5)
    assert verdict["stable"] is False and verdict["stable_in_plane"] is True
    assert verdict["min_eigenvalue"] == pytest.approx(float(planar.min_eigenvalue[0]), rel=1e-12)
    assert verdict["min_eigenvalue_space"] < 0 and verdict["lowest_mode"] == "out-of-plane"
    assert "out of its plane" in verdict["warning"]
    # the independent loading path in space: in the plane it stands, in space it falls over sideways
    assert verdict["loading_distance"] < 1e-6 and verdict["reached_by_loading"] is False
    assert verdict["out_of_plane_distance"] > 0.3


def test_unloaded_rod_has_pi_squared_over_four_in_every_family():
    for b2, c in ((0.5, 0.4), (2.0, 1.5)):
        value = float(column(0.0, b2, twist_ratio=c, spatial=True).min_eigenvalue[0])
        assert abs(value - math.pi**2 / 4) < 1e-6


def test_lateral_torsional_buckling_of_a_cantilever_under_its_own_weight():
    # a straight horizontal cantilever, b2 = c = eps: sideways buckling at eta S^3 = 12.854 eps (1 + O(eps)) as
    # the loading plane becomes stiff; the linear extrapolation from eps = 0.01 and 0.003 to 1e-3 relative
    def crit(eps):
        def lam(eta):
            scene = Scene(eta=eta)
            sol = rodnet.solve(torch.zeros(101), scene)
            return float(out_of_plane(sol.theta, scene, b2=eps, twist_ratio=eps).min_eigenvalue[0])

        return brentq(lam, 10.0 * eps, 16.0 * eps, xtol=1e-10) / eps

    a, b = crit(0.01), crit(0.003)
    extrapolated = b - 0.003 * (a - b) / 0.007
    assert abs(extrapolated / prandtl() - 1) < 1e-3
    assert abs(prandtl() - 12.854) < 1e-3


@pytest.mark.parametrize("b2, c", [(1.0, 2 / 3), (0.5, 2 / 3), (1.0, 0.4), (2.0, 1.0)])
def test_hanging_rods_are_stable(b2, c):
    # several hanging shapes, all stable in space: straight down, horizontal cantilevers, a curved planar design
    # that hangs below its clamp, and two non-planar equilibria under gravity and a tip force
    n = 101
    cases = [(Scene(eta=20.0, theta0=-UP), torch.zeros(n)), (Scene(eta=10.0), torch.zeros(n)),
             (Scene(eta=30.0), -2.0 * torch.ones(n)), (Scene(eta=10.0, theta0=-1.0), 1.0 + torch.linspace(0, 1, n))]
    for scene, kappa in cases:
        sol = rodnet.solve(kappa, scene, n_nodes=n)
        report = out_of_plane(sol.theta, scene, b2=b2, twist_ratio=c)
        assert bool(report.stable[0]) and report.min_eigenvalue[0] > 0.5
        full = stability_space(planar_frame(sol.theta.numpy()), scene, b2=b2, twist_ratio=c)
        assert bool(full.stable[0])
    for eta in (2.0, 8.0):
        frame, u0, scene = spatial_equilibrium(eta, 201, b2, c)
        report = stability_space(frame, scene, u0=u0, b2=b2, twist_ratio=c)
        assert bool(report.stable[0]) and report.min_eigenvalue[0] > 0.5
        assert report.equilibrium_residual[0] < 1e-3  # an equilibrium: O(h^2), measured 2e-5


def test_planar_design_splits_into_the_planar_operator_and_the_out_of_plane_one():
    # the full 3 x 3 operator of a planar equilibrium: its body d1 part is the planar code's operator entry for
    # entry, nothing couples it to (d2, d3), and its lowest eigenvalue is the lower of the two families'
    n = 101
    scene = Scene(eta=15.0, theta0=0.3)
    sol = rodnet.solve(4.0 - 6.0 * torch.linspace(0, 1, n), scene, n_nodes=n)
    theta = sol.theta.numpy()
    diag, up, _ = operator(planar_frame(theta), space_loads(scene, 1, 0.5, 0.4))
    assert np.abs(diag[..., 0, 1:]).max() < 1e-12 and np.abs(up[..., 0, 1:]).max() < 1e-12
    assert np.abs(up[..., 1:, 0]).max() < 1e-12
    h = 1.0 / (n - 1)
    s = np.linspace(0.0, 1.0, n)
    pd, po, _ = _operator((1.0 - s) * -np.sin(theta), np.array([15.0]), h)  # W_tt of gravity alone
    np.testing.assert_allclose(diag[0, :, 0, 0], pd[0], rtol=1e-12)
    np.testing.assert_allclose(up[0, :, 0, 0], po, rtol=1e-12)
    planar = float(stability(sol.kappa0, scene, sol.theta).min_eigenvalue[0])
    side = float(out_of_plane(sol.theta, scene, b2=0.5, twist_ratio=0.4).min_eigenvalue[0])
    full = stability_space(planar_frame(theta), scene, b2=0.5, twist_ratio=0.4)
    assert float(full.min_eigenvalue[0]) == pytest.approx(min(planar, side), rel=1e-8)


# -- an equilibrium in space, built with the direct statics inverse by plain scipy quadrature ----------------------
def spatial_equilibrium(eta: float, n: int, b2: float = 1.0, c: float = 2 / 3, tip=(0.1, -0.2, 0.0)):
    """A non-planar equilibrium: the frame (1, n, 3, 3) of u(s) = (2 + s, 1.5 - 2 s, 0.8 cos 3s) from a tilted
    clamp, its natural shape u0 (1, n, 3) = u - eta K^-1 D m with m by the statics of gravity and a dead tip
    force, and the Scene. Frames by exact rotation steps (scipy), moments by cumulative trapezoid on the grid."""
    s = np.linspace(0.0, 1.0, n)
    h = s[1] - s[0]
    u = lambda t: np.stack((2 + t, 1.5 - 2 * t, 0.8 * np.cos(3 * t)), -1)  # noqa: E731
    rot = [Rotation.from_rotvec([0.3, -0.2, 0.5])]
    for i in range(n - 1):  # R_{i+1} = R_i exp(h [u(midpoint)]): second order
        rot.append(rot[-1] * Rotation.from_rotvec(h * u(s[i] + h / 2)))
    mats = np.stack([r.as_matrix() for r in rot])  # columns d1, d2, d3
    frame = mats.transpose(0, 2, 1)
    r = cumulative_trapezoid(frame[:, 2], s, axis=0, initial=0.0)
    g = np.array([0.0, -1.0, 0.0])
    tipv = np.array(tip)
    tail = lambda v: cumulative_trapezoid(v[::-1], -s[::-1], axis=0, initial=0.0)[::-1]  # noqa: E731
    m = np.cross(r[-1] - r, tipv) + np.cross(tail(r) - (1 - s)[:, None] * r, g)
    k = np.array([1.0, b2, c])
    u0 = u(s) - eta * np.einsum("nij,nj->ni", frame, m) / k
    return frame[None], u0[None], Scene(eta=eta, theta0=0.0, tip_force=(tip[0], tip[1]))


def test_quadratic_form_matches_finite_differences_of_the_discrete_energy():
    # eta d2E along psi, from the operator, against the central second difference of a discrete rod energy
    # along exp(e [psi]) R at an equilibrium (which has no tip force along z here: the planar Scene has two
    # components); tolerance 2e-4 relative (discretisation O(h^2) and the difference's O(e^2))
    n, eta, b2, c = 401, 6.0, 0.7, 0.5
    frame, u0, scene = spatial_equilibrium(eta, n, b2, c, tip=(0.1, -0.2, 0.0))
    s = np.linspace(0.0, 1.0, n)
    h = s[1] - s[0]
    k = np.array([1.0, b2, c])
    q = np.array([0.0, -1.0, 0.0])
    f = np.array([0.1, -0.2, 0.0]) + (1 - s)[:, None] * q
    w = np.full(n, h)
    w[0] = w[-1] = h / 2
    u0e = 0.5 * (u0[0, 1:] + u0[0, :-1])

    def energy(rows):  # eta E_h for frames (n, 3, 3), rows d1, d2, d3
        rel = np.einsum("nij,nkj->nik", rows[:-1], rows[1:])  # D_i D_{i+1}^T = exp(h [u_e])
        ue = Rotation.from_matrix(rel).as_rotvec() / h
        return 0.5 * h * np.einsum("ni,i,ni->", ue - u0e, k, ue - u0e) - eta * np.einsum("n,ni,ni->", w, f, rows[:, 2])

    psi = np.stack((np.sin(2 * s) * s, s**2, 0.5 * s - 0.3 * s**3), -1)
    eps = 1e-4

    def moved(e):
        return np.einsum("nab,nkb->nka", Rotation.from_rotvec(e * psi).as_matrix(), frame[0])

    fd = (energy(moved(eps)) - 2 * energy(moved(0.0)) + energy(moved(-eps))) / eps**2
    diag, up, mass = operator(frame, space_loads(scene, 1, b2, c))
    phi = np.einsum("nij,nj->ni", frame[0], psi)[None, 1:]  # body components at the nodes 1..n-1
    x = np.sqrt(mass) * phi
    form = float(np.einsum("bmi,bmi->", x, blockband.apply(diag, up, x)))
    assert abs(form / fd - 1) < 2e-4


def _designed(theta, kappa):
    class Designed:  # an equilibrium as the design engine holds it
        pass

    sol = Designed()
    sol.theta, sol.kappa0, sol.converged, sol.residual = theta[None], kappa[None], torch.tensor([True]), [0.0]
    return sol


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: out_of_plane(torch.zeros(11), Scene(), b2=0.0), "b2"),
        (lambda: out_of_plane(torch.zeros(11), Scene(), twist_ratio=-1.0), "twist_ratio"),
        (lambda: stability_space(np.ones((11, 3, 3)), Scene()), "orthonormal"),
        (lambda: stability_space(np.zeros((11, 3)), Scene()), "frame"),
        (lambda: out_of_plane(torch.zeros(11), Scene(tip_follower_force=0.1)), "follower"),
    ],
)
def test_bad_input_names_the_problem(call, word):
    with pytest.raises(ValueError, match=word):
        call()


def _random_blocks(rng, b, m, k, shifts):
    """B random symmetric block-tridiagonal matrices (as blocks and dense), each shifted down by shifts[r]."""
    dense = np.zeros((b, m * k, m * k))
    for r in range(b):
        a = rng.normal(size=(m * k, m * k))
        x = a @ a.T
        for i in range(m):
            for j in range(m):
                if abs(i - j) > 1:
                    x[i * k : (i + 1) * k, j * k : (j + 1) * k] = 0.0
        dense[r] = x - shifts[r] * np.eye(m * k)
    d = np.stack([[dense[r, i * k : (i + 1) * k, i * k : (i + 1) * k] for i in range(m)] for r in range(b)])
    u = np.stack([[dense[r, i * k : (i + 1) * k, (i + 1) * k : (i + 2) * k] for i in range(m - 1)] for r in range(b)])
    return dense, d, u


@pytest.mark.parametrize("k", [2, 3])
def test_block_band_algebra_against_dense(k):
    # five rods in one call, the second and the fourth indefinite: the others solved as alone (1e-10 relative), the
    # factorisation resumes after each indefinite one; lowest eigenpairs and Sturm counts against numpy's dense eigh
    rng = np.random.default_rng(4)
    b, m = 5, 9
    dense, d, u = _random_blocks(rng, b, m, k, [0.0, 40.0, 0.0, 8.0, 0.0])
    v = rng.normal(size=(b, m, k))
    np.testing.assert_allclose(blockband.apply(d, u, v).reshape(b, -1), np.einsum("bij,bj->bi", dense,
                               v.reshape(b, -1)), atol=1e-12)
    x, pd = blockband.solve(d, u, v)
    eig = np.linalg.eigvalsh(dense)
    assert pd.tolist() == (eig.min(axis=1) > 0).tolist() == [True, False, True, False, True]
    for r in (0, 2, 4):
        np.testing.assert_allclose(x[r].reshape(-1), np.linalg.solve(dense[r], v[r].reshape(-1)), rtol=1e-10)
    values, vectors = blockband.lowest(d, u)
    np.testing.assert_allclose(values, eig[:, 0], rtol=1e-10, atol=1e-10)
    for r in range(b):
        ref = np.linalg.eigh(dense[r])[1][:, 0]
        assert abs(abs(ref @ vectors[r].reshape(-1)) - 1) < 1e-8
    assert blockband.count_below(d, u, np.zeros(b)).tolist() == (eig < 0).sum(axis=1).tolist()


# -- the loading path in space (rodnet/loading_space.py) ---------------------------------------------------------
def test_discrete_energy_derivatives_match_finite_differences():
    # the loading path's exact gradient and Hessian of eta E_h at a random frame, against central differences of
    # eta E_h itself along exp([psi]) (5e-9 and 1e-4 absolute: the differences' rounding at eps = 1e-5)
    rng = np.random.default_rng(0)
    n = 8
    h = 1 / (n - 1)
    frame = _natural_frames(np.eye(3)[None], rng.normal(size=(1, n - 1, 3)), h)
    path = _Path(rng.normal(size=(1, n - 1, 3)), np.array([[1.0, 0.5, 0.7]]), rng.normal(size=(n, 3)), h)
    eta, rows = np.array([3.0]), np.array([0])
    grad, diag, up = path.derivatives(frame, eta, rows)
    m = 3 * (n - 1)

    def energy(x):
        return path.energy(_turn(frame, x.reshape(1, n - 1, 3)), eta, rows)[0]

    eps, eye = 1e-5, np.eye(m)
    fd = np.array([(energy(eps * e) - energy(-eps * e)) / (2 * eps) for e in eye])
    np.testing.assert_allclose(grad.reshape(-1), fd, atol=5e-9)
    hess = np.array([[(energy(eps * (a + b)) - energy(eps * (a - b)) - energy(eps * (b - a)) + energy(-eps * (a + b)))
                      / (4 * eps**2) for b in eye] for a in eye])
    dense = np.zeros((m, m))
    for i in range(n - 1):
        dense[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = diag[0, i]
        if i < n - 2:
            dense[3 * i : 3 * i + 3, 3 * i + 3 : 3 * i + 6] = up[0, i]
            dense[3 * i + 3 : 3 * i + 6, 3 * i : 3 * i + 3] = up[0, i].T
    np.testing.assert_allclose(dense, hess, atol=1e-4)


def test_loading_the_column_leaves_the_plane_past_7_837_b2():
    # the independent path with 1e-3 of out-of-plane imperfection: below the out-of-plane load it stands (the
    # imperfection amplified, < 1e-2), above it it falls over sideways; b2 = 0.5 buckles at 3.92, b2 = 1 at 7.84
    n = 51
    scene = Scene(eta=torch.tensor([3.0, 5.0, 7.0, 8.7]), theta0=UP)
    b2 = torch.tensor([0.5, 0.5, 1.0, 1.0])
    report = planar_loading_space(torch.zeros(4, n), scene, torch.full((4, n), UP), b2=b2, n_nodes=201)
    assert report.reached.tolist() == [True, False, True, False]
    assert (report.out_of_plane[[0, 2]] < 1e-2).all() and (report.out_of_plane[[1, 3]] > 0.3).all()


def test_loading_in_space_agrees_with_the_planar_path_and_with_the_second_variation():
    # a planar design hung as four sections: where the out-of-plane family is stable (second variation) the rod
    # loaded in space reaches its target; where it is not, it falls out of its plane (as Fact 8's letter U). Without
    # imperfection, in space it ends where the planar path ends (1e-4: two discretisations, O(h^2))
    n = 101
    scene = Scene(eta=15.0, theta0=0.3)
    sol = rodnet.solve(4.0 - 6.0 * torch.linspace(0, 1, n), scene, n_nodes=n)
    sections = torch.tensor([[1.0, 2 / 3], [0.5, 2 / 3], [1.0, 0.4], [2.0, 1.0]])
    kappa, theta = sol.kappa0.expand(4, n), sol.theta.expand(4, n)
    side = out_of_plane(theta, scene, b2=sections[:, 0], twist_ratio=sections[:, 1])
    loaded = planar_loading_space(kappa, scene, theta, b2=sections[:, 0], twist_ratio=sections[:, 1], n_nodes=201)
    assert side.stable.tolist() == loaded.reached.tolist() == [True, False, False, True]
    assert (loaded.out_of_plane[[1, 2]] > 0.3).all()
    flat = planar_loading_space(sol.kappa0[0], scene, sol.theta[0], imperfection=0.0)
    planar = reached_by_loading(sol.kappa0, scene, sol.theta)
    xy = np.stack(_positions_planar(planar.theta[0].numpy(), float(planar.s[1])), -1)
    assert np.abs(flat.positions[0, :, :2].numpy() - xy).max() < 1e-4 and flat.out_of_plane[0] < 1e-12


def _positions_planar(theta, h):
    x = np.concatenate(([0.0], np.cumsum(0.5 * h * (np.cos(theta[1:]) + np.cos(theta[:-1])))))
    y = np.concatenate(([0.0], np.cumsum(0.5 * h * (np.sin(theta[1:]) + np.sin(theta[:-1])))))
    return x, y


def test_a_spatial_design_is_reached_by_loading():
    # the direct-inverse equilibrium in space with a tip force: stable, and loading from eta = 0 ends on it (7e-5
    # without imperfection: the target's N = 101 grid against the path's 401; 1.2e-4 with it)
    frame, u0, scene = spatial_equilibrium(8.0, 101, 0.7, 0.5)
    report = spatial_loading(u0, frame, scene, b2=0.7, twist_ratio=0.5)
    assert bool(report.reached[0]) and report.distance[0] < 1e-3
    assert bool(stability_space(frame, scene, u0=u0, b2=0.7, twist_ratio=0.5).stable[0])


def test_a_spatial_design_is_verified_in_the_same_fields_as_a_planar_one():
    # the column at eta S^3 = 6 as a b2 = 0.5 ribbon, solved by the spatial model (forced) and by the planar one:
    # the same keys, and the same verdict in space (the eigenvalue to 1e-9: one operator, two frames' rounding);
    # a non-planar rod hanging under gravity and a tip force is stable and reached
    n = 101
    scene = Scene(eta=6.0, theta0=UP, b2=0.5)
    spatial = rodnet.solve(torch.zeros(1, n, 3), scene, options=rodnet.SolverOptions(model="spatial"))
    planar = rodnet.solve(torch.zeros(1, n), scene)
    assert spatial.model == "spatial" and planar.model == "planar"
    vs, vp = rodnet.verify_design(None, scene, spatial), rodnet.verify_design(None, scene, planar)
    assert vs.keys() == vp.keys()
    assert vs["stable"] is vp["stable"] is False and vs["reached_by_loading"] is vp["reached_by_loading"] is False
    assert vs["min_eigenvalue"] == pytest.approx(vp["min_eigenvalue_space"], abs=1e-9)
    assert vs["lowest_mode"] == "bend-d2" and vp["lowest_mode"] == "out-of-plane" and vp["stable_in_plane"] is True
    s = torch.linspace(0.0, 1.0, n)
    u0 = torch.stack((1.0 + s, 2.0 * torch.sin(3 * s), 0.5 - s), -1)[None]
    hanging = Scene(eta=8.0, tip_force=(0.1, 0.2, -0.3), b2=0.7, twist_ratio=0.5)
    sol = rodnet.solve(u0, hanging)
    verdict = rodnet.verify_design(None, hanging, sol)
    assert sol.model == "spatial" and verdict["stable"] is True and verdict["reached_by_loading"] is True
    assert verdict["warning"] is None and verdict["loading_distance"] < 1e-3


def test_the_collocation_reference_passes_the_bifurcation_where_the_verdict_flips():
    # the independent 13-state collocation solve (rodnet.reference) of the b2 = 0.5 column with 1e-3 of
    # out-of-plane rest curvature: its sideways tip response changes sign across the out-of-plane buckling load
    # (notes, Fact 8: between 3.7 and 4.2), and the second variation's critical load, 3.919, lies in 3.85-4.0
    frame = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # upward: d1 = ez, d2 = ex, d3 = ey
    tip = []
    for eta in (3.85, 4.0):
        sol = bvp_reference_spatial(lambda s: np.stack((0 * s, 1e-3 + 0 * s, 0 * s)), eta, b2=0.5,
                                    clamp_frame=frame, n_eta=8, n_mesh=101, tol=1e-8)
        tip.append(float(sol(np.array([1.0]))["r"][2, 0]))
    assert tip[0] > 0.01 and tip[1] < -0.01
    crit = brentq(lambda e: float(column(e, 0.5, spatial=True).min_eigenvalue[0]), 3.85, 4.0, xtol=1e-10)
    assert 3.85 < crit < 4.0
