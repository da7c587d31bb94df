"""One BLAS thread while rodnet works on its small matrices.

The fits and baselines solve many small least-squares problems (tens to a few hundred unknowns) with numpy and
scipy. A multi-threaded BLAS spends longer waking its threads than computing them, and on a machine busy with
other work many times longer (docs/results/cost.md, "Many targets in one call"). The scripts set
OPENBLAS_NUM_THREADS=1 before numpy loads; a library user's numpy has long been loaded, so `one_blas_thread`
limits it at run time (threadpoolctl) and restores it on the way out.
"""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def one_blas_thread():
    """Context manager and decorator: numpy's and scipy's BLAS run one thread inside it."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
