import numpy as np
import pytest

REFERENCE = "../shared/reference/trajectories.npz"


@pytest.fixture(scope="session")
def reference_set():
    """The shared reference trajectories (x0, u, xf at 1e-12, odeint's answer)."""
    from pathlib import Path

    here = Path(__file__).resolve().parent.parent
    for cand in (here / REFERENCE, here.parent / "shared" / "reference" / "trajectories.npz"):
        if cand.exists():
            d = np.load(cand, allow_pickle=False)
            return {k: d[k] for k in d.files}
    pytest.skip("shared/reference/trajectories.npz not found beside the repository")


def box_samples(n, seed=0):
    import moth_ocp as mo

    rng = np.random.default_rng(seed)
    r = mo.SamplingRanges()
    lo, hi = r.state_bounds()
    x0 = rng.uniform(lo, hi, (n, 8))
    lo, hi = r.control_bounds()
    u = rng.uniform(lo, hi, (n, 3))
    return x0, u
