"""The named catalogue of hard cases (issue 7): forward solve, gradient, stability verdict and design.

Each forward case is a natural curvature kappa0(s) = sum_k c_k P_k(2s/S - 1) (a few Legendre coefficients, the
smooth parametrisation the gradient is taken in), a softness eta (S = 1, so eta = eta S^3), a grid and a set
of query points. Each asserts:
- finite results and converged flags;
- the shooting residual at or below the case's `residual_tol`;
- the adjoint gradient of the loss L(c) = mean_i |Gamma(s_i; c) - P_i|^2 within `grad_tol` (max-abs error
  relative to the largest component) of central differences of L in c (eps = 1e-6, float64);
- the verdict of `rodnet.stability.verify_design`: the solved equilibrium is stable and is the one an
  independent quasi-static loading (energy minimisation, no shared code) reaches;
- the case's own geometric claim (e.g. "loops over itself"), checked on the solved shape.
Design cases run `rodnet.design` on targets and assert convergence, e within a stated bound and the
expected verdict (one case is designed onto an unstable equilibrium that loading never reaches, and must be
flagged with a warning); the design's own cold-solve reach check must agree with the independent one.

The catalogue, `run_case` and `run_design` live in benchmarks/hard_cases.py (which tabulates them); this file asserts
their records. Slow members (marked `slow`) are the real rubber rod (eta S^3 = 1e4 on N = 1001 and 2001), a
four-turn spiral and two longer designs; the default suite keeps a fast representative of each group.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from hard_cases import CASES, DESIGNS, run_case, run_design  # noqa: E402


def _params(table):
    out = []
    for name, case in table.items():
        marks = [pytest.mark.slow] if case.slow else []
        if getattr(case, "known_issue", None):
            marks.append(pytest.mark.xfail(reason=case.known_issue, strict=False))
        out.append(pytest.param(name, marks=marks))
    return out


@pytest.mark.parametrize("name", _params(CASES))
def test_forward_and_gradient(name):
    record = run_case(name, CASES[name])
    assert record["passed"], record["failures"]


@pytest.mark.parametrize("name", _params(DESIGNS))
def test_design(name):
    record = run_design(name, DESIGNS[name])
    assert record["passed"], record["failures"]
