"""Surrogate models of the natural curvature kappa0(s; phi), batched over B rods with their own parameters.

- `PolynomialCurvature`: kappa0(s) = sum_k c_k sqrt(2k + 1) P_k(u), u = 2 s / S - 1, the Legendre
  polynomials normalised to unit mean square on [-1, 1].
  Why not monomials (the paper's basis): on [0, 1] the monomial basis of degree 14 has a Vandermonde
  condition number ~1e10, so Adam's per-coordinate steps and any least-squares solve are badly scaled
  (docs/physics.md §7). The normalised Legendre basis spans the same polynomials with a condition number near 1
  on a uniform grid.
- `MLPCurvature`: a fully connected network of u (or of Fourier features of u), with per-rod weights applied
  by batched matmuls: width, depth and activation (tanh, SiLU, sine with SIREN's initialisation, ...).

Both map s (N,) to kappa0 (B, N), offer `fit(kappa_target, s)` (least-squares regression, the
initialisation of Algorithm 1), `reset_parameters(generator)` (a seeded random start, design's init="random")
and report `n_parameters` per rod.
"""

from __future__ import annotations

import math

import torch
from torch import nn

ACTIVATIONS = {"tanh": torch.tanh, "sin": torch.sin, "softplus": nn.functional.softplus,
               "gelu": nn.functional.gelu, "silu": nn.functional.silu}


def _activation_derivative(name: str, z: torch.Tensor) -> torch.Tensor:
    """d act / dz at the pre-activations z."""
    if name == "tanh":
        return 1.0 - torch.tanh(z).square()
    if name == "sin":
        return torch.cos(z)
    if name == "softplus":
        return torch.sigmoid(z)
    if name == "silu":
        sig = torch.sigmoid(z)
        return sig * (1.0 + z * (1.0 - sig))
    # gelu (exact): z Phi(z) -> Phi(z) + z phi(z)
    return 0.5 * (1.0 + torch.erf(z / math.sqrt(2.0))) + z * torch.exp(-0.5 * z.square()) / math.sqrt(2.0 * math.pi)


def _check_positive_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def _check_length(length) -> float:
    length = float(length)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be a finite number > 0, got {length!r}")
    return length


def legendre_features(u: torch.Tensor, degree: int) -> torch.Tensor:
    """sqrt(2k + 1) P_k(u) for k = 0..degree at u (N,) in [-1, 1]; returns (N, degree + 1).

    Bonnet's recurrence (k + 1) P_{k+1} = (2k + 1) u P_k - k P_{k-1}, stable on [-1, 1].
    """
    cols = [torch.ones_like(u)]
    if degree >= 1:
        cols.append(u)
    for k in range(1, degree):
        cols.append(((2 * k + 1) * u * cols[k] - k * cols[k - 1]) / (k + 1))
    p = torch.stack(cols, dim=-1)
    return p * torch.sqrt(2.0 * torch.arange(degree + 1, dtype=u.dtype, device=u.device) + 1.0)


