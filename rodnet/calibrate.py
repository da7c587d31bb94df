"""Calibrate the material group eta from a rod of known natural shape that hangs under its own weight.

The method, its stopping rules and the measured recovery and coverage are in docs/calibration.md.

The measurement: points (or a photo) of a rod clamped at one end, whose natural curvature kappa0(s) is known
(straight by default, or a rod you designed and made). The unknowns: eta = rho*A*g/(E*I) (docs/physics.md
§1.2), and, when asked or not known, the clamp angle theta0, the rod length L and the clamp position. They are
estimated by least squares through the same forward model the designs use (`rodnet.solve`), and reported with a
standard error and a 95 % interval from the Gauss-Newton covariance, sigma estimated from the residuals.

The model in scaled form. A rod of length L with eta and kappa0(s) hangs in L * G(s / L), where G is the shape of
a unit rod with eta L^3 and natural curvature L kappa0(L u) (docs/physics.md §1.2: eta L^3 is the only group).
Every rod is therefore solved on u in [0, 1], so rods of different lengths share one batch, and the length is a
parameter like the others. Its derivative has three parts: the scale L itself, eta L^3, and the resampled
kappa0.

The fit. Levenberg-Marquardt on p = (log eta, theta0, log L, x0, y0), the free ones only:
- the points' positions along the rod are known ("fixed": exact arc lengths and a known length), or unknowns
  that are eliminated ("project"): after every solve each point moves to its foot on the deformed rod
  (`rodnet.gradients.project_feet`, docs/physics.md §5.4), and only its normal residual is kept; at a foot the
  tangential residual and its derivative with respect to the station vanish (variable projection). The first
  point is the clamp (s = 0) and, when the length is estimated, the last is the free end (s = L); both keep
  their two components, which fix the clamp position and the length.
- d Gamma / d(eta, theta0, kappa0) come from autograd through the shooting's implicit step
  (`rodnet.sensitivity.parameter_jacobian`); tests compare them with finite differences.
- Start: the length and clamp angle of an orthogonal-distance spline fit (`rodnet.targets.fit_target`) and
  eta from the direct statics of docs/physics.md §3.1 on that fit: theta' - kappa0 = eta M(s), with
  M(s) = -int_s^L (L - t) cos theta dt, solved for eta by least squares.

Why the clamp position is estimated by default: the points' frame has its origin at the clamp that the
loader estimated (`rodnet.targets.from_points`), itself an estimate carrying the noise of the points near
the clamp. Anchoring the rod there puts that noise into every residual, an error correlated across all
points: it biases eta by about as much as the whole standard error, and the 95 % interval no longer covers
the truth 95 % of the time. Two more unknowns cost little.

Lack of fit (`lack_of_fit`): a fit whose residuals are well above the data's own noise (the smooth fit's
sigma), or trend over a stretch of the rod, is not converged, whatever the optimiser's stop says: the
model (theta0, the natural shape, the loads) does not describe the data.

The covariance. C = sigma^2 (J^T J)^-1 with sigma^2 = rss / (m - p), m residuals (two per fixed point, one per
projected point, two per pinned end) and p free parameters; the interval for eta is exp(log eta +- t se),
t the Student quantile with m - p degrees of freedom, so it is always positive.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from scipy.integrate import cumulative_trapezoid

from .gradients import hermite_curve, project_feet
from .io_kappa import read_natural_curvature
from .scene import STANDARD_GRAVITY, Scene
from .sensitivity import parameter_jacobian
from .shooting import Solution, SolverOptions, default_segments, solve
from .targets import Target, check_order, check_points, fit_curve, from_points
from .targets.curvefit import default_knots, fit_target
from .targets.frame import Frame, frame_of
from .threads import one_blas_thread

PARAMETERS = ("log_eta", "theta0", "log_length", "x0", "y0")
PLACEMENTS = ("auto", "fixed", "project")
OFFSET_TOL = 1e-3  # stop once the Gauss-Newton step moves the fit by this many noise levels (relative offset)
MODEL_PRECISION = 1e-9  # relative to L: residuals this small are the forward solve's own error (RK4, shooting tol)
START_KNOTS = 16  # knot intervals of the spline fit that gives the start
MAX_STEP = np.array([1.0, 0.3, 0.1, np.inf, np.inf])  # caps on one step: log eta, theta0 (rad), log L


@dataclass
class CalibrationResult:
    """The estimate of eta for one measured rod, and how it was found.

    Lengths are in the target's units (metres when the target is), eta in 1/unit^3. Arrays: s (N,) the nodes
    over [0, L], x, y (N,) the fitted hanging rod, kappa0 (N,) its natural curvature; s_points (n,) each point's
    station, fitted_points (n, 2) the rod there, residuals (n, 2) measured minus fitted. covariance (p, p) is over
    `parameters` (free ones of PARAMETERS, logs for eta and L).
    """

    eta: float
    eta_stderr: float
    eta_ci95: tuple[float, float]
    sigma_estimated: float
    converged: bool
    eta_L3: float
    eta_L3_stderr: float
    length: float
    length_stderr: float | None
    length_source: str
    theta0: float
    theta0_stderr: float | None
    theta0_source: str
    origin: tuple[float, float]
    parameters: tuple[str, ...]
    covariance: np.ndarray
    rss: float
    dof: int
    n_points: int
    placement: str
    stop_reason: str
    iterations: int
    wall_time_s: float
    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    kappa0: np.ndarray
    s_points: np.ndarray
    fitted_points: np.ndarray
    residuals: np.ndarray
    points: np.ndarray
    history: dict = field(default_factory=dict)
    message: str = ""

    def youngs_modulus(self, density: float, radius: float | None = None, area: float | None = None,
                       second_moment: float | None = None, g: float = STANDARD_GRAVITY) -> dict:
        """E (Pa) with its standard error and 95 % interval: `youngs_modulus_from_eta` on this eta.

        Only meaningful when the target is in metres (eta in 1/m^3)."""
        e = youngs_modulus_from_eta(self.eta, density, radius, area, second_moment, g)
        lo, hi = self.eta_ci95
        return dict(youngs_modulus=e, youngs_modulus_stderr=e * self.eta_stderr / self.eta,
                    youngs_modulus_ci95=[e * self.eta / hi, e * self.eta / lo])

    def summary(self) -> dict:
        """The scalar fields as plain Python values (metrics.json)."""
        return dict(eta=self.eta, eta_stderr=self.eta_stderr, eta_ci95=list(self.eta_ci95),
                    sigma_estimated=self.sigma_estimated, converged=self.converged, eta_L3=self.eta_L3,
                    eta_L3_stderr=self.eta_L3_stderr, length=self.length, length_stderr=self.length_stderr,
                    length_source=self.length_source, theta0=self.theta0, theta0_stderr=self.theta0_stderr,
                    theta0_source=self.theta0_source, origin=list(self.origin), parameters=list(self.parameters),
                    rss=self.rss, dof=self.dof, n_points=self.n_points, placement=self.placement,
                    stop_reason=self.stop_reason, iterations=self.iterations, wall_time_s=self.wall_time_s,
                    message=self.message)


def youngs_modulus_from_eta(eta: float, density: float, radius: float | None = None, area: float | None = None,
                            second_moment: float | None = None, g: float = STANDARD_GRAVITY) -> float:
    """E = rho*A*g / (eta*I) in Pa, the reverse of `rodnet.eta_from_si` (docs/physics.md §1.2).

    Give `radius` (solid round section: A = pi r^2, I = pi r^4 / 4) or both `area` and `second_moment`, in SI
    units; eta in 1/m^3.
    """
    for name, value in (("eta", eta), ("density", density), ("g", g)):
        _positive(name, value)
    if radius is not None:
        _positive("radius", radius)
        area, second_moment = math.pi * radius**2, math.pi * radius**4 / 4.0
    if area is None or second_moment is None:
        raise ValueError("give either radius, or both area and second_moment")
    _positive("area", area)
    _positive("second_moment", second_moment)
    return density * area * g / (eta * second_moment)


def _positive(name: str, value) -> None:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


# -- inputs ------------------------------------------------------------------------------------------------

def natural_curvature(natural) -> Callable[[np.ndarray], np.ndarray] | None:
    """kappa0 as a function of s (numpy (M,) -> (M,)), or None for a straight rod.

    natural: None (straight), a callable of s, or the path of a CSV with columns s,kappa0
    (`rodnet.read_natural_curvature`; it must cover the rod's [0, L]).
    """
    if natural is None:
        return None
    if isinstance(natural, (str, Path)):
        path = Path(natural)
        if not path.is_file():
            raise ValueError(f"cannot read natural-curvature file {str(path)!r}: no such file")
        read_natural_curvature(path, np.zeros(1))  # fail now, with the reader's message, on a bad file

        def from_csv(s: np.ndarray) -> np.ndarray:
            return read_natural_curvature(path, np.asarray(s, dtype=np.float64))

        return from_csv
    if callable(natural):
        return natural
    raise ValueError(f"natural must be None, a callable of s or a CSV path (columns s,kappa0), got "
                     f"{type(natural).__name__}")


def _as_target(target) -> Target:
    if isinstance(target, Target):
        return target
    pts, _ = check_points(target, name="points")
    check_order(pts, name="points")
    return from_points(pts, units="physical")  # the clamp and theta0 estimated; the result in these coordinates


@dataclass
class _Spec:
    """One rod to calibrate, with what is known about it."""

    target: Target
    natural: Callable | None
    length: float | None  # known length, or None (estimated)
    theta0: float  # known clamp angle, or the start when estimated
    fit_theta0: bool
    placement: str
    eta_guess: float | None


def _spec(target, natural, length, theta0, fit_theta0, placement, eta_guess) -> _Spec:
    tg = _as_target(target)
    if length is not None:
        _positive("length", length)
    known_length = float(length) if length is not None else (tg.length if tg.length_known else None)
    if theta0 is not None and not (isinstance(theta0, (int, float)) and math.isfinite(theta0)):
        raise ValueError(f"theta0 must be a finite angle (rad) or None, got {theta0!r}")
    fit_th = (theta0 is None and not tg.theta0_known) if fit_theta0 is None else bool(fit_theta0)
    th = float(theta0) if theta0 is not None else float(tg.theta0)
    if placement not in PLACEMENTS:
        raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")
    if placement == "auto":
        placement = "fixed" if (known_length is not None and not tg.s_is_chord) else "project"
    if placement == "fixed" and float(tg.s[-1]) > (known_length or tg.s[-1]) * (1 + 1e-9):
        raise ValueError(f"placement='fixed' needs the points' s within the rod's length {known_length}, "
                         f"got s up to {float(tg.s[-1])}")
    if eta_guess is not None:
        _positive("eta_guess", eta_guess)
    return _Spec(tg, natural_curvature(natural), known_length, th, fit_th, placement, eta_guess)


# -- the start ---------------------------------------------------------------------------------------------

def _direct_eta(theta: np.ndarray, dtheta: np.ndarray, kappa: np.ndarray, s: np.ndarray) -> float:
    """eta from theta' - kappa0 = eta M(s), M(s) = -int_s^L (L - t) cos theta dt (docs/physics.md §3.1)."""
    length = s[-1]
    lever = cumulative_trapezoid((length - s) * np.cos(theta), s, initial=0.0)
    moment = -(lever[-1] - lever)
    denom = float(moment @ moment)
    return float(moment @ (dtheta - kappa)) / denom if denom > 0 else float("nan")


def _start(spec: _Spec, fit_origin: bool, n_nodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start parameters (5,), stations u (n,) in [0, 1] and a guess of the hanging shape theta(u) (N,)."""
    tg = spec.target
    pts = tg.points - tg.points[0]
    # a coarse spline is enough for a start, and ten times cheaper than the fit a design reads data with
    fit = fit_curve(pts, s=tg.s - tg.s[0], length=spec.length, theta0=None if spec.fit_theta0 else spec.theta0,
                    sigma=tg.sigma if tg.sigma else None, knots=min(START_KNOTS, default_knots(tg.n)))
    length = spec.length if spec.length is not None else fit.length
    theta0 = fit.theta0 if spec.fit_theta0 else spec.theta0
    eta = spec.eta_guess
    if eta is None:
        s = np.linspace(0.0, length, 401)
        kappa = np.zeros_like(s) if spec.natural is None else np.asarray(spec.natural(s), dtype=np.float64)
        eta = _direct_eta(fit.theta(s), fit.theta(s, 1), kappa, s)
        if not (math.isfinite(eta) and eta > 1e-3 / length**3):  # no sag to read: start at eta L^3 = 1
            eta = 1.0 / length**3
    origin = tg.points[0] if fit_origin else np.zeros(2)
    x = np.array([math.log(eta), theta0, math.log(length), origin[0], origin[1]])
    u = tg.s / length if spec.placement == "fixed" else fit.stations / length
    theta = fit.theta(np.linspace(0.0, fit.length, n_nodes))
    return x, np.clip(u, 0.0, 1.0), theta - theta[0] + theta0


# -- the batched least squares ------------------------------------------------------------------------------

class _Group:
    """B rods with the same number of points, placement and free parameters, fitted in one batch.

    Every method works on a subset idx (R,) of the rods: x (R, 5), and a `Solution` of those R rods.
    """

    def __init__(self, specs: list[_Spec], free: np.ndarray, n_nodes: int, options: SolverOptions | None,
                 eta_bounds):
        self.specs, self.free = specs, free
        self.b, self.n = len(specs), specs[0].target.n
        self.fixed = specs[0].placement == "fixed"
        self.fit_length = bool(free[2])
        self.u_nodes = np.linspace(0.0, 1.0, n_nodes)
        self.options = options or SolverOptions()
        self.own_segments = self.options.segments is None
        self.points = torch.as_tensor(np.stack([sp.target.points for sp in specs]))
        self.s_fixed = torch.as_tensor(np.stack([sp.target.s for sp in specs]))
        self.curved = any(sp.natural is not None for sp in specs)
        self.log_bounds = None if eta_bounds is None else (math.log(eta_bounds[0]), math.log(eta_bounds[1]))

    def segments_for(self, x: torch.Tensor) -> bool:
        """Fix the shooting segments for the softest rod in x, with room to spare, so that every solve of a
        subset shares one layout. True when they changed (solutions with the old layout must be redone)."""
        if not self.own_segments:
            return False
        eta_hat = float(torch.exp(x[:, 0] + 3 * x[:, 2]).max())
        k = self.options.segments
        if k is None or default_segments(eta_hat, 1.0, len(self.u_nodes) - 1, self.b, self.options.method) > k:
            k_new = default_segments(4 * eta_hat, 1.0, len(self.u_nodes) - 1, self.b, self.options.method)
            self.options = replace(self.options, segments=k_new)
            return k is not None
        return False

    # the model
    def kappa_hat(self, x: torch.Tensor, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Scaled natural curvature L kappa0(L u) (R, N), and its derivative in log L (None when not needed)."""
        lengths = torch.exp(x[:, 2]).numpy()
        kap = np.zeros((len(idx), len(self.u_nodes)))
        direction = np.zeros_like(kap)
        for row, (i, big_l) in enumerate(zip(idx.tolist(), lengths)):
            natural = self.specs[i].natural
            if natural is None:
                continue
            fine = np.linspace(0.0, big_l, 4 * (len(self.u_nodes) - 1) + 1)
            k_fine = np.asarray(natural(fine), dtype=np.float64)
            kap[row] = big_l * k_fine[::4]
            if self.fit_length:
                dk = np.gradient(k_fine, fine, edge_order=2)[::4]
                direction[row] = big_l * k_fine[::4] + big_l**2 * self.u_nodes * dk
        return torch.as_tensor(kap), (torch.as_tensor(direction) if self.curved and self.fit_length else None)

    def scene(self, x: torch.Tensor) -> Scene:
        return Scene(eta=torch.exp(x[:, 0] + 3 * x[:, 2]), theta0=x[:, 1].clone(), length=1.0)

    def solve(self, x: torch.Tensor, idx: torch.Tensor, init: Solution | None) -> Solution:
        return solve(self.kappa_hat(x, idx)[0], self.scene(x), options=self.options, init=init)

    def stations(self, x: torch.Tensor, idx: torch.Tensor, sol: Solution, u: torch.Tensor) -> torch.Tensor:
        lengths = torch.exp(x[:, 2])[:, None]
        if self.fixed:
            return (self.s_fixed[idx] / lengths).clamp(0.0, 1.0)
        scaled = (self.points[idx] - x[:, None, 3:5]) / lengths[..., None]
        u = project_feet(sol, self.scene(x).eta, scaled, u).clone()
        u[:, 0] = 0.0
        if self.fit_length:
            u[:, -1] = 1.0
        return u

    def _rows(self, full: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        """Residual rows from per-point 2-vectors full (R, n, 2) or (R, n, 2, p): both components where a point
        is fixed or pinned, the normal component (normal (R, n, 2)) where it is projected."""
        if self.fixed:
            return full.flatten(1, 2)
        proj = ((normal if full.ndim == 3 else normal[..., None]) * full).sum(2)
        last = full[:, -1] if self.fit_length else proj[:, -1:]
        return torch.cat((full[:, 0], proj[:, 1:-1], last), 1)

    def residuals(self, x: torch.Tensor, idx: torch.Tensor, sol: Solution, u: torch.Tensor):
        """Measured minus model: the residual vector (R, m), the model points (R, n, 2), the normals (R, n, 2)."""
        lengths = torch.exp(x[:, 2])[:, None, None]
        hat = hermite_curve(1.0 / (len(self.u_nodes) - 1), sol.x, sol.y, sol.theta, u)
        model = x[:, None, 3:5] + lengths * hat
        tangent = _unit_tangent(sol, u)
        normal = torch.stack((-tangent[..., 1], tangent[..., 0]), -1)
        return self._rows(self.points[idx] - model, normal), model, normal

    def jacobian(self, x: torch.Tensor, idx: torch.Tensor, sol: Solution, u: torch.Tensor,
                 normal: torch.Tensor) -> torch.Tensor:
        """d residual / d free parameters, (R, m, p)."""
        kap, direction = self.kappa_hat(x, idx)
        scene = self.scene(x)
        wrt = ("eta",) + (("theta0",) if self.free[1] else ()) + (("kappa",) if direction is not None else ())
        hat, d = parameter_jacobian(kap, scene, u, sol, direction, self.options, wrt=wrt)
        big_l = torch.exp(x[:, 2])[:, None, None]
        eta_hat = scene.eta[:, None, None]
        cols = torch.zeros(len(idx), self.n, 2, 5, dtype=hat.dtype)
        cols[..., 0] = big_l * eta_hat * d[..., 0]
        cols[..., 1] = big_l * d[..., 1]
        cols[..., 2] = big_l * hat + 3 * big_l * eta_hat * d[..., 0] + big_l * d[..., 2]
        if self.fixed:  # u = s / L moves with L
            cols[..., 2] -= big_l * u[..., None] * _unit_tangent(sol, u)
        cols[..., 0, 3] = 1.0
        cols[..., 1, 4] = 1.0
        return -self._rows(cols[..., self.free], normal)


def _unit_tangent(sol: Solution, u: torch.Tensor) -> torch.Tensor:
    """d Gamma / ds (R, n, 2) of the Hermite curve `hermite_curve` reads at u (R, n), normalised."""
    n = sol.x.shape[1]
    h = 1.0 / (n - 1)
    j = torch.floor(u / h).long().clamp(0, n - 2)
    w = u / h - j
    d00, d10, d01, d11 = 6 * w**2 - 6 * w, 3 * w**2 - 4 * w + 1, 6 * w - 6 * w**2, 3 * w**2 - 2 * w
    th0, th1 = torch.gather(sol.theta, 1, j), torch.gather(sol.theta, 1, j + 1)
    tan = torch.stack(tuple((d00 * torch.gather(v, 1, j) + d01 * torch.gather(v, 1, j + 1)) / h
                            + d10 * f(th0) + d11 * f(th1) for v, f in ((sol.x, torch.cos), (sol.y, torch.sin))), -1)
    return tan / tan.norm(dim=-1, keepdim=True)


def _take(sol: Solution, idx: torch.Tensor) -> Solution:
    """The rods idx of a batched Solution."""
    b = sol.theta.shape[0]
    return Solution(**{k: v[idx] if isinstance(v, torch.Tensor) and v.ndim and v.shape[0] == b and k != "s" else v
                       for k, v in vars(sol).items()})


def _put(sol: Solution, idx: torch.Tensor, sub: Solution) -> Solution:
    """sol with the rods idx replaced by those of sub (the same shooting layout)."""
    b = sol.theta.shape[0]
    out = {}
    for k, v in vars(sol).items():
        if isinstance(v, torch.Tensor) and v.ndim and v.shape[0] == b and k != "s":
            v = v.clone()
            v[idx] = getattr(sub, k)
        out[k] = v
    return Solution(**out)


@dataclass
class _State:
    """The current fit of every rod: parameters (B, 5), solution, stations (B, n), residuals (B, m), rss (B,),
    model points and normals (B, n, 2), Jacobian (B, m, p)."""

    x: torch.Tensor
    sol: Solution
    u: torch.Tensor
    r: torch.Tensor
    rss: torch.Tensor
    model: torch.Tensor
    normal: torch.Tensor
    jac: torch.Tensor | None = None

    def update(self, idx: torch.Tensor, **rows) -> None:
        for k, v in rows.items():
            if k == "sol":
                self.sol = _put(self.sol, idx, v)
            else:
                getattr(self, k)[idx] = v


def _fit_group(group: _Group, x0: np.ndarray, u0: np.ndarray, theta0: np.ndarray, max_iter: int,
               callback) -> dict:
    b, free = group.b, group.free
    x = torch.as_tensor(x0)
    every = torch.arange(b)
    group.segments_for(x)
    # Newton from the measured shape: the equilibrium the rod was seen in (continuation where that fails)
    sol = group.solve(x, every, torch.as_tensor(theta0))
    if not bool(sol.converged.all()):
        bad = (~sol.converged).nonzero().flatten().tolist()
        raise RuntimeError(f"calibrate: the forward solve at the start did not converge for rods {bad}")
    u = group.stations(x, every, sol, torch.as_tensor(u0))
    r, model, normal = group.residuals(x, every, sol, u)
    st = _State(x.clone(), sol, u, r, r.square().sum(1), model, normal)
    st.jac = group.jacobian(st.x, every, sol, u, normal)
    lam = torch.full((b,), 1e-3, dtype=torch.float64)
    done = torch.zeros(b, dtype=torch.bool)
    reason = ["max_iter"] * b
    iters = torch.zeros(b, dtype=torch.long)
    history = dict(iteration=[0], eta=[torch.exp(x[:, 0]).tolist()], rss=[st.rss.tolist()],
                   offset=[[float("nan")] * b])
    caps = torch.as_tensor(MAX_STEP[free])
    positional = torch.as_tensor(np.arange(5)[free] >= 3)
    m, p = st.jac.shape[1:]
    offset = torch.full((b,), float("inf"), dtype=torch.float64)
    for it in range(1, max_iter + 1):
        a = st.jac.transpose(1, 2) @ st.jac
        grad = st.jac.transpose(1, 2) @ st.r[..., None]
        diag = torch.diagonal(a, dim1=1, dim2=2)
        ridge = torch.diag_embed(1e-15 * diag.amax(-1, keepdim=True).expand_as(diag))
        # Bates and Watts' relative offset: the Gauss-Newton step's share of the residual, against the noise
        gn = torch.linalg.solve(a + ridge, grad)
        floor = (MODEL_PRECISION * torch.exp(st.x[:, 2])) ** 2  # the forward solve's own precision
        offset = torch.sqrt((grad * gn).sum((1, 2)).clamp(min=0.0) / p / torch.maximum(st.rss / (m - p), floor))
        for i in (~done & (offset <= OFFSET_TOL)).nonzero().flatten().tolist():
            done[i], reason[i] = True, "offset"
        for i in (~done & (st.rss / (m - p) <= floor)).nonzero().flatten().tolist():
            done[i], reason[i] = True, "precision"  # as close as the forward model can tell
        idx = (~done).nonzero().flatten()
        if not len(idx):
            break
        step = -torch.linalg.solve(a[idx] + torch.diag_embed(lam[idx, None] * diag[idx]) + ridge[idx],
                                   grad[idx])[..., 0]
        step = step * (caps / step.abs().clamp(min=1e-300)).clamp(max=1.0).amin(-1, keepdim=True)
        trial_x = st.x[idx].clone()
        trial_x[:, torch.as_tensor(free)] += step
        if group.log_bounds is not None:
            trial_x[:, 0] = trial_x[:, 0].clamp(*group.log_bounds)
        if group.segments_for(torch.cat((st.x, trial_x))):  # a softer rod: every solve gets more segments
            st.sol = group.solve(st.x, every, st.sol)
        trial_sol = group.solve(trial_x, idx, _take(st.sol, idx))
        trial_u = group.stations(trial_x, idx, trial_sol, st.u[idx])
        trial_r, trial_model, trial_normal = group.residuals(trial_x, idx, trial_sol, trial_u)
        trial_rss = trial_r.square().sum(1)
        ok = trial_sol.converged & torch.isfinite(trial_rss) & (trial_rss < st.rss[idx])
        iters[idx] += 1
        if ok.any():
            acc = idx[ok]
            st.update(acc, x=trial_x[ok], sol=_take(trial_sol, ok.nonzero().flatten()), u=trial_u[ok],
                      r=trial_r[ok], rss=trial_rss[ok], model=trial_model[ok], normal=trial_normal[ok])
            # a step well inside the noise leaves the Jacobian as it was, to within that step
            fresh = acc[offset[acc] > 0.1]
            if len(fresh):
                st.jac[fresh] = group.jacobian(st.x[fresh], fresh, _take(st.sol, fresh), st.u[fresh],
                                               st.normal[fresh])
            lengths = torch.exp(trial_x[ok, 2])
            size = torch.where(positional, step[ok].abs() / lengths[:, None], step[ok].abs()).amax(-1)
            for i in acc[size <= 1e-12].tolist():
                done[i], reason[i] = True, "step"
        lam[idx] = torch.where(ok, (lam[idx] / 3).clamp(min=1e-12), lam[idx] * 4)
        for i in idx[~ok & (lam[idx] > 1e8)].tolist():
            done[i], reason[i] = True, "stalled"
        history["iteration"].append(it)
        history["eta"].append(torch.exp(st.x[:, 0]).tolist())
        history["rss"].append(st.rss.tolist())
        history["offset"].append(offset.tolist())
        if callback is not None:
            callback(dict(iteration=it, eta=torch.exp(st.x[:, 0]).numpy().copy(), rss=st.rss.numpy().copy(),
                          length=torch.exp(st.x[:, 2]).numpy().copy(), theta0=st.x[:, 1].numpy().copy(),
                          lam=lam.numpy().copy(), done=done.numpy().copy()))
    return dict(state=st, jac=st.jac, reason=reason, iterations=iters, history=history, offset=offset)


def _result(group: _Group, i: int, out: dict, wall: float) -> CalibrationResult:
    from scipy.stats import t as student_t  # here, not at the top: `import rodnet` must not load scipy.stats

    state, jac = out["state"], out["jac"][i]
    free = group.free
    names = tuple(n for n, f in zip(PARAMETERS, free) if f)
    x = state.x[i].numpy()
    m, p = jac.shape
    dof = m - p
    rss = float(state.rss[i])
    sigma = math.sqrt(rss / dof)
    a = (jac.T @ jac).numpy()
    message = ""
    try:
        cond = np.linalg.cond(a)
        cov = sigma**2 * np.linalg.inv(a) if cond < 1e14 else np.full((p, p), np.nan)
        if not cond < 1e14:
            message = f"the unknowns {names} are not identifiable from these points (condition number {cond:.2g})"
    except np.linalg.LinAlgError:
        cov = np.full((p, p), np.nan)
        message = f"the unknowns {names} are not identifiable from these points (singular normal matrix)"
    var = dict(zip(names, np.diag(cov)))
    se_log = math.sqrt(var["log_eta"]) if var["log_eta"] >= 0 else float("nan")
    eta = math.exp(x[0])
    tq = float(student_t.ppf(0.975, dof))
    big_l = math.exp(x[2])
    var_l3 = var["log_eta"]
    if "log_length" in var:
        j = names.index("log_length")
        var_l3 = var["log_eta"] + 9 * var["log_length"] + 6 * cov[0, j]
    reason = out["reason"][i]
    sol = state.sol
    offset = float(out["offset"][i])
    converged = bool(sol.converged[i]) and bool(np.isfinite(cov).all()) and (
        reason in ("offset", "precision", "step") or (reason == "stalled" and offset <= 100 * OFFSET_TOL))
    if not converged and not message:
        message = {"max_iter": "the iteration limit was reached before the estimate settled",
                   "stalled": "no step lowers the residual any more, but the gradient is not zero"}.get(reason, "")
    n_nodes = len(group.u_nodes)
    kap, _ = group.kappa_hat(state.x, torch.arange(group.b))
    u = state.u[i].numpy()
    spec = group.specs[i]
    return CalibrationResult(
        eta=eta, eta_stderr=eta * se_log, eta_ci95=(eta * math.exp(-tq * se_log), eta * math.exp(tq * se_log)),
        sigma_estimated=sigma, converged=converged, eta_L3=eta * big_l**3,
        eta_L3_stderr=eta * big_l**3 * math.sqrt(max(var_l3, 0.0)), length=big_l,
        length_stderr=big_l * math.sqrt(var["log_length"]) if "log_length" in var else None,
        length_source="estimated" if group.fit_length else "given", theta0=float(x[1]),
        theta0_stderr=math.sqrt(var["theta0"]) if "theta0" in var else None,
        theta0_source="estimated" if "theta0" in var else "given", origin=(float(x[3]), float(x[4])),
        parameters=names, covariance=cov, rss=rss, dof=dof, n_points=group.n, placement=spec.placement,
        stop_reason=reason, iterations=int(out["iterations"][i]), wall_time_s=wall,
        s=np.linspace(0.0, big_l, n_nodes), x=x[3] + big_l * sol.x[i].numpy(), y=x[4] + big_l * sol.y[i].numpy(),
        kappa0=kap[i].numpy() / big_l, s_points=u * big_l, fitted_points=state.model[i].numpy(),
        residuals=spec.target.points - state.model[i].numpy(), points=spec.target.points.copy(),
        history={k: list(vals) if k == "iteration" else [v[i] for v in vals] for k, vals in out["history"].items()},
        message=message)


@one_blas_thread()
def calibrate(target, natural=None, *, length: float | None = None, theta0: float | None = None,
              fit_theta0: bool | None = None, fit_origin: bool = True, eta_guess: float | None = None,
              eta_bounds: tuple[float, float] | None = None, placement: str = "auto", n_nodes: int = 201,
              options: SolverOptions | None = None, max_iter: int = 50,
              callback: Callable[[dict], None] | None = None):
    """Estimate eta (and theta0, the length, the clamp position) from a rod of known natural shape hanging
    under gravity; see the module docstring for the model and the fit.

    Args:
        target: a `Target` (`rodnet.targets.make_target("file" | "image", path=...)`, a generator, ...), an
            (n, 2) array of points ordered from the clamp, or a list of them: a list is fitted as one batch
            (rods with the same number of points share every solve) and returns a list.
        natural: the known natural curvature: None (straight), a callable of s, or a CSV path with columns
            s,kappa0; a list gives one per target.
        length: the rod length in the target's units when known (else the target's, if it knows it, else
            estimated).
        theta0: the clamp angle (rad) when known; fit_theta0: estimate it (None: when neither theta0 nor the
            target gives it).
        fit_origin: estimate the clamp position too (see the module docstring for why this is the default).
        eta_guess: a start for eta (> 0); None: the direct statics estimate.
        eta_bounds: (low, high), both > 0: keep eta inside.
        placement: "auto" ("fixed" when the target has exact arc lengths and a known length, else "project"),
            "fixed" or "project".
        n_nodes, options: the forward solver's grid and `SolverOptions` (on the unit rod).
        max_iter: Levenberg-Marquardt iterations.
        callback: called after every iteration with a dict of arrays (iteration, eta, rss, length, theta0, lam,
            done), one entry per rod (TensorBoard, progress).

    Returns:
        `CalibrationResult` (or a list): eta, eta_stderr, eta_ci95, sigma_estimated, converged, eta_L3, ...
    """
    start = time.perf_counter()
    batch = isinstance(target, (list, tuple))
    targets = list(target) if batch else [target]
    if not targets:
        raise ValueError("target list is empty")
    naturals = list(natural) if isinstance(natural, (list, tuple)) else [natural] * len(targets)
    if len(naturals) != len(targets):
        raise ValueError(f"natural has {len(naturals)} entries for {len(targets)} targets")
    if eta_bounds is not None:
        if len(eta_bounds) != 2:
            raise ValueError(f"eta_bounds must be (low, high), got {eta_bounds!r}")
        _positive("eta_bounds low", eta_bounds[0])
        _positive("eta_bounds high", eta_bounds[1])
        if not eta_bounds[0] < eta_bounds[1]:
            raise ValueError(f"eta_bounds must have low < high, got {eta_bounds!r}")
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int) or n_nodes < 21:
        raise ValueError(f"n_nodes must be an integer >= 21, got {n_nodes!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    specs = [_spec(t, k, length, theta0, fit_theta0, placement, eta_guess) for t, k in zip(targets, naturals)]
    groups: dict[tuple, list[int]] = {}
    for i, sp in enumerate(specs):
        free = (True, sp.fit_theta0, sp.length is None, fit_origin, fit_origin)
        n_res = 2 * sp.target.n if sp.placement == "fixed" else sp.target.n + 1 + (sp.length is None)
        if n_res - sum(free) < 2:
            raise ValueError(f"target {sp.target.name!r}: {sp.target.n} points give {n_res} residuals for "
                             f"{sum(free)} unknowns; at least {sum(free) + 2} residuals are needed")
        groups.setdefault((sp.target.n, sp.placement, free), []).append(i)
    results: list[CalibrationResult | None] = [None] * len(specs)
    for (_, _, free), idx in groups.items():
        group = _Group([specs[i] for i in idx], np.array(free), n_nodes, options, eta_bounds)
        starts = [_start(specs[i], fit_origin, n_nodes) for i in idx]
        x0 = np.stack([s[0] for s in starts])
        if eta_bounds is not None:
            x0[:, 0] = np.clip(x0[:, 0], math.log(eta_bounds[0]), math.log(eta_bounds[1]))
        out = _fit_group(group, x0, np.stack([s[1] for s in starts]), np.stack([s[2] for s in starts]), max_iter,
                         callback)
        wall = time.perf_counter() - start
        for j, i in enumerate(idx):
            res = _result(group, j, out, wall)
            trace = specs[i].target.meta.get("trace") or {}
            floor = PHOTO_RESOLUTION_PX * float(trace["per_px"]) * frame_of(specs[i].target).factor \
                if "per_px" in trace else 0.0
            lack = lack_of_fit(res, fit_target(specs[i].target).sigma, floor)
            if lack and res.converged:
                res = replace(res, converged=False, message=lack)
            results[i] = _in_user_frame(res, frame_of(specs[i].target))
    return results if batch else results[0]


LACK_OF_FIT_RATIO = 1.5  # residual sigma over the smooth fit's beyond which the model does not fit the data
TREND_SIGMAS = 4.0  # a window's mean normal residual beyond this many standard errors is a trend, not noise
RESOLUTION = 1e-7  # residual sigma / L below which the misfit is the forward model's discretisation
PHOTO_RESOLUTION_PX = 0.1  # a traced photo's centreline is no truer than this (JPEG, antialiasing), in pixels


def lack_of_fit(result: CalibrationResult, sigma_data: float, floor: float = 0.0) -> str | None:
    """Why the fitted rod does not describe the data, or None.

    sigma_data: the data's own noise, the smooth fit's estimate (`fit_target`); floor: the measurement's own
    resolution when known (a traced photo's: PHOTO_RESOLUTION_PX pixels). Two tests (docs/calibration.md
    §2.6), both above the model's resolution (RESOLUTION L) and the floor: the residual sigma exceeds
    LACK_OF_FIT_RATIO x sigma_data, or the mean normal residual over a window of w = max(5, n / 10)
    consecutive points exceeds TREND_SIGMAS sigma_data / sqrt(w) (a trend, e.g. near the clamp, that the
    whole-rod RMS dilutes)."""
    floor = max(RESOLUTION * result.length, float(floor))
    sigma_data = max(float(sigma_data), floor)
    if result.sigma_estimated <= floor:
        return None
    # the clamp angle is a likely cause only when it was given: an estimated one already fits the points
    clamp = "" if getattr(result, "theta0_source", "given") == "estimated" else \
        "the clamp angle (give rod.theta0=null to estimate it), "
    causes = (f"{clamp}the natural shape (natural.path), loads other than gravity, or points that are not on the "
              "rod (a fixture traced as rod)")
    ratio = result.sigma_estimated / sigma_data
    if ratio > LACK_OF_FIT_RATIO:
        return (f"lack of fit: the residual sigma {result.sigma_estimated:.3g} is {ratio:.1f} x the data's own "
                f"noise {sigma_data:.3g} (the smooth fit's); likely causes: {causes}")
    pts, fitted = result.points, result.fitted_points
    tangent = np.gradient(fitted, axis=0)
    normal = np.stack((-tangent[:, 1], tangent[:, 0]), 1) / np.maximum(np.linalg.norm(tangent, axis=1), 1e-300)[:, None]
    r = ((pts - fitted) * normal).sum(1)
    w = max(5, len(r) // 10)
    if len(r) < 2 * w:
        return None
    means = np.convolve(r, np.ones(w) / w, mode="valid")
    k = int(np.argmax(np.abs(means)))
    if abs(means[k]) > TREND_SIGMAS * sigma_data / math.sqrt(w):
        where = (f"s = {result.s_points[k]:.4g} to {result.s_points[k + w - 1]:.4g} of {result.length:.4g}")
        return (f"lack of fit: the residuals trend by {means[k]:+.3g} on average over {w} points ({where}), "
                f"{abs(means[k]) / (sigma_data / math.sqrt(w)):.1f} standard errors of the data's noise "
                f"{sigma_data:.3g}; likely causes: {causes}")
    return None


def _in_user_frame(result: CalibrationResult, frame: Frame) -> CalibrationResult:
    """The result in the user's frame (`rodnet.targets.Frame`): positions moved back, lengths / factor, eta
    (1 / length^3) times factor^3, curvatures times factor; eta L^3 and theta0 are unchanged."""
    if frame.is_identity:
        return result
    k = frame.factor

    def opt(v):
        return None if v is None else v / k

    rod = frame.to_user(np.column_stack((result.x, result.y)))
    return replace(result, eta=result.eta * k**3, eta_stderr=result.eta_stderr * k**3,
                   eta_ci95=tuple(v * k**3 for v in result.eta_ci95), sigma_estimated=result.sigma_estimated / k,
                   length=result.length / k, length_stderr=opt(result.length_stderr),
                   origin=tuple(float(v) for v in frame.to_user(np.asarray(result.origin))),
                   rss=result.rss / k**2, s=result.s / k, x=rod[:, 0], y=rod[:, 1], kappa0=result.kappa0 * k,
                   s_points=result.s_points / k, fitted_points=frame.to_user(result.fitted_points),
                   residuals=result.residuals / k, points=frame.to_user(result.points))


__all__ = ["CalibrationResult", "PARAMETERS", "calibrate", "natural_curvature", "youngs_modulus_from_eta"]
