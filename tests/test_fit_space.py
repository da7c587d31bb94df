"""The smooth fit in space (`rodnet.targets.curvefit_space`): noisy 3D points with chord-length positions, exact
data, a planar curve in space, the frame and Darboux conventions, and `from_points` with (n, 3) points."""

import numpy as np
import pytest

from rodnet.targets import Frame, Target, fit_curve_space, fit_target_space, from_points
from rodnet.targets.curvefit_space import _best_fit_space, frame_from_tangent


def space_curve(seed: int, n: int = 101, length: float = 1.0):
    """A smooth unit-speed curve from two random angle polynomials (azimuth phi, elevation psi of the tangent):
    stations s (n,), exact points (n, 3) from the clamp at the origin, and the tangent function."""
    rng = np.random.default_rng(seed)
    a, b = rng.normal(0.0, 1.5, 4), rng.normal(0.0, 1.0, 4)
    a[0], b[0] = rng.uniform(-1.0, 1.0), rng.uniform(-0.5, 0.5)

    def tangent(s):
        u = np.asarray(s) / length
        phi, psi = np.polynomial.polynomial.polyval(u, a), np.polynomial.polynomial.polyval(u, b)
        return np.stack((np.cos(psi) * np.cos(phi), np.cos(psi) * np.sin(phi), np.sin(psi)), -1)

    s = np.linspace(0.0, length, n)
    x, w = np.polynomial.legendre.leggauss(20)
    lo, hi = s[:-1], s[1:]
    nodes = 0.5 * (hi - lo)[:, None] * x + 0.5 * (hi + lo)[:, None]
    inc = (tangent(nodes) * (0.5 * (hi - lo)[:, None, None] * w[None, :, None])).sum(1)
    return s, np.concatenate((np.zeros((1, 3)), np.cumsum(inc, 0))), tangent


def distance_to(fit, points, m: int = 4001) -> np.ndarray:
    """Each point's distance to the fitted curve (nearest of m dense samples)."""
    dense = fit.positions(np.linspace(0.0, fit.length, m))
    return np.min(np.linalg.norm(points[:, None] - dense[None], axis=2), axis=1)


@pytest.mark.parametrize("seed,sigma", [(0, 0.001), (1, 0.003), (2, 0.002)])
def test_noisy_points_chord_length_everything_estimated(seed, sigma):
    s, clean, tangent = space_curve(seed)
    rng = np.random.default_rng(50 + seed)
    offset = np.array([0.3, -0.2, 0.5])
    pts = clean + offset + rng.normal(0.0, sigma, clean.shape)
    fit = fit_curve_space(pts)  # chord-length s, length, clamp, tangent and sigma unknown
    assert fit.placement == "project" and fit.length_estimated and fit.origin_estimated and fit.tangent_estimated
    assert abs(fit.length - 1.0) < 5.0 * sigma  # each end rests on one point's tangential noise (sd sqrt 2 sigma)
    assert np.linalg.norm(fit.origin - offset) < 4.0 * sigma
    # the clamp tangent: within sigma / (S / n) rad (measured 0.4-4 deg at sigma 0.001-0.003, mostly bias)
    assert np.arccos(min(1.0, float(fit.tangent @ tangent(0.0)))) < sigma * 100
    assert abs(fit.sigma / sigma - 1.0) < 0.15
    assert distance_to(fit, clean + offset).mean() < 0.6 * sigma  # the truth: well under sigma
    assert fit.stations.shape == (101,) and fit.n_obs == 2 * 100 + 3 + 1  # 2 normal a point; clamp 3, tip 1
    assert fit.stations[0] == 0.0 and fit.stations[-1] == pytest.approx(fit.length)
    assert np.diff(fit.stations).min() > -3.0 * sigma  # neighbours within the noise may swap their feet


def test_exact_points_reproduced():
    s, clean, tangent = space_curve(3)
    fit = fit_curve_space(clean, s=s, length=1.0)
    assert fit.placement == "fixed" and fit.n_obs == 3 * 101
    assert np.abs(fit.positions(s) - clean).max() < 1e-8
    assert np.linalg.norm(fit.origin) < 1e-9 and np.linalg.norm(fit.tangent - tangent(0.0)) < 1e-7
    assert np.abs(fit.derivatives(s)[1] - tangent(s)).max() < 1e-6
    clamped = fit_curve_space(clean, s=s, length=1.0, clamp=np.zeros(3), tangent=tangent(0.0))
    assert np.abs(clamped.positions(s) - clean).max() < 1e-8
    assert np.array_equal(clamped.origin, np.zeros(3)) and np.allclose(clamped.tangent, tangent(0.0), atol=1e-15)


