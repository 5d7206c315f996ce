import numpy as np
import pytest
from conftest import box_samples

import moth_ocp as mo
from moth_ocp import Status


def scaled_err(a, b, scale):
    return np.abs(a - b).max(axis=0) / scale


def test_reference_method_on_reference_set(reference_set):
    d = reference_set
    r = mo.simulate(d["x0"], d["u"], method="reference")
    scale = np.abs(d["xf"]).max(axis=0)
    assert np.all(r.status == Status.OK)
    assert scaled_err(r.xf, d["xf"], scale).max() <= 1e-9


def test_fast_method_on_reference_set(reference_set):
    d = reference_set
    r = mo.simulate(d["x0"], d["u"])
    scale = np.abs(d["xf"]).max(axis=0)
    assert np.all(r.status == Status.OK), np.bincount(r.status)
    assert scaled_err(r.xf, d["xf"], scale).max() <= 1e-6
    # the seed pipeline (odeint at its defaults) is far off on this set: the check is meaningful
    assert scaled_err(d["xf_odeint_default"], d["xf"], scale).max() > 1e-3


def test_fast_against_reference_on_fresh_and_hard_samples():
    """Fresh samples (not the shared set) plus the corners of the box: fast within 1e-6 of CVODES."""
    x0, u = box_samples(600, seed=11)
    r = mo.SamplingRanges()
    slo, shi = np.array(r.state_bounds())
    clo, chi = np.array(r.control_bounds())
    rng = np.random.default_rng(5)
    corners_x = np.where(rng.random((64, 8)) < 0.5, slo, shi)
    corners_u = np.where(rng.random((64, 3)) < 0.5, clo, chi)
    x0 = np.vstack([x0, corners_x])
    u = np.vstack([u, corners_u])
    ref = mo.simulate(x0, u, method="reference")
    fast = mo.simulate(x0, u)
    assert np.all(ref.status == Status.OK) and np.all(fast.status != Status.FAILED)
    scale = np.abs(ref.xf).max(axis=0)
    assert scaled_err(fast.xf, ref.xf, scale).max() <= 1e-6


def test_outside_the_box_is_certified_or_flagged():
    """Far outside Table S3 (10x speeds, 100x rates): never silently wrong."""
    x0 = np.array([[0, 15000.0, 0, -15000.0, 1.0, 2500.0, 4.0, -2500.0],
                   [0, 0.0, 0, 0.0, 0.0, 0.0, np.pi, 0.0]])
    u = np.array([[44300.0, 1.0, 1e6], [0.0, 0.0, 0.0]])
    ref = mo.simulate(x0, u, method="reference")
    fast = mo.simulate(x0, u)
    assert np.all(ref.status == Status.OK)
    for i in range(2):
        assert fast.status[i] in (Status.OK, Status.FALLBACK)
        scale = np.maximum(np.abs(ref.xf[i]), 1.0)
        assert np.all(np.abs(fast.xf[i] - ref.xf[i]) <= 1e-5 * scale)


def test_uncertified_trajectories_fall_back_to_the_reference(reference_set):
    d = reference_set
    x0, u = d["x0"][:12], d["u"][:12]
    r = mo.simulate(x0, u, max_steps=20)  # too few steps for most: their check fails
    assert np.any(r.status == Status.FALLBACK)
    ref = mo.simulate(x0, u, method="reference")
    fb = r.status == Status.FALLBACK
    assert np.array_equal(r.xf[fb], ref.xf[fb])
    assert r.info["fallback"] == fb.sum()


def test_uncertified_without_fallback_is_failed_and_nan(reference_set):
    d = reference_set
    r = mo.simulate(d["x0"][:12], d["u"][:12], max_steps=20, fallback=False)
    bad = r.status == Status.FAILED
    assert bad.any()
    assert np.all(np.isnan(r.xf[bad])) and np.all(np.isfinite(r.xf[~bad]))
    assert np.array_equal(r.ok, ~bad)


def test_bit_identical_whatever_the_batching():
    x0, u = box_samples(3000, seed=2)
    a = mo.simulate(x0, u, workers=1)
    b = mo.simulate(x0, u, workers=2)
    c = mo.simulate(x0[1234:1300], u[1234:1300], workers=1)
    d = mo.simulate(x0[1250], u[1250])
    assert np.array_equal(a.xf, b.xf)
    assert np.array_equal(a.xf[1234:1300], c.xf)
    assert np.array_equal(a.xf[1250], d.xf)


@pytest.mark.parametrize("method", ["fast", "reference"])
def test_time_grid(method, reference_set):
    d = reference_set
    t = np.linspace(0.0, 0.02, 6)
    r = mo.simulate(d["x0"][:5], d["u"][:5], t_eval=t, method=method)
    assert r.xs.shape == (5, 6, 8) and np.array_equal(r.t, t)
    assert np.array_equal(r.xs[:, 0], d["x0"][:5])
    assert np.array_equal(r.xs[:, -1], r.xf)
    half = mo.simulate(d["x0"][:5], d["u"][:5], horizon=0.008, method="reference")
    assert np.allclose(r.xs[:, 2], half.xf, rtol=1e-6, atol=1e-6 * np.abs(half.xf).max(0))


