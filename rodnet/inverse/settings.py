"""Optimiser settings and the names a design's stop reasons take.

Optimisers are small frozen settings dataclasses, or their names in `OPTIMIZERS`. Each runs batched over
rods, every rod with its own state (docs/design.md): Levenberg-Marquardt with its own damping, Adam and the
paper's preset elementwise, L-BFGS with its own history and line search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

# the baseline kappa0 the surrogate is regressed onto first; "random": none, the surrogate's own seeded start
INITS = ("theory", "direct", "zero", "random")
PLACEMENTS = ("auto", "fixed", "project")
# stops that are convergence: the discrepancy level, the user's loss threshold or the paper's, a first-order
# optimum (Levenberg-Marquardt's gradient test), or a stall at a point that is stationary within the model's
# resolution (Levenberg-Marquardt's "stationary", docs/design.md §5). A stall (rel_tol, no_decrease, max_iter)
# that is not stationary is not.
CONVERGED_STOPS = ("discrepancy", "loss_threshold", "paper_threshold", "first_order", "stationary")


SCHEDULES = ("constant", "cosine", "plateau")
LOSS_SCALES = ("initial", "none")
SPACES = ("auto", "function", "parameters")


def _check_schedule(settings) -> None:
    """ValueError naming a bad schedule field; betas as a tuple (a config gives a list, and the engine groups
    rods by settings, which must hash)."""
    object.__setattr__(settings, "betas", tuple(float(b) for b in settings.betas))
    object.__setattr__(settings, "final_betas", tuple(float(b) for b in settings.final_betas))
    for name in ("betas", "final_betas"):
        value = getattr(settings, name)
        if len(value) != 2 or not all(0 <= b < 1 for b in value):
            raise ValueError(f"{name} must be two numbers in [0, 1), got {value!r}")
    if settings.final_lr is not None and not settings.final_lr > 0:
        raise ValueError(f"final_lr must be None or > 0, got {settings.final_lr!r}")
    if settings.schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {settings.schedule!r}")
    if getattr(settings, "final_space", "parameters") not in SPACES:
        raise ValueError(f"final_space must be one of {SPACES}, got {settings.final_space!r}")
    damping = getattr(settings, "function_damping", 1.0)
    if isinstance(damping, bool) or not (isinstance(damping, (int, float)) and math.isfinite(damping) and damping > 0):
        raise ValueError(f"function_damping must be a number > 0, got {damping!r}")
    if settings.loss_scale not in LOSS_SCALES:
        raise ValueError(f"loss_scale must be one of {LOSS_SCALES}, got {settings.loss_scale!r}")
    if not (settings.lr > 0 and 0 <= settings.lr_min <= settings.lr):
        raise ValueError(f"need lr > 0 and 0 <= lr_min <= lr, got lr={settings.lr!r}, lr_min={settings.lr_min!r}")
    for name in ("warmup", "plateau") + (() if settings.decay_iter is None else ("decay_iter",)):
        value = getattr(settings, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name == "warmup" else 1):
            raise ValueError(f"{name} must be an integer >= {0 if name == 'warmup' else 1}, got {value!r}")
    if not 0 < settings.factor < 1:
        raise ValueError(f"factor must be in (0, 1), got {settings.factor!r}")


@dataclass(frozen=True)
class Adam:
    """Adam on the surrogate parameters, per rod (the update of torch.optim.Adam, elementwise), with a
    learning-rate schedule per rod (`rodnet.inverse.schedules`).

    The schedule: a linear warm-up over `warmup` iterations to `lr`, then "cosine" down to `lr_min` over
    `decay_iter` iterations (None: the rest of max_iter), "plateau" (lr times `factor` whenever the best loss
    has not improved by a fraction `threshold` over `plateau` iterations, down to `lr_min`), or "constant".

    Under continuation (docs/design.md §8) the levels run this schedule and these betas; the problem asked
    begins a second schedule of the same kind from `final_lr` over the iterations left, with `final_betas`,
    and in function space (`final_space`) takes Adam's steps on kappa0 at the nodes: the moments are those of
    d loss / d kappa0, and each step is mapped to the parameters by damped least squares through the
    surrogate's Jacobian (`function_damping`), so a network's parametrisation no longer shapes the step.
    """

    lr: float = 0.1  # peak step size
    betas: tuple[float, float] = (0.9, 0.9)  # moment decay rates
    eps: float = 1e-8  # denominator guard, on the gradient of the loss over its scale (`loss_scale`)
    schedule: str = "cosine"  # constant | cosine | plateau
    warmup: int = 50  # iterations of linear warm-up to lr
    lr_min: float = 1e-4  # where the cosine or plateau decay ends
    decay_iter: int | None = None  # cosine: iterations from lr to lr_min (None: max_iter - warmup)
    factor: float = 0.5  # plateau: lr times this ...
    plateau: int = 50  # ... once the best loss has not improved for this many iterations ...
    threshold: float = 1e-2  # ... by this fraction
    loss_scale: str = "initial"  # initial: Adam sees loss / the rod's initial loss | none: the loss as it is
    patience: int = 1000  # rel_tol compares the best loss with the best `patience` iterations earlier (long:
    # while the lr is high Adam's loss wanders for hundreds of iterations above its best, then decays below it)
    final_lr: float | None = 0.02  # continuation: the problem asked restarts the schedule from this peak (no
    # warm-up) over the iterations left; None: the walk's one schedule goes on (docs/results/continuation.md §1)
    final_betas: tuple[float, float] = (0.97, 0.97)  # continuation: the moments' decay on the problem asked,
    # which starts in its basin: longer averages cancel the steps that bounce across its valley
    final_space: str = "auto"  # continuation: "function": the problem asked's Adam steps on kappa0 at the nodes
    # (its moments start afresh there), mapped to the parameters | "parameters": on the parameters, moments
    # carried | "auto": function for a surrogate nonlinear in its parameters (the MLP), parameters for a linear
    # one (Legendre, whose coefficients already are kappa0's coordinates; docs/results/continuation.md §1)
    function_damping: float = 1e-3  # function space: the least-squares map's damping, relative to the mean
    # diagonal of Jk^T Jk (smaller lets the steps along parameter directions that barely move kappa0 grow)
    name: ClassVar[str] = "adam"

    def __post_init__(self):
        _check_schedule(self)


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
    decrease: float = 0.1
    min_damping: float = 1e-9
    max_tries: int = 12  # rejected steps per iteration before stopping with "no_decrease"
    gtol: float = 1e-6  # first-order test: max_j |cos(angle between r and column j of J)| <= gtol
    patience: int = 2
    name: ClassVar[str] = "gauss_newton"


@dataclass(frozen=True)
class AdamLBFGS:
    """The usual hand-over: `adam` for `adam_iter` iterations (its cosine decays over them unless it says
    otherwise), then `lbfgs` from where Adam stopped, its history empty and its loss over the loss there.
    Adam finds the basin from a far start; L-BFGS converges in it."""

    adam: Adam = Adam()
    lbfgs: LBFGS = LBFGS()
    adam_iter: int = 200  # Adam iterations before the hand-over
    name: ClassVar[str] = "adam_lbfgs"

    def __post_init__(self):
        if isinstance(self.adam_iter, bool) or not isinstance(self.adam_iter, int) or self.adam_iter < 0:
            raise ValueError(f"adam_iter must be an integer >= 0, got {self.adam_iter!r}")
        if not isinstance(self.adam, Adam) or not isinstance(self.lbfgs, LBFGS):
            raise ValueError(f"adam must be an Adam and lbfgs an LBFGS, got {type(self.adam).__name__} and "
                             f"{type(self.lbfgs).__name__}")

    @property
    def lr(self) -> float:
        """The first phase's peak step size (what iteration 0 records)."""
        return self.adam.lr

    @property
    def patience(self) -> int:
        """rel_tol's window: L-BFGS's (Adam's phase is bounded by adam_iter)."""
        return self.lbfgs.patience