def test_planar_curve_in_space():
    """Points in z = 0: kappa2 and tau vanish, kappa1 is the planar curvature theta', d1 = ez."""
    n = 101
    s = np.linspace(0.0, 1.0, n)
    theta = lambda u: -0.3 - 1.2 * u + 2.0 * u**2 - 1.5 * u**3  # noqa: E731
    x, w = np.polynomial.legendre.leggauss(20)
    nodes = 0.5 * (s[1:] - s[:-1])[:, None] * x + 0.5 * (s[1:] + s[:-1])[:, None]
    wt = 0.5 * (s[1:] - s[:-1])[:, None] * w
    xy = np.concatenate(([[0.0, 0.0]], np.cumsum(np.stack(((np.cos(theta(nodes)) * wt).sum(1),
                                                           (np.sin(theta(nodes)) * wt).sum(1)), 1), 0)))
    pts = np.column_stack((xy, np.zeros(n)))
    fit = fit_curve_space(pts, s=s, length=1.0)
    dar = fit.darboux(s)
    assert np.abs(dar[:, 0] - (-1.2 + 4.0 * s - 4.5 * s**2)).max() < 1e-6
    assert np.abs(dar[:, 1:]).max() < 1e-9
    assert np.allclose(fit.clamp_frame[0], [0.0, 0.0, 1.0], atol=1e-9)
    rng = np.random.default_rng(4)
    noisy = pts + np.column_stack((rng.normal(0.0, 0.002, (n, 2)), np.zeros(n)))
    fit = fit_curve_space(noisy)
    # out of the plane only round-off of the penalised solves (measured: kappa2 ~ 1e-5, z ~ 1e-8)
    assert np.abs(fit.darboux(s)[:, 1]).max() < 1e-4 and np.abs(fit.positions(s)[:, 2]).max() < 1e-6
    assert np.allclose(fit.frames(s)[:, 0], [0.0, 0.0, 1.0], atol=1e-5)  # d1 = ez all along, as in the plane
    # no noise out of the plane: of the two normal coordinates one is noise-free, so sigma comes out sigma / sqrt 2
    assert abs(fit.length - 1.0) < 0.01 and abs(fit.sigma / (0.002 / np.sqrt(2.0)) - 1.0) < 0.15


def test_frames_darboux_and_derivatives_consistent():
    s, clean, _ = space_curve(5)
    rng = np.random.default_rng(5)
    fit = fit_curve_space(clean + rng.normal(0.0, 0.002, clean.shape))
    t = np.linspace(0.05, 0.95, 37) * fit.length
    r, r1, r2 = fit.derivatives(t)
    h = 1e-4
    assert np.allclose(r, fit.positions(t), atol=1e-14)
    assert np.abs((fit.positions(t + h) - fit.positions(t - h)) / (2 * h) - r1).max() < 1e-6
    assert np.abs((fit.derivatives(t + h)[1] - fit.derivatives(t - h)[1]) / (2 * h) - r2).max() < 1e-5
    fr = fit.frames(t)
    assert np.abs(fr @ np.swapaxes(fr, 1, 2) - np.eye(3)).max() < 1e-12
    assert np.abs(np.linalg.det(fr) - 1.0).max() < 1e-12 and np.allclose(fr[:, 2], r1, atol=1e-13)
    assert np.allclose(fit.frames([0.0])[0], fit.clamp_frame, atol=1e-14)
    assert np.allclose(fit.clamp_frame, frame_from_tangent(fit.tangent), atol=1e-14)
    # the Darboux vector: R' = [omega]x R, u = R^T omega; with tau = 0, d3' = kappa2 d1 - kappa1 d2
    dar = fit.darboux(t)
    dfr = (fit.frames(t + h) - fit.frames(t - h)) / (2 * h)  # rows d1', d2', d3'
    assert np.abs(dar[:, 2]).max() == 0.0
    assert np.abs(np.einsum("mk,mk->m", dfr[:, 2], fr[:, 1]) + dar[:, 0]).max() < 1e-5
    assert np.abs(np.einsum("mk,mk->m", dfr[:, 2], fr[:, 0]) - dar[:, 1]).max() < 1e-5
    assert np.abs(np.einsum("mk,mk->m", dfr[:, 0], fr[:, 1])).max() < 1e-5  # no twist: d1'.d2 = tau = 0


