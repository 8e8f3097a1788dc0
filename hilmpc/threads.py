"""One BLAS thread per process: the limit every hilmpc command and sweep worker runs under.

The models' matrices are small (a few hundred states at most; the large FE models are
sparse), so OpenBLAS's worker threads do not make them faster, they spin: a single HIL run
took the same wall time with one thread and 35 % less CPU (five channels, 0.5 s: 14.4 s wall
and 18.8 s CPU with OpenBLAS's default of a thread per core, 12.6 s and 12.2 s with one).
With two processes on two cores (a sweep's workers, the emulator beside the rig controller,
the test suite's workers) each one's spinning threads take the other's core: the HIL and
rock tests on two workers ran in 96 s with the default and in 62 s with one thread.

numpy and scipy each load their own OpenBLAS; both are loaded here before the limit is set
(threadpoolctl limits only the libraries already loaded). A thread count the user set in
the environment (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``) is
kept.
"""

from __future__ import annotations

import os

_USER_SET = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_blas_thread() -> bool:
    """Limit every loaded BLAS to one thread, unless the environment sets a count; True
    when the limit was applied."""
    if any(os.environ.get(name) for name in _USER_SET):
        return False
    import numpy  # noqa: F401  (each loads its OpenBLAS)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    return True
