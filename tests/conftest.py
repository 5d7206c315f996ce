from pathlib import Path

import numpy as np
import pytest

REFERENCE = Path(__file__).resolve().parent / "data" / "reference_trajectories.npz"


@pytest.fixture(scope="session")
def reference_set():
    """The project's reference trajectories (tests/data, made by tests/data/make_reference.py)."""
    with np.load(REFERENCE, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def box_samples(n, seed=0):
    import moth_ocp as mo

    rng = np.random.default_rng(seed)
    r = mo.SamplingRanges()
    lo, hi = r.state_bounds()
    x0 = rng.uniform(lo, hi, (n, 8))
    lo, hi = r.control_bounds()
    u = rng.uniform(lo, hi, (n, 3))
    return x0, u
