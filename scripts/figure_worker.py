"""Start rodnet's figure worker before this process imports torch (docs/architecture.md, "Figures").

`import rodnet` imports torch, and the worker is there to import matplotlib beside that import. So
rodnet/figures.py, which needs only the standard library, numpy and matplotlib, is loaded here by its path and
registered as `rodnet.figures`: the package, imported afterwards, finds it there, with its worker running.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path


def start() -> None:
    """Load rodnet.figures without the package and start its worker (a no-op if rodnet cannot be found here)."""
    package = importlib.util.find_spec("rodnet")  # finds the package without importing it
    if package is None or not package.submodule_search_locations or "rodnet.figures" in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(
        "rodnet.figures", Path(list(package.submodule_search_locations)[0]) / "figures.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["rodnet.figures"] = module
    spec.loader.exec_module(module)
    module.start_worker()
