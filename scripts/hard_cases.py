"""Run the hard-case catalogue and tabulate it: python scripts/hard_cases.py [--fast] [--only NAME ...]

The catalogue is the one tests/test_hard_cases.py asserts (imported from there, so the table and the suite
cannot drift apart): forward solve + adjoint-vs-central-difference gradient + stability verdict for every
forward case, and design runs when rodnet.design is available. Prints a Markdown table and writes it to
outputs/hard_cases.md (--out to change).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import test_hard_cases as catalogue  # noqa: E402


def _fmt(value, spec: str = ".1e") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def table(records: list[dict]) -> str:
    head = ("| case | kind | passed | Newton it. | load steps | wall (s) | residual (tol) | gradient error (bound) "
            "| e (bound) | stable (lambda_1) | reached | notes |")
    rows = [head, "|" + "---|" * 12]
    for r in records:
        grad = f"{_fmt(r.get('grad_error'))} ({_fmt(r.get('grad_tol'), '.0e')})" if "grad_tol" in r else "-"
        e = f"{_fmt(r.get('e'), '.2e')} ({_fmt(r.get('e_bound'), '.1e')})" if "e_bound" in r else "-"
        lam = r.get("min_eigenvalue")
        stable = f"{r.get('stable')} ({_fmt(lam, '.3g')})" if lam is not None else str(r.get("stable"))
        retries = f"retries: {r['retries']}" if r.get("retries") else None
        notes = "; ".join(x for x in (r.get("note"), r.get("claim"), r.get("stop_reason"), retries,
                                       r.get("known_issue"), *r["failures"]) if x)
        residual = f"{_fmt(r['residual'])} ({_fmt(r['residual_tol'], '.0e')})"
        rows.append(f"| {r['case']} | {r['kind']} | {'yes' if r['passed'] else '**no**'} | {r['newton_iterations']} "
                    f"| {r['load_steps']} | {r['wall_s']:.2f} | {residual} | {grad} | {e} | {stable} "
                    f"| {r.get('reached')} | {notes} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fast", action="store_true", help="skip the slow members (the default suite's set)")
    ap.add_argument("--only", nargs="+", default=None, help="case names to run")
    ap.add_argument("--out", default=str(ROOT / "outputs" / "hard_cases.md"))
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)  # as the test suite runs (tests/conftest.py)

    jobs = [(name, case, catalogue.run_case) for name, case in catalogue.CASES.items()]
    if catalogue.design is not None:
        jobs += [(name, case, catalogue.run_design) for name, case in catalogue.DESIGNS.items()]
    else:
        print("rodnet.design is not available: design cases skipped")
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
        f"`python scripts/hard_cases.py{' --fast' if args.fast else ''}`: {n_pass} of {len(records)} passed, "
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
