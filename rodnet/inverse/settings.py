"""Optimiser settings and the names a design's stop reasons take.

Optimisers are small frozen settings dataclasses, or their names in `OPTIMIZERS`. Each runs batched over
rods, every rod with its own state (docs/design.md): Levenberg-Marquardt with its own damping, Adam and the
paper's preset elementwise, L-BFGS with its own history and line search.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

INITS = ("theory", "direct", "zero")
PLACEMENTS = ("auto", "fixed", "project")
# stops that are convergence: the discrepancy level, the user's loss threshold or the paper's, or a first-order
# optimum (Levenberg-Marquardt's gradient test). A stall (rel_tol, no_decrease, max_iter) is not.
CONVERGED_STOPS = ("discrepancy", "loss_threshold", "paper_threshold", "first_order")


@dataclass(frozen=True)
class Adam:
    """Adam on the surrogate parameters, per rod (the update of torch.optim.Adam, elementwise)."""

    lr: float = 1e-3  # step size
    betas: tuple[float, float] = (0.9, 0.999)  # moment decay rates
    eps: float = 1e-8  # denominator guard
    patience: int = 20  # rel_tol compares the best loss with the best `patience` iterations earlier
    name: ClassVar[str] = "adam"


@dataclass(frozen=True)
class PaperAdam:
    """The paper's Algorithm 1 settings (docs/physics.md §7): Adam on 100 x the gradient, norm-clipped to 1, and
    the stop 0.5 * sum_i |r_i|^2 < `half_sse_threshold` checked only after `min_iter` iterations."""

    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    grad_scale: float = 100.0  # gradient multiplied by this ...
    clip_norm: float = 1.0  # ... then its norm clipped to this
    half_sse_threshold: float = 1e-3  # stop once 0.5 * sum |r_i|^2 falls below this ...
    min_iter: int = 100  # ... after this many iterations
    patience: int = 20
    name: ClassVar[str] = "paper"


@dataclass(frozen=True)
class LBFGS:
    """L-BFGS per rod: its own history of `history_size` pairs and its own backtracking (Armijo) line search,
    one quasi-Newton step per design iteration. Each rod sees its loss divided by its initial loss, so the
    tolerances do not depend on the units. The first step (empty history) is -lr * g / max(1, |g|_1), as
    torch.optim.LBFGS takes it."""

    lr: float = 1.0
    history_size: int = 20
    max_eval: int = 25  # trial points per line search before the rod stops with "no_decrease"
    armijo: float = 1e-4  # sufficient decrease: f(x + a d) <= f(x) + armijo * a * g.d
    patience: int = 3
    name: ClassVar[str] = "lbfgs"


@dataclass(frozen=True)
class GaussNewton:
    """Levenberg-Marquardt per rod on the point residuals, with the tangent-linear Jacobian (`rodnet.tangent`).

    Step: (J^T W J + lambda diag(J^T W J)) delta = -J^T W r. A step that raises the loss, or whose forward
    solve does not converge, is retried with lambda * `increase`; an accepted one lowers lambda by `decrease`.
    """

    damping: float = 1e-3  # initial lambda
    increase: float = 10.0
    decrease: float = 0.3
    min_damping: float = 1e-9
    max_tries: int = 12  # rejected steps per iteration before stopping with "no_decrease"
    gtol: float = 1e-6  # first-order test: max_j |cos(angle between r and column j of J)| <= gtol
    patience: int = 1
    name: ClassVar[str] = "gauss_newton"


OPTIMIZERS = {cls.name: cls for cls in (Adam, PaperAdam, LBFGS, GaussNewton)}

__all__ = ["Adam", "CONVERGED_STOPS", "GaussNewton", "INITS", "LBFGS", "OPTIMIZERS", "PLACEMENTS", "PaperAdam"]
