"""Real-time-iteration MPC: tracks like the converged Ipopt MPC on a short task, C and numpy paths agree."""

import numpy as np

from moth_ocp import mpc


def test_rti_tracks_like_ipopt_mpc_on_short_tasks():
    hover = mpc.hover_task(point=(0.5, 0.5), duration=0.4)
    ipopt = mpc.run_closed_loop(hover, mpc.MPCController())
    ctrl = mpc.RTIController()
    rti = mpc.run_closed_loop(hover, ctrl)
    assert isinstance(ctrl, mpc.Controller)
    assert np.all(np.isfinite(rti.x))
    # Stated tolerances: RMS y within 20 % of the Ipopt MPC's; final x, y within 2 mm of the Ipopt's.
    assert rti.rms["y"] <= 1.2 * ipopt.rms["y"], (rti.rms, ipopt.rms)
    assert np.abs(rti.x[-1, [0, 2]] - ipopt.x[-1, [0, 2]]).max() < 0.2
    assert rti.status[0].startswith("ipopt:")
    assert set(rti.status[1:]) == {"optimal"}, set(rti.status)
    assert np.median(rti.stroke_time[1:]) < 0.5 * np.median(ipopt.stroke_time)
    # The flower's start from rest is the hard transient: two SQP steps per stroke follow the
    # Ipopt MPC within 5 % (one step: about 1.25x over the first 0.5 s, equal from 1 s on).
    flower = mpc.flower_task(duration=0.5)
    ipopt = mpc.run_closed_loop(flower, mpc.MPCController())
    rti = mpc.run_closed_loop(flower, mpc.RTIController(settings=mpc.RTISettings(iterations=2)))
    assert rti.rms["y"] <= 1.05 * ipopt.rms["y"], (rti.rms, ipopt.rms)


def test_rti_c_step_matches_numpy_conic_step():
    task = mpc.hover_task(point=(0.5, 0.5), duration=0.1)
    ctrl = mpc.RTIController()
    res = mpc.run_closed_loop(task, ctrl)
    x = res.x[-1]
    goal = task.goal(0.1 + 0.02 * np.arange(1, ctrl.H + 1))
    state = (ctrl._S.copy(), ctrl._K.copy(), ctrl._W.copy(), ctrl._w_prev.copy())
    out = []
    for path in ("c", "py"):
        ctrl._S, ctrl._K, ctrl._W, ctrl._w_prev = (a.copy() for a in state)
        if path == "c" and ctrl._step_lib is not None:
            ctrl._sqp_step_c(x, goal, np.inf)
        else:
            ctrl._sqp_step_py(x, goal, np.inf)
        out.append(np.r_[ctrl._W.ravel(), ctrl._S.ravel(), ctrl._K.ravel()])
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-9)


def test_rti_settings_validation():
    import pytest

    with pytest.raises(ValueError, match="RTISettings.cold_start"):
        mpc.RTISettings(cold_start="warm")
    with pytest.raises(ValueError, match="RTISettings.iterations"):
        mpc.RTISettings(iterations=0)
