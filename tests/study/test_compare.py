"""Each metric of moth_ocp.study on a tiny constructed case with a known answer."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from moth_ocp import study as c


def test_stats_known_values():
    s = c.stats([3.0, -4.0, np.nan])
    assert s["n"] == 2
    assert s["mean_abs"] == pytest.approx(3.5)
    assert s["rms"] == pytest.approx(math.sqrt(12.5))
    assert s["max_abs"] == 4.0
    assert c.stats([np.nan]) == {"n": 0}


def test_scaled_mse_is_the_papers_loss():
    pred = np.zeros((4, 7))
    true = np.zeros((4, 7))
    true[:, 0] = 0.5  # column 0: MSE 0.25, others 0 -> loss 0.25 / 7
    r = c.scaled_mse(pred, true)
    assert r["loss"] == pytest.approx(0.25 / 7)
    assert r["per_output"][0] == pytest.approx(0.25)
    with pytest.raises(ValueError):
        c.scaled_mse(pred, true[:, :3])


def test_control_errors_wrap_alpha():
    u_true = np.array([[100.0, 0.05, 10.0], [200.0, 2 * np.pi - 0.05, -10.0]])
    u_pred = np.array([[110.0, 2 * np.pi - 0.05, 10.0], [200.0, 0.05, -7.0]])
    e = c.control_errors(u_pred, u_true)
    assert e["F"]["max_abs"] == pytest.approx(10.0)
    assert e["alpha"]["max_abs"] == pytest.approx(0.1)  # not 2 pi - 0.1
    assert e["tau"]["max_abs"] == pytest.approx(3.0)


def test_output_errors_per_column():
    y = np.arange(14.0).reshape(2, 7)
    e = c.output_errors(y + 1.0, y)
    assert set(e) == {"Fx", "Fy", "tau", "xdot_f", "ydot_f", "phidot_f", "thetadot_f"}
    assert all(v["rms"] == pytest.approx(1.0) for v in e.values())


def test_final_position_and_velocity_errors():
    xf = np.zeros((2, 8))
    xf[:, 0] = [1.0, 2.0]  # x
    xf[:, 4] = 2 * np.pi  # theta one turn off the target 0: same orientation
    xf[:, 1], xf[:, 3], xf[:, 5], xf[:, 7] = 10.0, 20.0, 30.0, 40.0
    target = np.zeros((2, 4))
    e = c.final_position_errors(xf, target)
    assert e["x"]["max_abs"] == pytest.approx(2.0)
    assert e["theta"]["max_abs"] == pytest.approx(0.0, abs=1e-12)
    assert e["row_max"]["median_abs"] == pytest.approx(1.5)
    y = np.zeros((2, 7))
    y[:, 3:] = [11.0, 20.0, 40.0, 27.0]  # xdot_f, ydot_f, phidot_f, thetadot_f
    v = c.velocity_errors(y, xf)
    assert v["xdot_f"]["max_abs"] == pytest.approx(1.0)
    assert v["ydot_f"]["max_abs"] == pytest.approx(0.0)
    assert v["phidot_f"]["max_abs"] == pytest.approx(0.0)
    assert v["thetadot_f"]["max_abs"] == pytest.approx(3.0)


def test_tracking_rms_speedup_and_warm_start():
    x = np.zeros((4, 8))
    g = np.zeros((4, 8))
    g[:, 2] = [1.0, -1.0, 1.0, -1.0]
    r = c.tracking_rms(x, g)
    assert r["y"] == pytest.approx(1.0) and r["x"] == 0.0
    assert c.speedup(1.0, 1e-3) == pytest.approx(1000.0)
    assert c.speedup(1.0, 0.0) == math.inf
    cold = SimpleNamespace(success=np.array([True, False]), iterations=np.array([10, 20]),
                           solve_time=np.array([0.2, 0.4]), residual=np.array([1e-9, 1e-3]))
    warm = SimpleNamespace(success=np.array([True, True]), iterations=np.array([2, 4]),
                           solve_time=np.array([0.05, 0.1]), residual=np.array([1e-9, 1e-9]))
    w = c.warm_start_summary(cold, warm)
    assert w["cold"]["success_rate"] == 0.5 and w["warm"]["success_rate"] == 1.0
    assert w["time_ratio_cold_over_warm"] == pytest.approx(4.0)
    assert w["warm"]["iterations_mean"] == 3.0


def test_time_call_and_config_validation():
    r = c.time_call(lambda: None, min_time=0.0)
    assert r["repeats"] >= 3 and r["best_s"] >= 0
    with pytest.raises(ValueError, match="n_optimizer"):
        c.CompareConfig(n_physical=5, n_optimizer=10)
    with pytest.raises(ValueError, match="batch_sizes"):
        c.CompareConfig(batch_sizes=(0,))
