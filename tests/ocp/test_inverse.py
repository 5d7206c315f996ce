"""Inverse-control solver: recovery, unreachable targets, bounds, batches, warm starts, bad input."""

import math
from pathlib import Path

import numpy as np
import pytest

from moth_ocp.integrate import FAST_RTOL, simulate
from moth_ocp.model import MothParams, SamplingRanges, build_model
from moth_ocp.ocp import (
    InverseBounds,
    InverseSettings,
    fast_target_residual_tol,
    force_vector_rhs,
    solve_inverse,
)

REF = np.load(Path(__file__).resolve().parents[1] / "data" / "reference_trajectories.npz")
RANGES = np.array([44300.0, 2 * math.pi, 2e5])


def _problems(n, seed=1):
    rng = np.random.default_rng(seed)
    x0 = np.zeros((n, 8))
    x0[:, [1, 3]] = rng.uniform(-1500, 1500, (n, 2))
    x0[:, [4, 6]] = rng.uniform(0, 2 * math.pi, (n, 2))
    x0[:, [5, 7]] = rng.uniform(-25, 25, (n, 2))
    u = np.stack([rng.uniform(2000, 44000, n), rng.uniform(0, 2 * math.pi, n), rng.uniform(-9e4, 9e4, n)], 1)
    xf = simulate(x0, u, method="reference").xf
    return x0, u, xf


def _ctrl_err(a, b):
    d = (a - b) / RANGES
    d[:, 1] = ((a[:, 1] - b[:, 1] + math.pi) % (2 * math.pi) - math.pi) / (2 * math.pi)
    return np.abs(d).max(axis=1)


def test_force_vector_rhs_matches_model():
    m = build_model()
    f = force_vector_rhs(MothParams())
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=8) * [1, 500, 1, 500, 2, 10, 2, 10]
        F, a, tau = 3e4 * rng.random(), 6 * rng.random(), 1e5 * rng.normal()
        ref = np.array(m.rhs(x, [F, a, tau])).ravel()
        got = np.array(f(x, [F * math.cos(a), F * math.sin(a), tau])).ravel()
        assert np.allclose(got, ref, rtol=1e-12, atol=1e-9 * np.abs(ref).max())


def test_recovers_known_controls():
    x0, u, xf = _problems(6)
    r = solve_inverse(x0, xf[:, [0, 2, 4, 6]], workers=1, verify=True)
    assert r.success.all(), (r.status, r.residual)
    assert r.unique.all()
    assert np.all(_ctrl_err(r.controls, u) < 1e-6)
    assert np.all(r.residual <= 1e-8)  # measured by re-simulating with the CVODES reference


def test_dataset_targets_stay_on_the_shooting_path():
    # targets from the fast integrator (as in a generated dataset) at fast_target_residual_tol() (6 x
    # its rtol): all solved by shooting (its tight-tolerance iterations reuse the last loose
    # Jacobian), residual re-measured with the CVODES reference within the tolerance, controls
    # recovered
    rng = np.random.default_rng(21)
    lo, hi = (np.array(b) for b in SamplingRanges().state_bounds())
    x0 = lo + (hi - lo) * rng.random((24, 8))
    clo, chi = (np.array(b) for b in SamplingRanges().control_bounds())
    u = clo + (chi - clo) * rng.random((24, 3))
    u[:, 0] = np.maximum(u[:, 0], 2000.0)  # alpha is determined
    xf = simulate(x0, u).xf
    tol = fast_target_residual_tol()
    assert tol == pytest.approx(6 * FAST_RTOL)
    r = solve_inverse(x0, xf[:, [0, 2, 4, 6]], settings=InverseSettings(residual_tol=tol), workers=1,
                      verify=True)
    assert (r.status == "Shooting_Converged").all(), r.status
    assert r.success.all() and np.all(r.residual <= tol), r.residual.max()
    assert np.all(_ctrl_err(r.controls, u) < 1e-4)