def test_direct_inverse_reads_the_fit_in_the_same_convention():
    """With eta = 0 the direct inverse in space returns the curve's own Darboux vector, which must be the fit's."""
    direct = pytest.importorskip("rodnet.direct_space")
    s, clean, _ = space_curve(6)
    fit = fit_curve_space(clean + np.random.default_rng(6).normal(0.0, 0.001, clean.shape))
    inv = direct.direct_u0_space(lambda x: tuple(v[None] for v in fit.derivatives(x)), 0.0, fit.length,
                                 n_nodes=161, clamp_frame=fit.clamp_frame)
    nodes = np.linspace(0.0, fit.length, 161)  # the direct inverse's own error: O(h^4), 2e-8 at 161 nodes
    assert np.abs(inv.u0[0].numpy() - fit.darboux(nodes)).max() < 1e-7
    assert np.abs(inv.frame[0].numpy() - fit.frames(nodes)).max() < 1e-8


def test_frame_from_tangent_twins_the_scene():
    scene = pytest.importorskip("rodnet.scene")
    rng = np.random.default_rng(7)
    for t in [*rng.normal(size=(5, 3)), np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]),
              np.array([np.cos(0.4), np.sin(0.4), 0.0])]:
        assert np.allclose(frame_from_tangent(t), scene.frame_from_tangent(t).numpy(), atol=1e-15)
    with pytest.raises(ValueError, match="clamp tangent"):
        frame_from_tangent([0.0, 0.0, 0.0])


def curled_tip(seed: int, n: int = 101):
    """A curve whose tip curls (the azimuth's u^4 term turns it by 8-14 rad), a little out of its plane."""
    rng = np.random.default_rng(seed)
    b4, a1, c = rng.uniform(8.0, 14.0), rng.uniform(-1.0, 1.0), rng.normal(0.0, 0.5, 3)

    def tangent(s):
        phi, psi = -0.5 + a1 * s + b4 * s**4, c[0] * s + c[1] * s**2 + c[2] * s**4
        return np.stack((np.cos(psi) * np.cos(phi), np.cos(psi) * np.sin(phi), np.sin(psi)), -1)

    s = np.linspace(0.0, 1.0, n)
    x, w = np.polynomial.legendre.leggauss(20)
    nodes = 0.5 * (s[1:] - s[:-1])[:, None] * x + 0.5 * (s[1:] + s[:-1])[:, None]
    inc = (tangent(nodes) * (0.5 * (s[1:] - s[:-1])[:, None, None] * w[None, :, None])).sum(1)
    return np.concatenate((np.zeros((1, 3)), np.cumsum(inc, 0)))


@pytest.mark.parametrize("seed,fails,wins", [(6, "segments", "smooth"),
                                             pytest.param(7, "smooth", "segments", marks=pytest.mark.slow)])
def test_two_starts_and_a_looped_fit_loses(seed, fails, wins):
    """A curled tip at sigma = 0.003: from one start Gauss-Newton loops (seed 6: the segment directions give a
    curve 27 % too long) or stalls (seed 7: sigma 1.7x, 19 % too long); the other start's fit is kept."""
    clean = curled_tip(seed)
    pts = clean + np.random.default_rng(seed + 7).normal(0.0, 0.003, clean.shape)
    bad = fit_curve_space(pts, starts=(fails,), knots=50)
    assert bad.length > 1.15 and (bad.looped or bad.sigma > 1.5 * 0.003)
    fit = fit_curve_space(pts, knots=50)  # both starts
    assert fit.start == wins and not fit.looped
    assert abs(fit.length - 1.0) < 0.01 and abs(fit.sigma / 0.003 - 1.0) < 0.15
    assert distance_to(fit, clean).mean() < 0.6 * 0.003
    from dataclasses import replace

    looped = replace(fit, sigma=0.5 * fit.sigma, looped=True)  # better residuals, but it looped
    assert _best_fit_space([looped, fit]) is fit
    assert _best_fit_space([looped]) is looped  # all looped: the best of them still


