import os

# Small dense linear algebra (3x3 solves, the GA's 1800 x 9 SVDs) runs ~3x slower with OpenBLAS's worker threads on
# the 2-core machine, and far slower while other processes load it (the threads spin-wait): one BLAS thread for the
# tests (a setting of the user's wins). It must be set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def rng():
    return np.random.default_rng(20220529)
