"""rodnet: inverse design of the natural curvature of planar rods that hang under gravity.

The names below load their modules on first use (PEP 562), so that `import rodnet` costs almost nothing and a
process that needs one part (the figure worker of `rodnet.figures`, a script's --help) does not import the rest
(docs/architecture.md).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    ".calibrate": ("CalibrationResult", "calibrate"),
    ".export": ("export_design",),
    ".gradients": ("GRADIENTS", "NotConvergedError", "deformed_curve"),
    ".inverse": ("LBFGS", "OPTIMIZERS", "Adam", "AdamLBFGS", "Callback", "Continuation", "DesignResult",
                 "DesignResults", "GaussNewton", "IterationRecord", "PaperAdam", "assess", "design"),
    ".io_kappa": ("read_natural_curvature",),
    ".scene": ("Gravity", "Scene", "TipFollowerForce", "TipForce", "eta_from_si"),
    ".sensitivity": ("sensitivity",),
    ".shooting": ("Solution", "SolverOptions", "solve"),
    ".stability": ("reached_by_loading", "stability", "verify_design"),
    ".surrogates": ("MLPCurvature", "PolynomialCurvature"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:  # a subpackage or module (rodnet.targets, ...), as an eager package would have had it
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module 'rodnet' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
