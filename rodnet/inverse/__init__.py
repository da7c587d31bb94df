"""Inverse design: fit a surrogate kappa0(s; phi) so that each rod's deformed shape meets its measured points.

The rooms (docs/design.md):
- `settings`: the optimiser settings and the stop names;
- `setup`: one target's fit, baselines and first shape;
- `problem`: residuals, loss, gradient and Jacobian for B rods in their unit frames;
- `optimizers`: Levenberg-Marquardt, Adam (and the paper's preset) and L-BFGS, batched, per-rod state;
- `run`: per-rod history, best iterate, stop rules and callbacks;
- `result`: what a design returns, the scoring of e and e_clean, and the verdicts (`finish`);
- `continuation`: the levels a design walks from a far start;
- `engine`: `design`, which ties them together.
"""

from .engine import design
from .result import DesignResult, DesignResults, assess, clean_distance, curve_errors
from .run import Callback, IterationRecord
from .settings import (
    CONVERGED_STOPS,
    INITS,
    LBFGS,
    OPTIMIZERS,
    PLACEMENTS,
    Adam,
    AdamLBFGS,
    Continuation,
    GaussNewton,
    PaperAdam,
)

__all__ = ["Adam", "AdamLBFGS", "CONVERGED_STOPS", "Callback", "Continuation", "DesignResult", "DesignResults",
           "GaussNewton", "INITS", "IterationRecord", "LBFGS", "OPTIMIZERS", "PLACEMENTS", "PaperAdam", "assess",
           "clean_distance", "curve_errors", "design"]