class _Surrogate(nn.Module):
    """What both surrogates share: the batch, the rod length, and s -> normalised u."""

    def __init__(self, batch: int, length: float, components: int = 1):
        super().__init__()
        self.batch = _check_positive_int("batch", batch)
        self.length = _check_length(length)
        if components not in (1, 3):
            raise ValueError(f"components must be 1 (kappa0 in the plane) or 3 ((kappa1, kappa2, tau) in space), "
                             f"got {components!r}")
        self.components = components

    def _shape(self, n: int) -> tuple:
        """The shape of kappa0 at n positions: (B, n) in the plane, (B, n, 3) in space."""
        return (self.batch, n) if self.components == 1 else (self.batch, n, 3)

    @property
    def n_parameters(self) -> int:
        """Number of parameters of one rod."""
        return sum(p.numel() for p in self.parameters()) // self.batch

    def normalised(self, s: torch.Tensor) -> torch.Tensor:
        ref = next(self.parameters())
        s = torch.as_tensor(s, dtype=ref.dtype, device=ref.device)
        if s.ndim != 1:
            raise ValueError(f"s must have shape (N,), got {tuple(s.shape)}")
        return 2.0 * s / self.length - 1.0

    def _check_target(self, kappa_target: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ref = next(self.parameters())
        kappa_target = torch.as_tensor(kappa_target, dtype=ref.dtype, device=ref.device)
        s = torch.as_tensor(s, dtype=ref.dtype, device=ref.device)
        if kappa_target.ndim == (1 if self.components == 1 else 2):
            kappa_target = kappa_target.expand(self.batch, *kappa_target.shape)
        if s.ndim != 1 or kappa_target.shape != self._shape(s.shape[0]):
            want = "N" if self.components == 1 else "N, 3"
            raise ValueError(f"fit needs kappa_target (B={self.batch}, {want}) and s (N,), got "
                             f"{tuple(kappa_target.shape)} and {tuple(s.shape)}")
        if not torch.isfinite(kappa_target).all():
            raise ValueError("kappa_target contains non-finite values (NaN or inf)")
        return kappa_target, s


class PolynomialCurvature(_Surrogate):
    """kappa0(s) as a Legendre series of degree `degree` on u = 2 s / S - 1, one coefficient row per rod.

    Parameters: coef (B, degree + 1), zero at construction; in space (components = 3) one series a component of
    (kappa1, kappa2, tau), coef (B, 3, degree + 1), and forward gives (B, N, 3).
    """

    def __init__(self, batch: int = 1, degree: int = 14, length: float = 1.0, components: int = 1):
        super().__init__(batch, length, components)
        self.degree = _check_positive_int("degree", degree, minimum=0)
        shape = (self.batch, self.degree + 1) if components == 1 else (self.batch, 3, self.degree + 1)
        self.coef = nn.Parameter(torch.zeros(shape))

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """A random start: every coefficient N(0, 1 / (degree + 1)), so kappa0 S has unit mean square."""
        self.coef.copy_(torch.randn(self.coef.shape, generator=generator, dtype=self.coef.dtype)
                        / math.sqrt(self.degree + 1))

    def basis(self, s: torch.Tensor) -> torch.Tensor:
        """(N, degree + 1) design matrix at s (N,): d kappa0 / d coef for every rod. In space, d u0 / d coef is
        this basis on each component's own coefficients (`jacobian`)."""
        return legendre_features(self.normalised(s), self.degree)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """s (N,) -> kappa0 (B, N), or u0 (B, N, 3) in space."""
        if self.components == 3:
            return (self.coef @ self.basis(s).T).transpose(1, 2)
        return self.coef @ self.basis(s).T

    @torch.no_grad()
    def jacobian(self, s: torch.Tensor) -> torch.Tensor:
        """d kappa0 / d phi shared by every rod: (N, P) in the plane (the basis), (N, 3, 3 (degree + 1)) in space
        (block diagonal: component c reads its own series, the parameters ordered as coef (3, degree + 1))."""
        a = self.basis(s)
        if self.components == 1:
            return a
        eye = torch.eye(3, dtype=a.dtype, device=a.device)
        return (eye[None, :, :, None] * a[:, None, None, :]).reshape(a.shape[0], 3, -1)

    @torch.no_grad()
    def fit(self, kappa_target: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Least-squares coefficients of kappa_target (B, N) or (N,) at s (N,), in closed form.

        Returns the residual RMS per rod, shape (B,).
        """
        kappa_target, s = self._check_target(kappa_target, s)
        if s.shape[0] < self.degree + 1:
            raise ValueError(f"fit needs at least degree + 1 = {self.degree + 1} positions, got {s.shape[0]}")
        a = self.basis(s)
        rows = kappa_target if self.components == 1 else kappa_target.transpose(1, 2).reshape(-1, s.shape[0])
        coef = torch.linalg.lstsq(a, rows.T).solution.T
        self.coef.copy_(coef.reshape(self.coef.shape))
        return (self(s) - kappa_target).pow(2).flatten(1).mean(-1).sqrt()


def fourier_features(u: torch.Tensor, n_frequencies: int) -> torch.Tensor:
    """[u, sin(pi 2^k u), cos(pi 2^k u) for k = 0..n_frequencies - 1] at u (N,): (N, 1 + 2 n_frequencies).

    The positional encoding of NeRF (octave frequencies): an MLP on these features represents a sharp turn
    with a few units, where one on u alone needs many (the spectral bias of MLPs towards low frequencies).
    """
    if n_frequencies == 0:
        return u[:, None]
    w = math.pi * 2.0 ** torch.arange(n_frequencies, dtype=u.dtype, device=u.device)
    z = u[:, None] * w
    return torch.cat((u[:, None], torch.sin(z), torch.cos(z)), dim=1)


class MLPCurvature(_Surrogate):
    """kappa0(s) = output_scale * MLP(features(u)), u = 2 s / S - 1, `depth` hidden layers of `width` units
    with `activation`, one network per rod.

    Weights are (B, fan_in, fan_out), applied with batched matmuls, and drawn from `generator` (or torch's
    global RNG):
    - tanh, softplus, gelu, silu: like nn.Linear (uniform in +-1/sqrt(fan_in)), except the first layer,
      `first_layer_scale` times larger. Why: with the nn.Linear scale, tanh of u in [-1, 1] is nearly linear and
      the features cannot resolve a kappa0 that changes sign several times.
    - sin: SIREN's (Sitzmann et al. 2020): the first layer uniform in +-omega_0 / fan_in with omega_0 =
      `first_layer_scale`, the hidden layers in +-sqrt(6 / fan_in), so every pre-activation stays of unit
      spread and the sines neither saturate nor collapse with depth. (SIREN's omega_0 = 30 suits images; a
      rod's kappa0 on ~100 points wants a few oscillations, so the same default as tanh.)
    - the output layer: uniform in +-1/sqrt(fan_in), times `output_scale`. The design works in the rod's unit
      frame, so the output is already kappa0 S (kappa0 in units of 1/S, O(10) on the paper's targets); a scale
      of 10 lets a small learning rate grow the output faster, but at Adam's default lr 1 trains better
      (docs/results/training.md), so 1 is the default.

    The default, 1 x 32 SiLU, has 97 parameters: fewer than the paper's 101 points, which Levenberg-Marquardt
    needs. SiLU, not tanh: trained from scratch with Adam it reaches the floor on more targets (same
    page). fourier: 0 for the network of u alone, or F octaves of Fourier features (`fourier_features`) for
    sharp turns.
    """

    def __init__(self, batch: int = 1, width: int = 32, depth: int = 1, activation: str = "silu",
                 length: float = 1.0, first_layer_scale: float = 3.0, output_scale: float = 1.0, fourier: int = 0,
                 generator: torch.Generator | None = None, components: int = 1):
        super().__init__(batch, length, components)
        self.width = _check_positive_int("width", width)
        self.depth = _check_positive_int("depth", depth)
        self.fourier = _check_positive_int("fourier", fourier, minimum=0)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        for name, value in (("first_layer_scale", first_layer_scale), ("output_scale", output_scale)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.activation = activation
        self.first_layer_scale, self.output_scale = float(first_layer_scale), float(output_scale)
        sizes = [1 + 2 * self.fourier] + [width] * depth + [components]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            self.weights.append(nn.Parameter(torch.empty(self.batch, fan_in, fan_out)))
            self.biases.append(nn.Parameter(torch.empty(self.batch, 1, fan_out)))
        self.reset_parameters(generator)

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Draw every rod's weights afresh (the rules in the class docstring), each rod its own draw."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            fan_in = w.shape[1]
            if i == last:
                bound = 1.0 / math.sqrt(fan_in)
            elif self.activation == "sin":
                bound = self.first_layer_scale / fan_in if i == 0 else math.sqrt(6.0 / fan_in)
            else:
                bound = (self.first_layer_scale if i == 0 else 1.0) / math.sqrt(fan_in)
            bias_bound = bound if self.activation != "sin" or i == last else 1.0 / math.sqrt(fan_in)
            w.copy_((torch.rand(w.shape, generator=generator, dtype=w.dtype) * 2 - 1) * bound)
            b.copy_((torch.rand(b.shape, generator=generator, dtype=b.dtype) * 2 - 1) * bias_bound)

    def features(self, s: torch.Tensor) -> torch.Tensor:
        """The network's input at s (N,): (B, N, 1 + 2 fourier)."""
        f = fourier_features(self.normalised(s), self.fourier)
        return f[None].expand(self.batch, -1, -1)

    def hidden(self, s: torch.Tensor) -> torch.Tensor:
        """Last hidden layer's features at s (N,): (B, N, width)."""
        act = ACTIVATIONS[self.activation]
        h = self.features(s)
        for w, b in zip(list(self.weights)[:-1], list(self.biases)[:-1]):
            h = act(torch.baddbmm(b, h, w))
        return h

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """s (N,) -> kappa0 (B, N), or u0 (B, N, 3) in space (three heads on one trunk)."""
        out = self.output_scale * torch.baddbmm(self.biases[-1], self.hidden(s), self.weights[-1])
        return out[..., 0] if self.components == 1 else out

    @torch.no_grad()
    def jacobian(self, s: torch.Tensor) -> torch.Tensor:
        """d kappa0(s_j) / d phi of every rod: (B, N, P), columns in the order of `parameters()` (the weights
        of every layer, then the biases), by backpropagation per position in closed form (no autograd loop).
        In space, (B, N, 3, P): one such backpropagation per head."""
        if self.components == 3:
            return torch.stack([self._jacobian(s, c) for c in range(3)], 2)
        return self._jacobian(s, 0)

    def _jacobian(self, s: torch.Tensor, head: int) -> torch.Tensor:
        """d (output head) / d phi (B, N, P)."""
        act = ACTIVATIONS[self.activation]
        a = [self.features(s)]
        zs = []
        for w, b in zip(list(self.weights)[:-1], list(self.biases)[:-1]):
            zs.append(torch.baddbmm(b, a[-1], w))
            a.append(act(zs[-1]))
        # delta_l = d out / d z_l per position: (B, N, width)
        delta = [None] * len(zs)
        upstream = self.weights[-1][:, None, :, head]  # (B, 1, width): d out / d a_L
        for layer in reversed(range(len(zs))):
            delta[layer] = upstream * _activation_derivative(self.activation, zs[layer])
            if layer:
                upstream = delta[layer] @ self.weights[layer].transpose(1, 2)
        b, n = a[0].shape[:2]
        dw = [(a[layer][..., :, None] * delta[layer][..., None, :]).reshape(b, n, -1) for layer in range(len(zs))]
        one_hot = torch.zeros(self.components, dtype=a[0].dtype, device=a[0].device)
        one_hot[head] = 1.0
        dw.append((a[-1][..., :, None] * one_hot).reshape(b, n, -1))  # output layer weights (width, components)
        db = [d for d in delta] + [one_hot.expand(b, n, -1)]
        return self.output_scale * torch.cat(dw + db, -1)

    def fit(self, kappa_target: torch.Tensor, s: torch.Tensor, steps: int = 200, lr: float = 1e-3,
            ridge: float = 1e-8) -> torch.Tensor:
        """Least-squares regression onto kappa_target (B, N) or (N,) at s (N,).

        First the output layer alone in closed form, the hidden layers taken as random features (ridge
        `ridge` relative to the mean feature energy: without it the output weights reach ~1e6 and every later
        gradient step is badly scaled). Then `steps` Adam steps and an L-BFGS polish on all weights, keeping
        the best iterate. Returns the residual RMS per rod, shape (B,).
        """
        kappa_target, s = self._check_target(kappa_target, s)
        flat = kappa_target.reshape(self.batch, s.shape[0], -1)  # (B, N, components)
        scale = flat.abs().amax((1, 2)).clamp(min=1.0).reshape(-1, *[1] * (kappa_target.ndim - 1))
        with torch.no_grad():
            h = self.hidden(s)
            feats = torch.cat((h, torch.ones_like(h[..., :1])), dim=-1)
            gram = feats.transpose(1, 2) @ feats
            lam = ridge * gram.diagonal(dim1=1, dim2=2).mean(-1)[:, None, None]
            eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
            sol = torch.linalg.solve(gram + lam * eye, feats.transpose(1, 2) @ flat)
            sol = sol / self.output_scale
            self.weights[-1].copy_(sol[:, :-1])
            self.biases[-1].copy_(sol[:, -1:])

        def loss_fn():
            return ((self(s) - kappa_target) / scale).pow(2).flatten(1).mean(-1).sum()

        best = [float(loss_fn().detach()), [p.detach().clone() for p in self.parameters()]]

        def keep_best(loss):
            if float(loss) < best[0]:
                best[0], best[1] = float(loss), [p.detach().clone() for p in self.parameters()]

        opt = torch.optim.Adam(self.parameters(), lr=lr)
        for _ in range(steps):
            opt.zero_grad()
            loss = loss_fn()
            keep_best(loss.detach())
            loss.backward()
            opt.step()
        lbfgs = torch.optim.LBFGS(self.parameters(), max_iter=100, line_search_fn="strong_wolfe")

        def closure():
            lbfgs.zero_grad()
            loss = loss_fn()
            loss.backward()
            return loss

        lbfgs.step(closure)
        with torch.no_grad():
            keep_best(loss_fn())
            for p, b in zip(self.parameters(), best[1]):
                p.copy_(b)
            return (self(s) - kappa_target).pow(2).flatten(1).mean(-1).sqrt()


SURROGATES = {"poly": PolynomialCurvature, "mlp": MLPCurvature}


def make_surrogate(name: str, **params) -> _Surrogate:
    """A surrogate by name ("poly" or "mlp") with its constructor's parameters."""
    if name not in SURROGATES:
        raise ValueError(f"unknown surrogate {name!r}; expected one of {sorted(SURROGATES)}")
    return SURROGATES[name](**params)


__all__ = ["MLPCurvature", "PolynomialCurvature", "SURROGATES", "fourier_features", "legendre_features",
           "make_surrogate"]
