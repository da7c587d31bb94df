"""The hard-case catalogue, and its table: python benchmarks/hard_cases.py [--fast] [--only NAME ...]

The question: Do the forward solve, the gradient, the verdict and the design hold on the hardest cases we know?
The answer's page: docs/results/hard_cases.md;
its tables are what this script prints (rerun it, paste them there).

The catalogue (issue 7) lives here, so the script needs nothing from tests/; tests/test_hard_cases.py asserts
the same cases. Each forward case is a natural curvature kappa0(s) = sum_k c_k P_k(2s/S - 1) (a few Legendre
coefficients, the smooth parametrisation the gradient is taken in), a softness eta (S = 1, so eta = eta S^3), a
grid and a set of query points. `run_case` checks finite results and converged flags, the shooting residual
against the case's `residual_tol`, the adjoint gradient of L(c) = mean_i |Gamma(s_i; c) - P_i|^2 against central
differences of L in c (eps = 1e-6, float64; max-abs error relative to the largest component, within `grad_tol`),
the verdict of `rodnet.verify_design` (the solved equilibrium is stable and an independent quasi-static loading
reaches it) and the case's own geometric claim (e.g. "loops over itself"). `run_design` runs `rodnet.design` on
a target and checks convergence, e within a stated bound and the expected verdict (one case is designed onto an
unstable equilibrium that loading never reaches, and must be flagged); the design's own reach check must agree
with the independent one. Both return a record instead of asserting. Slow members (`slow`) are the real rubber
rod (eta S^3 = 1e4 on N = 1001 and 2001), a four-turn spiral and two longer designs; --fast skips them.

The table is printed as Markdown and written to outputs/hard_cases.md (--out to change).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from rodnet import Scene, SolverOptions, deformed_curve, design, solve, verify_design

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import fmt, markdown_table

ROOT = Path(__file__).resolve().parent.parent


def legendre(coeffs: torch.Tensor, s: torch.Tensor, length: float = 1.0) -> torch.Tensor:
    """kappa0(s) = sum_k c_k P_k(2s/S - 1) at s (N,) -> (N,)."""
    u = 2 * s / length - 1
    p = [torch.ones_like(u), u]
    for k in range(1, len(coeffs) - 1):
        p.append(((2 * k + 1) * u * p[k] - k * p[k - 1]) / (k + 1))
    return sum(c * pk for c, pk in zip(coeffs, p))


def crossings(points: np.ndarray) -> int:
    """How many pairs of non-adjacent segments of the polyline (n, 2) intersect."""
    a, d = points[:-1], np.diff(points, axis=0)
    i, j = np.triu_indices(len(d), k=2)
    cross = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
    w = a[j] - a[i]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * d[j, 1] - w[:, 1] * d[j, 0]) / cross
        u = (w[:, 0] * d[i, 1] - w[:, 1] * d[i, 0]) / cross
    return int(np.sum((cross != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)))


def turns(sol) -> float:
    return float((sol.theta[0, -1] - sol.theta[0, 0]).abs()) / (2 * math.pi)


def straight_fraction(sol, below: float = 0.5) -> float:
    """Fraction of the rod where |theta'| < below (rad/m): long straight stretches."""
    dtheta = torch.diff(sol.theta[0]) / torch.diff(sol.s)
    return float((dtheta.abs() < below).double().mean())


def uniform(n: int) -> Callable[[], torch.Tensor]:
    return lambda: torch.linspace(0.05, 1.0, n)


@dataclass(frozen=True)
class Case:
    """One forward + gradient hard case."""

    coeffs: tuple  # Legendre coefficients of kappa0 (rad/m)
    eta: float  # eta S^3 with S = 1
    n_nodes: int = 201  # solver grid N
    theta0: float = 0.0  # clamp angle
    query: Callable[[], torch.Tensor] = uniform(33)  # measured arc-length positions s_i
    dtype: torch.dtype = torch.float64
    residual_tol: float = 1e-10  # max-abs shooting residual
    grad_tol: float = 1e-5  # adjoint vs central differences, relative
    slow: bool = False
    claim: Callable | None = None  # sol -> (ok, text): the case's geometric claim
    options: SolverOptions | None = None  # forward-solver settings (None: defaults)
    known_issue: str | None = None  # why the case is expected to fail today (an xfail in the suite)
    note: str = ""


