"""rodnet: inverse design of the natural curvature of planar rods that hang under gravity."""

from .calibrate import CalibrationResult, calibrate
from .direct_space import SpaceInverse, direct_u0_space
from .export import export_design
from .gradients import GRADIENTS, NotConvergedError, deformed_curve
from .inverse import (
    LBFGS,
    OPTIMIZERS,
    Adam,
    AdamLBFGS,
    Callback,
    Continuation,
    DesignResult,
    DesignResults,
    GaussNewton,
    IterationRecord,
    PaperAdam,
    assess,
    design,
)
from .io_kappa import read_natural_curvature
from .scene import Gravity, Scene, TipFollowerForce, TipForce, eta_from_si
from .sensitivity import sensitivity
from .shooting import Solution, SolverOptions, solve
from .stability import reached_by_loading, stability, verify_design
from .surrogates import MLPCurvature, PolynomialCurvature

__all__ = [
    "OPTIMIZERS",
    "LBFGS",
    "Adam",
    "AdamLBFGS",
    "Callback",
    "Continuation",
    "GaussNewton",
    "IterationRecord",
    "PaperAdam",
    "assess",
    "DesignResults",
    "GRADIENTS",
    "DesignResult",
    "MLPCurvature",
    "PolynomialCurvature",
    "design",
    "NotConvergedError",
    "deformed_curve",
    "Gravity",
    "Scene",
    "Solution",
    "SolverOptions",
    "TipFollowerForce",
    "TipForce",
    "eta_from_si",
    "reached_by_loading",
    "read_natural_curvature",
    "solve",
    "stability",
    "verify_design",
    "CalibrationResult",
    "calibrate",
    "export_design",
    "SpaceInverse",
    "direct_u0_space",
    "sensitivity",
]