def test_fast_target_residual_tol_rejects_bad_rtol():
    assert fast_target_residual_tol(3e-7) == pytest.approx(1.8e-6)
    for bad in (0.0, -1e-7, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rtol must be positive"):
            fast_target_residual_tol(bad)


def test_unreachable_target_is_not_success():
    x0, u, xf = _problems(1, seed=3)
    target = xf[0, [0, 2, 4, 6]] + np.array([5.0, 0.0, 0.0, 2.0])  # 5 cm and 2 rad off: inconsistent
    r = solve_inverse(x0[0], target, workers=1)
    assert not r.success[0]
    assert r.outcome[0] in ("unreachable", "failed")
    assert r.residual[0] > 1e-3


def test_bounds_respected():
    x0, u, xf = _problems(1, seed=4)
    b = InverseBounds(F=(0.0, 0.5 * u[0, 0]), tau=(-1e4, 1e4))
    r = solve_inverse(x0[0], xf[0, [0, 2, 4, 6]], bounds=b, workers=1)
    F, _, tau = r.controls[0]
    assert F <= b.F[1] * (1 + 1e-6)
    assert b.tau[0] * (1 + 1e-6) <= tau <= b.tau[1] * (1 + 1e-6)
    assert not r.success[0]  # the true controls are outside the bounds


def test_batch_equals_one_by_one():
    x0, u, xf = _problems(3, seed=5)
    tg = xf[:, [0, 2, 4, 6]]
    batch = solve_inverse(x0, tg, workers=2)
    for i in range(3):
        one = solve_inverse(x0[i], tg[i], workers=1)
        assert np.array_equal(one.controls[0], batch.controls[i])
        assert one.status[0] == batch.status[i]
        assert one.iterations[0] == batch.iterations[i]


def test_warm_start_reduces_iterations():
    x0, u, xf = _problems(2, seed=6)
    tg = xf[:, [0, 2, 4, 6]]
    cold = solve_inverse(x0, tg, workers=1)
    guess = u * np.array([1.001, 1.0, 1.0]) + np.array([0.0, 1e-3, 50.0])
    warm = solve_inverse(x0, tg, initial_guess=guess, workers=1)
    assert warm.success.all()
    assert warm.iterations.sum() < cold.iterations.sum()


def test_zero_force_reported_non_unique():
    x0, _, _ = _problems(1, seed=7)
    u = np.array([0.0, 0.0, 3e4])
    xf = simulate(x0[0], u, method="reference").xf
    r = solve_inverse(x0[0], xf[[0, 2, 4, 6]], workers=1)
    assert r.success[0]
    assert r.controls[0, 0] < 1e-3 * 44300
    assert not r.unique[0]  # alpha is arbitrary at F = 0


def test_reference_trajectories_sample():
    idx = [0, 17, 105, 187]
    r = solve_inverse(REF["x0"][idx], REF["xf"][idx][:, [0, 2, 4, 6]], workers=2, verify=True)
    assert r.success.all()
    assert np.all(_ctrl_err(r.controls, REF["u"][idx]) < 1e-6)


def test_bad_input_messages():
    x0, u, xf = _problems(2, seed=8)
    tg = xf[:, [0, 2, 4, 6]].copy()
    tg[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"target.*row 1, column 2 \(theta_f\)"):
        solve_inverse(x0, tg)
    with pytest.raises(ValueError, match=r"target.*shape"):
        solve_inverse(x0, tg[:, :3])
    with pytest.raises(ValueError, match=r"x0.*shape"):
        solve_inverse(x0[:, :7], tg)
    with pytest.raises(ValueError, match="rows"):
        solve_inverse(x0, np.zeros((3, 4)))
    bad = x0.copy()
    bad[0, 5] = np.inf
    with pytest.raises(ValueError, match=r"x0.*row 0, column 5 \(thetadot\)"):
        solve_inverse(bad, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="InverseBounds.F"):
        InverseBounds(F=(-1.0, 10.0))
    with pytest.raises(ValueError, match="InverseSettings.hmax"):
        InverseSettings(hmax=-1.0)