def at_least_two_turns(sol):
    return turns(sol) >= 2.0, f"{turns(sol):.2f} turns"


def loops_over_itself(sol):
    n = crossings(sol.positions[0].double().numpy())
    return n >= 1, f"{n} self-crossing(s)"


def long_straight_stretches(sol):
    frac = straight_fraction(sol)
    return frac >= 0.3, f"{100 * frac:.0f}% of the rod has |theta'| < 0.5"


def tight_at_clamp(sol):
    k = float((torch.diff(sol.theta[0, :6]) / torch.diff(sol.s[:6])).abs().max())
    return k >= 20.0, f"|theta'| = {k:.0f} at the clamp"


CASES = {
    "soft_eta30": Case((0.5, 0.3, 0.0, 0.0), 30.0, note="soft rod"),
    "soft_eta100": Case((0.5, 0.3, 0.0, 0.0), 100.0, n_nodes=401, note="soft rod"),
    "soft_eta300": Case((0.5, 0.3, 0.0, 0.0), 300.0, n_nodes=401, note="soft rod"),
    "soft_rubber_1e4": Case((0.5, 0.3, 0.0, 0.0), 1e4, n_nodes=1001, slow=True, grad_tol=1e-4,
                            note="1 m rubber rod, r = 2 mm"),
    "soft_rubber_1e4_fine": Case((0.5, 0.3, 0.0, 0.0), 1e4, n_nodes=2001, slow=True, grad_tol=1e-4,
                                 note="the same on N = 2001"),
    "soft_rubber_1e4_curled": Case((2 * math.pi, 2 * math.pi, 0.0, 0.0), 1e4, n_nodes=1001, slow=True,
                                   grad_tol=1e-4, note="rubber rod with kappa0 = 4 pi s (two natural turns)"),
    "straight_stretches": Case((0.0, 0.0, 0.0, 0.0), 10.0, claim=long_straight_stretches,
                               note="kappa0 = 0: theta' ~ 0 over most of the rod"),
    "circle": Case((2 * math.pi, 0.2, 0.0, 0.0), 15.0, note="a full turn"),
    "spiral_2.5_turns": Case((5 * math.pi, 4 * math.pi, 0.0, 0.0), 30.0, n_nodes=401, claim=at_least_two_turns),
    "spiral_4_turns_eta100": Case((8 * math.pi, 6 * math.pi, 0.0, 0.0), 100.0, n_nodes=801, slow=True,
                                  claim=at_least_two_turns),
    "loop_over_itself": Case((2.5 * math.pi, 0.0, -2.5 * math.pi, 0.0), 5.0, theta0=-0.5, claim=loops_over_itself),
    "tight_at_clamp": Case((6.0, -10.0, 6.0, -2.0), 10.0, n_nodes=401, claim=tight_at_clamp,
                           note="kappa0(0) = 24: radius S/24"),
    "many_points_10000": Case((1.0, 0.5, 0.0, 0.0), 10.0, query=uniform(10_000)),
    "few_points_12": Case((1.0, 0.5, 0.0, 0.0), 10.0, query=uniform(12)),
    "clustered_at_tip": Case((1.0, 0.5, 0.0, 0.0), 10.0, query=lambda: 1.0 - 0.1 * torch.linspace(0.0, 1.0, 40) ** 3,
                             note="40 points in the last 10%"),
    "clustered_at_clamp": Case((2.0, -1.0, 0.5, 0.0), 10.0, query=lambda: 0.1 * torch.linspace(0.02, 1.0, 40) ** 3),
    "float32": Case((1.0, 0.5, 0.0, 0.0), 10.0, dtype=torch.float32, residual_tol=1e-6, grad_tol=1e-3,
                    options=SolverOptions(tol=1e-6), note="float32 adjoint vs float64 differences, tol 1e-6"),
    "float32_default_tol": Case((1.0, 0.5, 0.0, 0.0), 10.0, dtype=torch.float32, residual_tol=1e-6, grad_tol=1e-3,
                                note="float32 with the default tolerance (1e-6)"),
    "float32_soft_eta100": Case((0.5, 0.3, 0.0, 0.0), 100.0, n_nodes=401, dtype=torch.float32, residual_tol=1e-6,
                                grad_tol=1e-3, options=SolverOptions(tol=1e-6)),
}