def test_single_trajectory_shapes(reference_set):
    d = reference_set
    r = mo.simulate(d["x0"][0], d["u"][0])
    assert r.xf.shape == (8,) and r.status.shape == ()


def test_longer_horizon_and_parameters():
    x0, u = box_samples(20, seed=4)
    p = mo.MothParams().replace(rho_butt=0.5)
    a = mo.simulate(x0, u, params=p, horizon=0.05)
    b = mo.simulate(x0, u, params=p, horizon=0.05, method="reference")
    scale = np.abs(b.xf).max(axis=0)
    assert scaled_err(a.xf, b.xf, scale).max() <= 1e-6
    assert not np.allclose(a.xf, mo.simulate(x0, u, horizon=0.05).xf)


@pytest.mark.parametrize("x0,u,match", [
    (np.zeros((3, 7)), np.zeros((3, 3)), r"x0: expected shape \(N, 8\)"),
    (np.zeros((3, 8)), np.zeros((2, 3)), "3 rows but u has 2"),
    (np.zeros((3, 8)), np.zeros((3, 4)), r"u: expected shape \(N, 3\)"),
    (np.array([["a"] * 8]), np.zeros((1, 3)), "dtype"),
    (np.zeros((2, 8), dtype=bool), np.zeros((2, 3)), "dtype"),
])
def test_bad_shapes_and_dtypes(x0, u, match):
    with pytest.raises((ValueError, TypeError), match=match):
        mo.simulate(x0, u)


def test_nan_input_names_row_and_column():
    x0 = np.zeros((4, 8))
    x0[2, 5] = np.nan
    with pytest.raises(ValueError, match=r"row 2, column 5 \(thetadot\)"):
        mo.simulate(x0, np.zeros((4, 3)))
    u = np.zeros((4, 3))
    u[3, 2] = np.inf
    with pytest.raises(ValueError, match=r"u: non-finite value inf at row 3, column 2 \(tau\)"):
        mo.simulate(np.zeros((4, 8)), u)


@pytest.mark.parametrize("kw,match", [
    ({"horizon": -0.02}, "horizon must be a positive"),
    ({"horizon": 0.0}, "horizon must be a positive"),
    ({"method": "euler"}, "unknown method"),
    ({"t_eval": [0.01, 0.005]}, "strictly increasing"),
    ({"t_eval": [0.0, 0.03]}, "within"),
    ({"rtol": -1.0}, "rtol"),
    ({"max_steps": 0}, "max_steps"),
    ({"params": {"g": 980}}, "MothParams"),
])
def test_bad_options(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        mo.simulate(np.zeros((2, 8)), np.zeros((2, 3)), **kw)


def test_scipy_radau_cross_check(reference_set):
    """An independent integrator (SciPy Radau on the CasADi right-hand side) agrees with both."""
    from scipy.integrate import solve_ivp

    m = mo.build_model()
    d = reference_set
    f = m.rhs
    for i in (0, 7):
        ui = d["u"][i]
        sol = solve_ivp(lambda t, x, ui=ui: np.array(f(x, ui)).ravel(), (0, 0.02), d["x0"][i],
                        method="Radau", rtol=1e-10, atol=1e-10,
                        jac=lambda t, x, ui=ui: np.array(m.jac(x, ui)[0]))
        fast = mo.simulate(d["x0"][i], d["u"][i]).xf
        scale = np.abs(d["xf"]).max(axis=0)
        assert np.all(np.abs(sol.y[:, -1] - d["xf"][i]) / scale < 1e-7)
        assert np.all(np.abs(fast - sol.y[:, -1]) / scale < 1e-6)


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_during_the_reference_is_an_interrupt_not_a_failed_row(workers):
    """CVODES (through CasADi) turns a Ctrl-C into a failed integration; the reference used to mark
    that row FAILED and go on, so `generate --method reference` kept a spurious FAILED row and lost
    the Ctrl-C.  Now the call ends in KeyboardInterrupt, at once, on one thread or several."""
    import signal
    import threading
    import time

    from moth_ocp.data import sample_inputs

    x0, u = sample_inputs(5, None, 0, 3000)
    mo.simulate(x0[:2], u[:2], method="reference", workers=1)  # build outside the timing
    main = threading.main_thread().ident
    assert main is not None
    timer = threading.Timer(0.5, signal.pthread_kill, (main, signal.SIGINT))
    t = time.monotonic()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            mo.simulate(x0, u, method="reference", workers=workers)  # ~12 s of CVODES per core
    finally:
        timer.cancel()
    assert time.monotonic() - t < 2.5  # stopped at the interrupt, not after the batch
