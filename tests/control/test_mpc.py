"""MPC and the sampling baseline: hover tracking, seed reproducibility, settings validation."""

import math

import numpy as np
import pytest

from moth_ocp import mpc


def test_mpc_tracks_hover_target():
    task = mpc.hover_task(point=(0.5, 0.5), duration=0.4)
    ctrl = mpc.MPCController(settings=mpc.MPCSettings(horizon=3))
    res = mpc.run_closed_loop(task, ctrl, strokes=20)
    final = res.x[-1]
    # Stated tolerance: after 20 strokes (0.4 s) within 5 mm of the point and 0.1 rad of theta_g.
    assert abs(final[0] - 0.5) < 0.05 and abs(final[2] - 0.5) < 0.05, final
    assert abs(final[4] - math.pi / 4) < 0.1, final
    assert set(res.status) <= {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


def test_sampler_reproducible_with_seed():
    task = mpc.flower_task(duration=0.04)
    s = mpc.SamplingSettings(n_samples=200, seed=42)
    a = mpc.run_closed_loop(task, mpc.SamplingController(settings=s), strokes=1)
    b = mpc.run_closed_loop(task, mpc.SamplingController(settings=s), strokes=1)
    other = mpc.SamplingSettings(n_samples=200, seed=1)
    c = mpc.run_closed_loop(task, mpc.SamplingController(settings=other), strokes=1)
    assert a.u.shape == (4, 3)  # 4 decisions per stroke (replan at 25 %)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.x, b.x)
    assert not np.array_equal(a.u, c.u)


def test_flower_reference():
    task = mpc.flower_task()
    g = task.goal([0.0, 0.25])
    assert g.shape == (2, 8)
    f = np.array(mpc.FLOWER_FREQUENCIES)
    assert g[1, 2] == pytest.approx(np.sum(np.sin(2 * np.pi * f * 0.25) / f))
    assert g[0, 0] == 0.0 and g[0, 4] == pytest.approx(math.pi / 4)


def test_settings_validation():
    with pytest.raises(ValueError, match="MPCSettings.horizon"):
        mpc.MPCSettings(horizon=0)
    with pytest.raises(ValueError, match="MPCSettings.weights"):
        mpc.MPCSettings(weights=(1.0,) * 7)
    with pytest.raises(ValueError, match="SamplingSettings.replan_fraction"):
        mpc.SamplingSettings(replan_fraction=1.5)
    with pytest.raises(ValueError, match="PredictionModel.stroke_steps"):
        mpc.PredictionModel(stroke_steps=(0.01, 0.005))
    with pytest.raises(ValueError, match="SimulatorSettings.noise_std"):
        mpc.SimulatorSettings(noise_std=(-1.0,) * 8)