def _loss(coeffs: torch.Tensor, case: Case, scene: Scene, target: torch.Tensor, init=None):
    grid = torch.linspace(0.0, 1.0, case.n_nodes, dtype=coeffs.dtype)
    s = case.query().to(coeffs.dtype)
    curve, sol = deformed_curve(legendre(coeffs, grid)[None], scene, s, gradient="adjoint", init=init,
                                options=case.options if coeffs.dtype == case.dtype else None,
                                return_solution=True)
    return ((curve[0] - target.to(coeffs.dtype)) ** 2).sum(-1).mean(), sol


def run_case(name: str, case: Case) -> dict:
    """Forward solve, gradient check and verdict of one case; a record with `failures` (empty: passed)."""
    failures = []
    scene = Scene(eta=case.eta, theta0=case.theta0)
    c64 = torch.tensor(case.coeffs, dtype=torch.float64)  # never requires grad: the FD runs on it
    grid = torch.linspace(0.0, 1.0, case.n_nodes, dtype=case.dtype)
    t0 = time.perf_counter()
    sol = solve(legendre(c64.to(case.dtype), grid)[None], scene, options=case.options)
    t_forward = time.perf_counter() - t0
    residual = float(sol.residual.max())
    finite = all(bool(torch.isfinite(v).all()) for v in (sol.x, sol.y, sol.theta, sol.M))
    if not finite:
        failures.append("non-finite forward result")
    if not bool(sol.converged.all()):
        failures.append("forward solve not converged")
    if not residual <= case.residual_tol:
        failures.append(f"residual {residual:.2e} > {case.residual_tol:.0e}")
    claim = case.claim(sol) if case.claim and finite else (True, "")
    if not claim[0]:
        failures.append(f"claim failed: {claim[1]}")
    # The planar solver's question: the in-plane equilibrium that loading reaches (out of the plane, these rods
    # are judged in docs/results/spatial_stability.md).
    verdict = verify_design(None, scene, sol, space=False) if finite else dict(stable=False, reached_by_loading=False)
    if not (verdict["stable"] and verdict["reached_by_loading"]):
        failures.append(f"verdict: {verdict.get('warning')}")

    grad_error, t_grad = math.nan, 0.0
    if not failures:
        t0 = time.perf_counter()
        with torch.no_grad():  # measured points: a nearby rod's curve, shifted, so the loss is not zero
            target = deformed_curve(legendre(c64 * 1.05, grid.double())[None], scene, case.query().double())[0]
            target = target + 0.01
        c = c64.clone().to(case.dtype).requires_grad_(True)
        loss, base = _loss(c, case, scene, target)
        loss.backward()
        grad = c.grad.double()
        fd, eps = torch.zeros_like(c64), 1e-6
        init64 = None if case.dtype != torch.float64 else base
        with torch.no_grad():
            for i in range(len(c64)):
                bump = torch.zeros_like(c64)
                bump[i] = eps
                up, _ = _loss(c64 + bump, case, scene, target, init=init64)
                down, _ = _loss(c64 - bump, case, scene, target, init=init64)
                fd[i] = (up - down) / (2 * eps)
        t_grad = time.perf_counter() - t0
        grad_error = float((grad - fd).abs().max() / fd.abs().max())
        if not bool(torch.isfinite(grad).all()):
            failures.append("non-finite gradient")
        if not grad_error <= case.grad_tol:
            failures.append(f"gradient error {grad_error:.2e} > {case.grad_tol:.0e}")
    return dict(case=name, kind="forward+gradient", passed=not failures, failures=failures,
                newton_iterations=int(sol.iterations.max()), load_steps=int(sol.load_steps.max()),
                wall_s=t_forward + t_grad, forward_s=t_forward, residual=residual, residual_tol=case.residual_tol,
                grad_error=grad_error, grad_tol=case.grad_tol, stable=verdict["stable"],
                reached=verdict["reached_by_loading"], min_eigenvalue=verdict.get("min_eigenvalue"),
                claim=claim[1], note=case.note)


