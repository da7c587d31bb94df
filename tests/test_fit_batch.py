"""The batched fixed-placement fit (`rodnet.targets.curvefit.fit_targets`) and the batched baselines, against
the same computations one target at a time.

Two standards. Against itself: a fit in a batch is the fit alone to the bit (every operation acts on one
problem's slice with the same shapes, `rodnet.targets.smoothing_batch`), which is what lets a design of many
targets equal each designed alone (docs/design.md §2). Against the per-target reference
(`rodnet.targets.fit_reference`, scipy, one target at a time, the same SVD of each smoothing problem): to
round-off, amplified only where a last-bit difference lands on the Gauss-Newton stop. Over 200 random targets
per variant (`python benchmarks/bench_fit_batch.py`) the largest differences were 2e-10 (relative rss),
7e-10 (theta) and 6e-8 (theta'), with the same number of steps on every noisy target; the tolerances below
are ten times those. No timings here (benchmarks/bench_many_targets.py measures them).
"""

from dataclasses import replace

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from rodnet.baselines import direct_kappa0, direct_kappa0_batch, theory_kappa0, theory_kappa0_batch
from rodnet.inverse.setup import prefit, prepare
from rodnet.targets import fit_theta_tangent, make_target, measure
from rodnet.targets.curvefit import _gauss_newton_batch, fit_target, fit_targets
from rodnet.targets.fit import fit_theta_tangents
from rodnet.targets.fit_reference import fit_fixed_reference

VARIANTS = ("sigma known", "sigma unknown", "theta0 unknown", "clean")


def _targets(variant: str, seeds) -> list:
    out = []
    for k in seeds:
        t = measure(make_target("random", seed=1000 + k), sigma=0.0 if variant == "clean" else 0.001, seed=k,
                    known_sigma=variant != "sigma unknown")
        out.append(replace(t, theta0_known=False) if variant == "theta0 unknown" else t)
    return out


def _mixed(seeds=range(4)) -> list:
    """One call's targets: every variant, sigma known and unknown and clean sharing a group, and one target on
    a rod of another length (a group of one, B = 1)."""
    alone = measure(make_target("random", seed=7, length=1.3), sigma=0.002, seed=7)
    return [t for v in VARIANTS for t in _targets(v, seeds)] + [alone]


def test_a_fit_in_a_batch_is_the_fit_alone_to_the_bit():
    batched = fit_targets(_mixed())
    alone = [fit_target(t) for t in _mixed()]
    assert len({f.iterations for f in batched}) > 1  # the batch's fits stop at different steps
    for b, a in zip(batched, alone):
        np.testing.assert_array_equal(b.coef, a.coef)
        assert (b.rss, b.lam, b.edf, b.iterations) == (a.rss, a.lam, a.edf, a.iterations)


@pytest.mark.parametrize("variant", VARIANTS)
def test_batched_fits_match_the_per_target_reference(variant):
    s = np.linspace(0.0, 1.0, 2001)
    batched = fit_targets(_targets(variant, range(8)))
    for b, t in zip(batched, _targets(variant, range(8))):
        r = fit_fixed_reference(t)
        assert np.abs(b.theta(s) - r.theta(s)).max() <= 1e-8
        assert np.abs(b.theta(s, 1) - r.theta(s, 1)).max() <= 1e-6
        if variant != "clean":  # clean points: rss is round-off, and so is where the iteration stops
            assert abs(b.rss - r.rss) <= 1e-8 * r.rss
            assert b.iterations == r.iterations


def test_clean_points_fit_to_round_off_in_a_batch():
    targets = _targets("clean", range(6))
    s = np.linspace(0.0, 1.0, 2001)
    for t, fit in zip(targets, fit_targets(targets)):
        c = t.meta["coefficients"]
        assert np.abs(fit.theta(s) - P.polyval(s, c)).max() <= 1e-10
        assert np.abs(fit.theta(s, 1) - P.polyval(s, P.polyder(c))).max() <= 1e-8


def test_a_problem_that_has_stopped_is_never_computed_on_again():
    # r_b(x) = exp(x) - y_b, unpenalised: problem 0 starts at its solution and stops at once, problem 1 does not
    x0 = np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]])
    y = np.exp(np.array([[0.1, -0.2, 0.3], [1.0, -1.5, 0.5]]))
    seen = []

    def linearise(x, rows):
        seen.append(rows.tolist())
        return np.exp(x) - y[rows], np.exp(x)[:, :, None] * np.eye(3)

    x, _, _, lam, _, its = _gauss_newton_batch(linearise, x0, np.zeros((0, 3)), np.full(2, np.nan),
                                               np.ones(2, dtype=int), 40, 1e-12)
    np.testing.assert_array_equal(x[0], x0[0])
    np.testing.assert_allclose(x[1], np.log(y[1]), atol=1e-10)
    assert its[0] == 1 < its[1] and not lam.any()
    assert all(0 not in rows for rows in seen[1:])


def test_batched_baselines_match_each_alone():
    targets = _targets("sigma known", range(6))
    fits = fit_targets(targets)
    etas = [5.0, 10.0, 15.0, 10.0, 2.0, 10.0]
    for f, e, k in zip(fits, etas, direct_kappa0_batch(fits, etas, 201)):
        np.testing.assert_allclose(k.numpy(), direct_kappa0(f, e, 201).numpy(), rtol=0, atol=1e-11)
    tangent = fit_theta_tangents(np.stack([t.points for t in targets]), targets[0].s, 1.0, 11,
                                 np.array([t.theta0 for t in targets]))
    for t, f in zip(targets, tangent):
        np.testing.assert_allclose(f.coef, fit_theta_tangent(t.points, t.s, 1.0, 11, t.theta0).coef, atol=1e-11)
    batch = theory_kappa0_batch(tangent, etas, 201)
    for f, e, k in zip(tangent, etas, batch):
        alone = theory_kappa0(f, e, 201).numpy()
        np.testing.assert_allclose(k.numpy(), alone, rtol=0, atol=1e-9 * np.abs(alone).max())


def test_prepare_finds_the_batched_set_up_and_computes_the_same():
    def run(batched):
        targets = _targets("sigma known", range(4)) + _targets("theta0 unknown", range(2))
        cache: dict = {}
        if batched:
            prefit(targets, [10.0] * 6, "direct", True, "target", 11, 201, cache)
        return [prepare(t, 10.0, "direct", "auto", None, True, 11, 201, 1.0, "target", lambda m: None,
                        cache=cache) for t in targets]

    for b, a in zip(run(True), run(False)):
        assert b.base.keys() == a.base.keys()
        for kind in a.base:
            np.testing.assert_allclose(b.base[kind].numpy(), a.base[kind].numpy(), rtol=0,
                                       atol=1e-9 * float(a.base[kind].abs().max()))
        np.testing.assert_allclose(b.guess, a.guess, rtol=0, atol=1e-12)
        assert b.target.theta0 == a.target.theta0
