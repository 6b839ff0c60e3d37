"""drift: simulation-aided reinforcement learning for autonomous drifting.

A reproducible implementation of Cutler & How, "Autonomous Drifting using
Simulation-Aided Reinforcement Learning" (ICRA 2016), with a lab for comparing
vehicle models with measured logs.
"""

__version__ = "0.1.0"

# One BLAS/OpenMP thread, set before numpy loads its BLAS: a result's bits depend on the
# thread count (a threaded reduction adds in another order), and the stored results and their
# canaries are computed with one, so ``python -m drift`` and a bare ``pytest`` give the bits
# ``make`` gives; worker processes and notebook kernels inherit the setting. Parallelism comes
# from processes (drift.parallel) and DRIFT_THREADS. threadpoolctl, which could also change a
# BLAS already loaded, is not among the pinned dependencies, so a program that imports numpy
# before drift keeps the thread count numpy started with (its workers get one).
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS")


def _one_blas_thread() -> None:
    import os

    for name in BLAS_THREAD_VARS:
        os.environ[name] = "1"


_one_blas_thread()