# -- designs ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DesignCase:
    """One design hard case: a target, eta, design() keyword arguments and the bound on e."""

    target: Callable  # () -> Target
    eta: float
    e_bound: float  # e (mean |Gamma(s_i) - P_i| / S against the measured points) must be <= this
    kwargs: dict = field(default_factory=dict)
    expect_stable: bool = True  # the verdict verify_design must give
    expect_reached: bool = True
    slow: bool = False
    note: str = ""


def _targets():
    from rodnet.targets import make_target, measure

    return make_target, measure


DESIGNS = {
    # sigma = 0.01: the fit stops at the discrepancy principle; e ~ 1.2533 sigma is the floor (docs/physics.md §6.2)
    "design_noise_0.01": DesignCase(lambda: _targets()[1](_targets()[0]("random", seed=0), sigma=0.01, seed=0),
                                    10.0, e_bound=1.5 * 1.2533 * 0.01, note="large noise"),
    "design_degree_20": DesignCase(lambda: _targets()[0]("random", seed=1), 10.0, e_bound=1e-6,
                                   kwargs=dict(surrogate_options={"degree": 20}), note="high surrogate degree"),
    "design_few_points_12": DesignCase(lambda: _targets()[0]("random", seed=3, n_points=12), 5.0, e_bound=1e-5,
                                       kwargs=dict(surrogate_options={"degree": 8}), note="12 points, degree 8"),
    # the direct inverse makes this target an exact equilibrium, but an unstable one that loading never reaches
    # (docs/physics.md §3): the design converges onto it, and the verdict must say that the rod will not hang so
    "design_unreached_unstable": DesignCase(lambda: _targets()[0]("random", seed=5), 15.0, e_bound=1e-5,
                                            expect_stable=False, expect_reached=False,
                                            note="random seed 5 at eta 15: unstable, not reached"),
    "design_straight_letter_l": DesignCase(lambda: _targets()[0]("letter_l", eta=10.0), 10.0, e_bound=2e-3,
                                           slow=True, note="long straight stretches and a tight corner"),
    "design_circle": DesignCase(lambda: _targets()[0]("circle"), 15.0, e_bound=1e-8, slow=True,
                                note="the paper's circle"),
}


def run_design(name: str, case: DesignCase) -> dict:
    """One design run and its stability verdict; a record with `failures` (empty: passed)."""
    target = case.target()
    kwargs = dict(max_iter=30, baselines=False, loss_threshold=1e-16, **case.kwargs)
    t0 = time.perf_counter()
    res = design(target, case.eta, **kwargs)
    wall = time.perf_counter() - t0
    failures = []
    finite = math.isfinite(res.e) and bool(torch.isfinite(res.kappa0).all())
    if not finite:
        failures.append("non-finite design")
    if not res.converged:
        failures.append(f"not converged ({res.stop_reason})")
    if not res.e <= case.e_bound:
        failures.append(f"e {res.e:.2e} > {case.e_bound:.1e}")
    sol = res.solution
    residual = float(sol.residual.max())
    if not residual <= 1e-10:
        failures.append(f"residual {residual:.2e} > 1e-10")
    scene = Scene(eta=case.eta, length=float(target.length), theta0=float(target.theta0))
    verdict = verify_design(res.kappa0, scene, sol)
    if (verdict["stable"], verdict["reached_by_loading"]) != (case.expect_stable, case.expect_reached):
        failures.append(f"verdict stable={verdict['stable']}, reached={verdict['reached_by_loading']}, expected "
                        f"{case.expect_stable}, {case.expect_reached}: {verdict['warning']}")
    expect_warning = not (case.expect_stable and case.expect_reached)
    if (verdict["warning"] is not None) != expect_warning:
        failures.append(f"warning {verdict['warning']!r}")
    if verdict["reached_by_loading"] != res.reached:
        failures.append(f"design's own reach check ({res.reach_distance:.2g}) disagrees with the loading path "
                        f"({verdict['loading_distance']:.2g})")
    return dict(case=name, kind="design", passed=not failures, failures=failures,
                newton_iterations=int(sol.iterations.max()), load_steps=int(sol.load_steps.max()),
                design_iterations=res.iterations, wall_s=wall, residual=residual, residual_tol=1e-10,
                e=res.e, e_bound=case.e_bound, stable=verdict["stable"], reached=verdict["reached_by_loading"],
                min_eigenvalue=verdict["min_eigenvalue"], note=case.note, stop_reason=res.stop_reason,
                retries=sum("did not converge" in ev for ev in res.events))


