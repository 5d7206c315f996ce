import casadi as ca
import numpy as np
import pytest

import moth_ocp as mo
from moth_ocp.model import equations


def test_table_s1_defaults_and_gravity():
    p = mo.MothParams()
    assert p.g == 980.0  # Table S1 prints 14075.8: a typo
    assert p.K == 23000.0 and p.c == 14075.8 and p.dt == 0.02


def test_table_s2_derived():
    p = mo.MothParams()
    assert p.m1 == pytest.approx(0.9 * 4 / 3 * np.pi * 0.5**2 * 0.9)
    assert p.m2 == pytest.approx(0.4 * 4 / 3 * np.pi * 0.75**2 * 1.9)
    assert p.I1 == pytest.approx(0.2 * p.m1 * 0.5**2 * (1 + (0.9 / 0.5) ** 2))
    assert p.I2 == pytest.approx(0.2 * p.m2 * 0.75**2 * (1 + (1.9 / 0.75) ** 2))
    assert p.S_head == pytest.approx(np.pi * 0.25)


@pytest.mark.parametrize("field,value", [("L1", -1.0), ("b_head", 0.0), ("rho_head", 0.0),
                                         ("K", -5.0), ("dt", 0.0), ("mu_air", float("nan"))])
def test_invalid_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        mo.MothParams(**{field: value})


def test_params_type_error():
    with pytest.raises(TypeError, match="L2"):
        mo.MothParams(L2="long")


def test_scaling_multiplies_lengths_only():
    p = mo.MothParams()
    q = p.scaled(2.0)
    assert q.L1 == 2 * p.L1 and q.a_butt == 2 * p.a_butt and q.b_head == 2 * p.b_head
    assert q.K == p.K and q.rho_head == p.rho_head and q.g == p.g
    assert q.m1 == pytest.approx(8 * p.m1)
    with pytest.raises(ValueError, match="s must be > 0"):
        p.scaled(-1)


def test_sampling_ranges_validation():
    r = mo.SamplingRanges()
    assert r.xdot == (-1500.0, 1500.0) and r.tau == (-1e5, 1e5)
    with pytest.raises(ValueError, match="theta"):
        mo.SamplingRanges(theta=(1.0, 0.0))
    with pytest.raises(ValueError, match="F"):
        mo.SamplingRanges(F=(-1.0, 1.0))
    assert mo.SamplingRanges.from_dict(r.to_dict()) == r


def test_named_functions():
    m = mo.build_model()
    assert m.rhs.name() == "moth_rhs" and m.rhs.name_in() == ["x", "u"]
    assert m.rhs.name_out() == ["xdot"]
    assert m.jac.name_out() == ["df_dx", "df_du"]
    assert len(m.state_names) == 8 and len(m.control_units) == 3


def test_zero_speed_is_finite():
    m = mo.build_model()
    x = np.array([0, 0, 0, 0, 1.0, 3.0, 4.0, -2.0])
    u = np.array([1e4, 1.0, 100.0])
    assert np.all(np.isfinite(np.array(m.rhs(x, u))))
    dfdx, dfdu = m.jac(x, u)
    assert np.all(np.isfinite(np.array(dfdx))) and np.all(np.isfinite(np.array(dfdu)))
    # the drag force tends to 0 continuously: tiny speed ~ zero speed
    x2 = x.copy()
    x2[1] = 1e-9
    assert np.allclose(np.array(m.rhs(x2, u)), np.array(m.rhs(x, u)), rtol=0, atol=1e-6)


def test_mass_matrix_block_solve_matches_general_solve():
    """The block-eliminated solve of M q'' = -h equals a general dense symbolic solve."""
    p = mo.MothParams()
    xs, us = ca.SX.sym("x", 8), ca.SX.sym("u", 3)
    fast = ca.Function("block", [xs, us], [equations(p, xs, us)])
    generic = ca.Function("generic", [xs, us], [equations(p, xs, us, solve=lambda M, r: ca.solve(M, r))])
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform(-3, 3, 8)
        x[[1, 3]] *= 500
        x[[5, 7]] *= 10
        u = rng.uniform([0, 0, -1e5], [44300, 2 * np.pi, 1e5])
        a, b = np.array(fast(x, u)).ravel(), np.array(generic(x, u)).ravel()
        assert np.allclose(a, b, rtol=1e-12, atol=1e-9 * np.abs(b).max())


def test_jacobian_against_finite_differences():
    m = mo.build_model()
    x = np.array([0.1, 300.0, -0.2, -500.0, 1.0, 10.0, 4.0, -5.0])
    u = np.array([2e4, 0.7, -3e4])
    J = np.array(m.jac(x, u)[0])
    f = lambda z: np.array(m.rhs(z, u)).ravel()
    for k in range(8):
        h = 1e-6 * max(1.0, abs(x[k]))
        e = np.zeros(8)
        e[k] = h
        fd = (f(x + e) - f(x - e)) / (2 * h)
        assert np.allclose(J[:, k], fd, rtol=1e-5, atol=1e-3 * (1 + np.abs(fd).max()))


def test_translation_invariance():
    m = mo.build_model()
    x = np.array([0.0, 100.0, 0.0, -50.0, 1.0, 2.0, 4.0, 1.0])
    u = np.array([1e4, 2.0, 5e3])
    x2 = x.copy()
    x2[[0, 2]] = [12.0, -7.0]
    assert np.array_equal(np.array(m.rhs(x, u)), np.array(m.rhs(x2, u)))


def test_model_repr_is_short():
    from moth_ocp.model import MothParams, build_model

    r = repr(build_model())
    assert len(r) < 200 and "defaults" in r
    assert "K=1.0" in repr(build_model(MothParams().replace(K=1.0)))
