"""The project's own reference trajectories (tests/data/reference_trajectories.npz).

The file is committed and made by tests/data/make_reference.py (CVODES on the CasADi model and
SciPy DOP853 on an independent NumPy right-hand side, both at 1e-12).  Nothing here skips: a
missing file is a failure.
"""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import moth_ocp as mo
from moth_ocp import Status

DATA = Path(__file__).resolve().parents[1] / "data"
NPZ = DATA / "reference_trajectories.npz"
SCRIPT = DATA / "make_reference.py"


@pytest.fixture(scope="module")
def ref():
    assert NPZ.is_file(), f"{NPZ} is missing: run `python tests/data/make_reference.py`"
    with np.load(NPZ, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("moth_make_reference", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def scaled(a, b, scale):
    return float((np.abs(a - b) / scale).max())


def test_file_contents(ref):
    n, T = ref["x0"].shape[0], ref["t"].shape[0]
    assert ref["x0"].shape == (n, 8) and ref["u"].shape == (n, 3) and n >= 64
    assert ref["xs"].shape == (n, T, 8) and ref["xs_dop853"].shape == (n, T, 8)
    assert np.array_equal(ref["xs"][:, -1], ref["xf"])
    assert np.array_equal(ref["xs"][:, 0], ref["x0"])
    assert ref["t"][0] == 0.0 and ref["t"][-1] == ref["horizon_s"] == 0.02
    assert tuple(ref["state_names"]) == mo.STATE_NAMES
    assert tuple(ref["control_names"]) == mo.CONTROL_NAMES
    # made with today's defaults: Table S1 (g = 980) and the Table S3 box
    params = dict(zip(ref["param_names"].tolist(), ref["param_values"].tolist(), strict=True))
    assert params == mo.MothParams().to_dict()
    ranges = dict(zip(ref["range_names"].tolist(), map(tuple, ref["range_values"].tolist()), strict=True))
    assert mo.SamplingRanges.from_dict(ranges) == mo.SamplingRanges()
    # the two integrators agreed when the file was made
    assert ref["agreement_scaled"] <= 1e-9
    assert scaled(ref["xs"], ref["xs_dop853"], ref["state_scale"]) <= 1e-9
    assert set(ref["kind"].tolist()) == {"sampled", "corner", "slow"}


def test_inputs_are_reproducible(ref, script):
    """The script's inputs follow from its seed and the package's sampler."""
    x0, u, kind = script.make_inputs(mo.SamplingRanges())
    assert np.array_equal(x0, ref["x0"]) and np.array_equal(u, ref["u"])
    assert np.array_equal(kind, ref["kind"])


def test_reference_method(ref):
    r = mo.simulate(ref["x0"], ref["u"], method="reference", t_eval=ref["t"])
    assert np.all(r.status == Status.OK)
    assert scaled(r.xs, ref["xs"], ref["state_scale"]) <= 1e-9
    assert scaled(r.xs, ref["xs_dop853"], ref["state_scale"]) <= 1e-9


def test_fast_method(ref):
    r = mo.simulate(ref["x0"], ref["u"], t_eval=ref["t"])
    assert np.all(r.status != Status.FAILED), np.bincount(r.status)
    assert scaled(r.xs, ref["xs"], ref["state_scale"]) <= 1e-6
    assert scaled(r.xf, ref["xf"], ref["state_scale"]) <= 1e-6


def test_seed_pipeline_is_far_off(ref):
    """odeint at its defaults (the seed pipeline) misses on some rows: the check above is sharp."""
    err = (np.abs(ref["xf_odeint_default"] - ref["xf"]) / ref["state_scale"]).max(axis=1)
    assert err.max() > 1e-3
    assert not ref["odeint_default_ok"].all()


def _rhs_points(n, seed):
    rng = np.random.default_rng(seed)
    r = mo.SamplingRanges()
    lo, hi = (np.array(b) for b in r.state_bounds())
    x = rng.uniform(lo, hi, (n, 8))
    x[:, [0, 2]] = rng.uniform(-50, 50, (n, 2))  # positions do not enter, but vary them anyway
    lo, hi = (np.array(b) for b in r.control_bounds())
    u = rng.uniform(lo, hi, (n, 3))
    x[:10, [1, 3]] = 0.0  # zero speed: the Stokes limit
    x[10:20, 1] = 0.0  # one velocity component zero
    x[20:30, [1, 3]] *= 1e-9  # tiny speeds
    x[30:40] *= 10.0  # well outside the box
    return x, u


@pytest.mark.parametrize("scale", [1.0, 1.3])
def test_independent_rhs_matches_casadi_model(script, scale):
    p = mo.MothParams().scaled(scale)
    model = mo.build_model(p)
    x, u = _rhs_points(200, seed=int(scale * 10))
    a = np.array(model.rhs(x.T, u.T)).T
    b = np.array([script.rhs_numpy(xi, ui, p.to_dict()) for xi, ui in zip(x, u, strict=True)])
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    tol = 1e-11 * np.maximum(np.abs(a), np.abs(a).max(axis=0))
    assert np.all(np.abs(a - b) <= tol), float((np.abs(a - b) / np.abs(a).max(axis=0)).max())


def test_independent_rhs_zero_speed_drag_limit(script):
    p = mo.MothParams().to_dict()
    assert script.drag_numpy(p, 0.0, 0.0) == (0.0, 0.0)
    fx, fy = script.drag_numpy(p, 1e-12, -1e-12)
    assert abs(fx) < 1e-12 and abs(fy) < 1e-12 and fx > 0 > fy
    # at rest with the spring relaxed, no force: free fall at g, no rotation
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.7, 0.0, 0.7 + math.pi, 0.0])
    f = script.rhs_numpy(x, [0.0, 0.0, 0.0])
    assert np.allclose(f, [0, 0, 0, -980.0, 0, 0, 0, 0], atol=1e-9)