# -- the table --------------------------------------------------------------------------------------------
HEADER = ("case", "kind", "passed", "Newton it.", "load steps", "wall (s)", "residual (tol)", "gradient error (bound)",
          "e (bound)", "stable (lambda_1)", "reached", "notes")


def table(records: list[dict]) -> str:
    rows = []
    for r in records:
        grad = f"{fmt(r.get('grad_error'), '.1e')} ({fmt(r.get('grad_tol'), '.0e')})" if "grad_tol" in r else "-"
        e = f"{fmt(r.get('e'), '.2e')} ({fmt(r.get('e_bound'), '.1e')})" if "e_bound" in r else "-"
        lam = r.get("min_eigenvalue")
        stable = f"{r.get('stable')} ({fmt(lam, '.3g')})" if lam is not None else str(r.get("stable"))
        retries = f"retries: {r['retries']}" if r.get("retries") else None
        notes = "; ".join(x for x in (r.get("note"), r.get("claim"), r.get("stop_reason"), retries,
                                       r.get("known_issue"), *r["failures"]) if x)
        residual = f"{fmt(r['residual'], '.1e')} ({fmt(r['residual_tol'], '.0e')})"
        rows.append((r["case"], r["kind"], "yes" if r["passed"] else "**no**", r["newton_iterations"],
                     r["load_steps"], f"{r['wall_s']:.2f}", residual, grad, e, stable, r.get("reached"), notes))
    return markdown_table(HEADER, rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fast", action="store_true", help="skip the slow members (the default suite's set)")
    ap.add_argument("--only", nargs="+", default=None, help="case names to run")
    ap.add_argument("--out", default=str(ROOT / "outputs" / "hard_cases.md"))
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)  # as the test suite runs (tests/conftest.py)

    jobs = [(name, case, run_case) for name, case in CASES.items()]
    jobs += [(name, case, run_design) for name, case in DESIGNS.items()]
    jobs = [j for j in jobs if (args.only is None or j[0] in args.only) and not (args.fast and j[1].slow)]

    records, t0 = [], time.perf_counter()
    for name, case, run in jobs:
        torch.manual_seed(0)
        try:
            record = run(name, case)
        except Exception as err:  # a case that raises is a failed case, not a crashed table
            record = dict(case=name, kind="error", passed=False, failures=[f"{type(err).__name__}: {err}"],
                          newton_iterations="-", load_steps="-", wall_s=math.nan, residual=None, residual_tol=None)
        if getattr(case, "known_issue", None):
            record["known_issue"] = f"known issue: {case.known_issue}"
        records.append(record)
        print(f"{name}: {'passed' if record['passed'] else 'FAILED ' + '; '.join(record['failures'])} "
              f"({record['wall_s']:.2f} s)", flush=True)

    n_pass = sum(r["passed"] for r in records)
    continued = [f"{r['case']} ({r['load_steps']})" for r in records
                 if r["kind"] == "design" and isinstance(r["load_steps"], int) and r["load_steps"] > 0]
    retried = [f"{r['case']} ({r['retries']})" for r in records if r.get("retries")]
    text = "\n".join([
        "# Hard cases",
        "",
        f"`python benchmarks/hard_cases.py{' --fast' if args.fast else ''}`: {n_pass} of {len(records)} passed, "
        f"{time.perf_counter() - t0:.0f} s in all (torch {torch.__version__}, 1 thread).",
        "",
        "Newton it. and load steps are the forward solver's (cold solve for forward cases, the best design "
        "iterate's warm-started solve for designs); load steps > 0 means continuation in eta was used. "
        "Gradient error: max-abs adjoint minus central differences, relative to the largest component. "
        "lambda_1: S^2 x the lowest eigenvalue of the second variation (pi^2/4 unloaded, < 0 unstable); "
        "reached: independent quasi-static loading (energy minimisation) ends on the same shape.",
        "",
        table(records),
        "",
        "Every cold forward solve ramps the load from the natural shape (continuation), so load steps > 0 there "
        "by construction. Designs whose final solve used continuation (load steps): "
        f"{', '.join(continued) if continued else 'none'}. Designs with retried forward solves (retries): "
        f"{', '.join(retried) if retried else 'none'}.",
        "",
    ])
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
