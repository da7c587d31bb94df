"""`import rodnet` stays light: the heavy optional stacks load only where they are used (issue 20, §2).

Checked in a fresh interpreter, since this test session has long imported everything.
"""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("scipy.stats", "skimage", "skan", "ezdxf", "matplotlib", "sympy")


def loaded_after(code: str) -> list[str]:
    probe = f"import sys; {code}; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_import_rodnet_loads_no_statistics_image_dxf_or_plotting_stack():
    assert loaded_after("import rodnet") == []


def test_the_stacks_still_load_where_they_are_used():
    """The probe can fail: each name is seen once the function that uses it runs."""
    assert "skimage" in set(loaded_after(
        "import numpy as np; from rodnet.targets.image import trace_image; "
        "img = np.full((40, 60), 230, np.uint8); img[18:22, 5:55] = 20; trace_image(img)"))
    assert "matplotlib" in loaded_after("from rodnet.report import kappa_figure; kappa_figure([0, 1], [0, 1])")


def test_the_figure_worker_loads_neither_torch_nor_scipy():
    """The figure worker runs rodnet/figures.py alone, so it is ready while the run still imports torch."""
    from rodnet import figures

    probe = f"{figures.BOOT.replace('module.serve()', 'pass')}; print('torch' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe, figures.__file__], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]
