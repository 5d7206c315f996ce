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


def test_ctrl_c_stops_an_ipopt_mpc_run(tmp_path):
    """Ipopt turns a Ctrl-C into a failed solve and returns normally; the run must stop all the same
    (it used to go on to the end, exit 0 and keep one cut-short decision)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run.h5"
    p = subprocess.Popen([sys.executable, "-m", "moth_ocp.cli", "mpc", "--task", "flower", "--controller",
                          "mpc", "--duration", "10", "-o", str(out)], stderr=subprocess.PIPE, text=True)
    assert p.stderr is not None
    for line in p.stderr:  # a progress line: the loop runs (most of its time is inside Ipopt)
        if "decision" in line:
            break
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    t = time.monotonic()
    rest = p.stderr.read()
    assert p.wait(timeout=60) == 130, rest[-2000:]
    assert time.monotonic() - t < 10  # stopped at once, not after the remaining strokes
    assert "interrupted; no output was written" in rest
    assert not out.exists() and not [f for f in tmp_path.iterdir() if f.name.startswith(".run.h5.")]
