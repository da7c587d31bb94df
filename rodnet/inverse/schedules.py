"""Learning-rate schedules for the first-order optimisers, per rod (docs/design.md §3).

Each rod counts its own steps and watches its own loss, so its learning rate does not depend on the other
rods of the batch. The schedules are the usual ones:

- warm-up: lr * k / warmup for steps k = 1 .. warmup (Adam's first moments are noisy estimates);
- cosine: lr_min + (lr - lr_min) (1 + cos(pi t / T)) / 2 at t steps after the warm-up, T = decay_iter;
- plateau: lr times `factor` whenever the rod's best loss has not improved by a fraction `threshold` over
  `plateau` steps (torch.optim.lr_scheduler.ReduceLROnPlateau's rule, mode "min", threshold mode "rel"),
  never below lr_min;
- constant: lr after the warm-up.

`Schedule.restart` begins a second schedule from a rod's current step (no warm-up; the step count that Adam's
bias correction reads goes on): a continuation walk's problem asked (docs/design.md §8).
"""

from __future__ import annotations

import math

import torch


class Schedule:
    """The learning rate of B rods under `settings` (an `Adam`, or any settings with `lr`; those without a
    `schedule` field keep lr constant). horizon: the iterations the cosine spans when `decay_iter` is None.
    `steps` counts every step of a rod (Adam's bias correction reads it); the lr follows the steps since the
    rod's schedule began (`restart`)."""

    def __init__(self, settings, b: int, horizon: int, dtype=torch.float64):
        self.kind = getattr(settings, "schedule", "constant")
        self.lr, self.lr_min = float(settings.lr), float(getattr(settings, "lr_min", 0.0))
        self.warmup = int(getattr(settings, "warmup", 0))
        decay = getattr(settings, "decay_iter", None)
        self.decay = max(int(decay if decay is not None else horizon - self.warmup), 1)
        self.factor, self.plateau = getattr(settings, "factor", 0.5), getattr(settings, "plateau", 50)
        self.threshold = getattr(settings, "threshold", 0.0)
        self.steps = torch.zeros(b, dtype=dtype)
        self.scale = torch.ones(b, dtype=dtype)  # plateau: the product of the decays so far
        self.best = torch.full((b,), math.inf, dtype=dtype)
        self.waited = torch.zeros(b, dtype=torch.long)
        # each rod's current schedule: the step it began after, its peak, warm-up and cosine span
        self.origin = torch.zeros(b, dtype=dtype)
        self.peak = torch.full((b,), self.lr, dtype=dtype)
        self.warm = torch.full((b,), float(self.warmup), dtype=dtype)
        self.span = torch.full((b,), float(self.decay), dtype=dtype)

    def restart(self, idx: torch.Tensor, horizon: int, lr: float) -> None:
        """Rods idx begin a new schedule from their current step: peak `lr` (at least lr_min) at once, with no
        warm-up, the cosine over `horizon` steps down to lr_min, the plateau rule from the peak with its best
        loss forgotten."""
        self.origin[idx] = self.steps[idx]
        self.peak[idx] = max(float(lr), self.lr_min)
        self.warm[idx], self.span[idx] = 0.0, float(max(int(horizon), 1))
        self.scale[idx] = 1.0
        self.best[idx] = math.inf
        self.waited[idx] = 0

    def step(self, idx: torch.Tensor) -> torch.Tensor:
        """Advance rods idx by one step; their learning rates for it, (b,)."""
        self.steps[idx] += 1
        k = self.steps[idx] - self.origin[idx]
        lr, warmup = self.peak[idx], self.warm[idx]
        warm = torch.where(warmup > 0, torch.clamp(k / warmup.clamp(min=1.0), max=1.0), torch.ones_like(k))
        if self.kind == "cosine":
            t = torch.clamp((k - warmup) / self.span[idx], 0.0, 1.0)
            peak = self.lr_min + (lr - self.lr_min) * 0.5 * (1.0 + torch.cos(math.pi * t))
        elif self.kind == "plateau":
            peak = torch.clamp(lr * self.scale[idx], min=self.lr_min)
        else:
            peak = lr.clone()
        return warm * peak

    def observe(self, idx: torch.Tensor, loss: torch.Tensor) -> None:
        """The plateau rule on the losses (b,) of rods idx after their step."""
        if self.kind != "plateau":
            return
        better = loss < self.best[idx] * (1.0 - self.threshold)
        self.best[idx] = torch.where(better, loss, self.best[idx])
        waited = torch.where(better, 0, self.waited[idx] + 1)
        decay = waited > self.plateau
        self.scale[idx] = torch.where(decay, self.scale[idx] * self.factor, self.scale[idx])
        self.waited[idx] = torch.where(decay, 0, waited)


__all__ = ["Schedule"]
