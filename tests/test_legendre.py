"""The memoised Legendre matrices and the fast legder are numpy's, to the bit; a fit is the same with the memo
warm or cold (rodnet.targets.legendre says why the bits matter)."""

import numpy as np
import pytest
from numpy.polynomial import legendre as L

from rodnet.targets import legendre, make_target, measure
from rodnet.targets.curvefit import _fixed_grid, fit_curve


@pytest.mark.parametrize("degree,nu", [(0, 0), (5, 0), (33, 0), (33, 1), (34, 4), (3, 5)])
def test_legendre_matrix_is_numpys_construction_to_the_bit(degree, nu):
    x = np.random.default_rng(degree + nu).uniform(-1.0, 1.0, 57)
    if nu == 0:
        want = L.legvander(x, degree)
    elif nu > degree:
        want = np.zeros((x.size, degree + 1))
    else:
        want = L.legvander(x, degree - nu) @ L.legder(np.eye(degree + 1), nu, axis=0)
    got = legendre.legendre_matrix(x, degree, nu)
    assert np.array_equal(got, want) and got.strides == want.strides
    assert legendre.legendre_matrix(x.copy(), degree, nu) is got  # memoised on the points' values
    assert not got.flags.writeable  # shared: no caller may change it


def test_legendre_memo_stays_within_its_budget(monkeypatch):
    monkeypatch.setattr(legendre, "CACHE_BYTES", 100_000)
    monkeypatch.setattr(legendre, "_MATRICES", legendre.Store())
    for k in range(20):
        legendre.legendre_matrix(np.linspace(-1.0, 1.0, 500) * (1 - 1e-3 * k), 10)  # 44 kB each
    assert sum(a.nbytes for a in legendre._MATRICES.values()) <= 100_000 and len(legendre._MATRICES) == 2


@pytest.mark.parametrize("size", [1, 2, 3, 4, 12, 41])
def test_legder_is_numpys_to_the_bit(size):
    c = np.random.default_rng(size).standard_normal(size)
    for nu in range(7):
        want, got = L.legder(c, nu), legendre.legder(c, nu)
        assert got.shape == want.shape and np.array_equal(got, want)


@pytest.mark.parametrize("kind", ["fixed", "chord"])
def test_fit_is_the_same_with_the_memo_warm_or_cold(kind, monkeypatch):
    arc = "known" if kind == "fixed" else "chord"
    t = measure(make_target("random", seed=5, n_points=61), sigma=0.001, seed=5, arc_length=arc)

    def fit():
        return fit_curve(t.points, t.s, t.length if t.length_known else None, t.theta0,
                         t.sigma if kind == "fixed" else None, placement="fixed" if kind == "fixed" else "project")

    warm = [fit(), fit()]  # the second with every basis from the memo
    monkeypatch.setattr(legendre, "_MATRICES", legendre.Store())
    _fixed_grid.cache_clear()
    cold = fit()
    for f in warm:
        assert np.array_equal(f.coef, cold.coef) and np.array_equal(f.stations, cold.stations)
        assert (f.iterations, f.lam, f.edf, f.length) == (cold.iterations, cold.lam, cold.edf, cold.length)