OPTIMIZERS = {cls.name: cls for cls in (Adam, PaperAdam, LBFGS, GaussNewton, AdamLBFGS)}


@dataclass(frozen=True)
class Continuation:
    """Continuation (docs/design.md §8): the design walks from a problem it can solve to the one asked.

    Level t in (0, 1) carries the load eta t and asks for the shape theta_t = (1 - t) theta_start + t theta_fit,
    between the initial design's natural shape (the answer at t = 0, with no load) and the target's smooth fit;
    the levels are t = 1/(stages + 1), ..., stages/(stages + 1), then the problem asked (the measured points at the
    full load). Each level starts from the design of the level below, so the design follows the equilibrium
    family that holds the target instead of crossing a fold of the branch that starts at the initial shape.
    Each level below 1 runs until its own stop rules (the discrepancy level included) or `stage_iter`
    iterations (by default at most half of max_iter over all levels); the problem asked gets the rest of
    max_iter. Adam -> L-BFGS runs its preset on the first level (Adam within the level's iterations) and
    hands over at once on the later ones, which start in the basin. Adam keeps one state over the walk: one
    warm-up, one schedule over max_iter, its moments carried from level to level.
    """

    stages: int = 9  # levels below the problem asked (0: off)
    stage_iter: int | None = None  # iterations per level below the problem asked; None: max_iter // (2 (stages + 1))
    shape: bool = True  # walk the shape with the load; False: the load alone, the target's points at every level

    def __post_init__(self):
        if isinstance(self.stages, bool) or not isinstance(self.stages, int) or self.stages < 0:
            raise ValueError(f"continuation.stages must be an integer >= 0, got {self.stages!r}")
        if self.stage_iter is not None and (isinstance(self.stage_iter, bool) or not isinstance(self.stage_iter, int)
                                            or self.stage_iter < 1):
            raise ValueError(f"continuation.stage_iter must be None or an integer >= 1, got {self.stage_iter!r}")

    def factors(self) -> list[float]:
        """The levels below the problem asked, in order."""
        return [k / (self.stages + 1) for k in range(1, self.stages + 1)]

    def budget(self, max_iter: int) -> int:
        """Iterations per level below the problem asked."""
        return self.stage_iter if self.stage_iter is not None else max(1, max_iter // (2 * (self.stages + 1)))


CONTINUATION_AUTO_INITS = ("zero", "random")  # where "auto" turns continuation on: a start far from the target


def continuation_of(value, init: str) -> Continuation | None:
    """design's `continuation` argument as settings, or None (off). "auto": `Continuation()` from init="zero" or
    "random", off from a baseline (the direct inverse starts at the floor, where continuation only costs);
    an integer: that many stages; None, False or 0: off."""
    if value is None or value is False:
        return None
    if isinstance(value, str):
        if value != "auto":
            raise ValueError(f"continuation must be 'auto', None, a number of stages or a Continuation, got {value!r}")
        return Continuation() if init in CONTINUATION_AUTO_INITS else None
    if isinstance(value, int) and not isinstance(value, bool):
        value = Continuation(stages=value)
    if not isinstance(value, Continuation):
        raise ValueError(f"continuation must be 'auto', None, a number of stages or a Continuation, got {value!r}")
    return value if value.stages > 0 else None

__all__ = ["Adam", "AdamLBFGS", "CONVERGED_STOPS", "Continuation", "GaussNewton", "INITS", "LBFGS", "LOSS_SCALES",
           "OPTIMIZERS", "PLACEMENTS", "PaperAdam", "SCHEDULES", "continuation_of"]