def test_fit_target_space_clamps_at_the_origin_and_caches():
    s, clean, tangent = space_curve(9, n=51)
    pts = clean + np.random.default_rng(9).normal(0.0, 0.002, clean.shape)
    target = Target(points=pts)
    assert target.dim == 3 and not target.clamp_tangent_known and target.needs_placement
    fit = fit_target_space(target)
    assert np.array_equal(fit.origin, np.zeros(3)) and not fit.origin_estimated and fit.tangent_estimated
    assert fit_target_space(target) is fit
    known = Target(points=pts, clamp_tangent=tangent(0.0))
    assert np.allclose(fit_target_space(known).tangent, tangent(0.0), atol=1e-15)
    with pytest.raises(ValueError, match="in space"):
        fit_target_space(Target(points=pts[:, :2]))


def test_from_points_in_space():
    s, clean, tangent = space_curve(10, n=51)
    sigma, scale, offset = 0.002, 2.0, np.array([1.0, 2.0, -0.5])
    pts = (clean * 0.5 + offset / scale) + np.random.default_rng(10).normal(0.0, sigma / scale, clean.shape)
    target = from_points(pts, scale=scale)  # user = file * 2: a rod of unit length at offset
    frame = target.meta["frame"]
    assert isinstance(frame, Frame) and frame.dim == 3 and frame.clamp_source == "estimated"
    assert np.linalg.norm(np.asarray(frame.origin) - offset) < 4 * sigma
    assert abs(1.0 / frame.factor - 1.0) < 4 * sigma and target.length == pytest.approx(1.0)
    assert target.dim == 3 and not target.clamp_tangent_known and not target.length_known
    assert np.allclose(frame.to_user(target.points), pts * scale, atol=1e-12)
    fit = fit_target_space(target)  # the one from_points cached, in the design's frame
    assert fit.origin_estimated and np.array_equal(fit.origin, np.zeros(3))
    assert np.allclose(target.clamp_tangent, fit.tangent) and fit.length == pytest.approx(1.0)
    resid = np.linalg.norm(fit.positions(fit.stations) - target.points, axis=1)  # at the feet, in the design frame
    assert np.sqrt(np.mean(resid**2) / 2.0) == pytest.approx(fit.sigma, rel=0.2) and fit.sigma < 1.3 * sigma
    given = from_points(pts, scale=scale, clamp=offset / scale, tangent=tangent(0.0), units="physical")
    assert given.meta["frame"].origin == tuple(offset) and given.clamp_tangent_known
    assert np.allclose(given.clamp_tangent, tangent(0.0), atol=1e-15)
    with pytest.raises(ValueError, match="theta0"):
        from_points(pts, theta0=0.1)
    with pytest.raises(ValueError, match=r"\[x, y, z\]"):
        from_points(pts, clamp=[0.0, 0.0])
    with pytest.raises(ValueError, match="tangent"):
        from_points(pts[:, :2], tangent=[1.0, 0.0, 0.0])


def test_frame_origin_components():
    assert np.array_equal(Frame().to_user(np.ones((4, 3))), np.ones((4, 3)))
    assert np.array_equal(Frame(origin=(1.0, 2.0, 3.0), factor=0.5).to_internal([[1.0, 2.0, 3.0]]), [[0, 0, 0]])
    with pytest.raises(ValueError, match="components"):
        Frame(origin=(1.0, 2.0)).to_user(np.ones((4, 3)))


def test_bad_input():
    s, clean, _ = space_curve(11)
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        fit_curve_space(clean[:, :2])
    with pytest.raises(ValueError, match=r"n >= 8"):
        fit_curve_space(clean[:7])
    bad = clean.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_curve_space(bad)
    with pytest.raises(ValueError, match="repeats"):
        fit_curve_space(np.concatenate((clean[:3], clean[2:])))
    with pytest.raises(ValueError, match="clamp"):
        fit_curve_space(clean, clamp=[0.0, 0.0])
    with pytest.raises(ValueError, match="fixed"):
        fit_curve_space(clean, placement="fixed")
