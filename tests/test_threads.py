"""hilmpc.threads: one BLAS thread per process, unless the environment sets a count."""

import os
import subprocess
import sys

from tests.conftest import ROOT

CHECK = (
    "import numpy, scipy.linalg\n"
    "from hilmpc.threads import single_blas_thread\n"
    "from threadpoolctl import threadpool_info\n"
    "applied = single_blas_thread()\n"
    "blas = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
    "print(applied, len(blas), max(blas))\n")


def _run(env: dict) -> list[str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")} | env
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True,
                         cwd=ROOT, env=env, check=True)
    return out.stdout.split()


def test_every_blas_is_limited_to_one_thread():
    """numpy's and scipy's OpenBLAS (two libraries) both end at one thread."""
    applied, libraries, threads = _run({})
    assert applied == "True" and int(libraries) >= 1 and threads == "1"


def test_a_thread_count_the_user_set_is_kept():
    applied, _, threads = _run({"OPENBLAS_NUM_THREADS": "2"})
    assert applied == "False" and threads == "2"
