"""Make ``tests/data/reference_trajectories.npz``: the project's own reference trajectories.

Run from the repository root::

    python tests/data/make_reference.py            # writes tests/data/reference_trajectories.npz
    python tests/data/make_reference.py --check    # recompute and compare with the committed file

What it does (deterministic, fixed seed):

1. Draws the inputs: rows of ``moth_ocp.sample_inputs(SEED)`` from the Table S3 box, then corners
   of the box and states at or near zero speed (where the drag has its Stokes limit).
2. Integrates every row over one wing stroke (0.02 s), on an 11-point time grid, twice:

   (a) CasADi CVODES at rtol = atol = 1e-12 through ``moth_ocp.simulate(..., method="reference")``
       -- the symbolic CasADi model of the package;
   (b) SciPy ``solve_ivp(method="DOP853")`` at rtol = atol = 1e-12 on :func:`rhs_numpy` below, the
       equations of motion written a second time in plain NumPy from ``docs/model.md``: a full
       4x4 ``numpy.linalg.solve`` instead of the package's block elimination, the drag written
       as Stokes + intermediate + Newton terms instead of ``Cd |v|``, no CasADi anywhere.

   and asserts that they agree (difference scaled per state, see :func:`state_scale`).
3. Adds ``xf_odeint_default``: what the seed pipeline (``scipy.integrate.odeint`` at its default
   settings) returns for the same rows, with ``odeint_default_ok`` (False where odeint reported
   that it did not finish), so that tests can show that the check is sharper than that pipeline.

The stored reference states ``xs`` / ``xf`` are the CVODES ones; the DOP853 ones are kept as
``xs_dop853`` / ``xf_dop853``.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "reference_trajectories.npz"

SEED = 20220912  # Zahn et al. 2022 was published 12 Sep 2022
N_SAMPLED = 232  # rows from moth_ocp.sample_inputs(SEED) -- rows 0..231 of the file
N_CORNERS = 16  # then 16 corners of the Table S3 box -- rows 232..247
N_SLOW = 8  # then 8 states at or near zero speed -- rows 248..255
N_TIME = 11  # time grid points over one stroke (0, 2, ..., 20 ms)
RTOL = ATOL = 1e-12
AGREEMENT_LIMIT = 1e-9  # the script fails if CVODES and DOP853 disagree by more (scaled)

STATE_NAMES = ("x", "xdot", "y", "ydot", "theta", "thetadot", "phi", "phidot")
CONTROL_NAMES = ("F", "alpha", "tau")

# Table S1 (with g = 980 cm/s^2), written out here so that the independent right-hand side does
# not depend on the package; the script asserts that they equal moth_ocp.MothParams().
TABLE_S1 = dict(L1=0.9, L2=1.9, L3=0.75, rho_head=0.9, rho_butt=0.4, rho_air=0.00118,
                mu_air=0.000186, a_head=0.9, b_head=0.5, a_butt=1.9, b_butt=0.75, K=23000.0,
                c=14075.8, g=980.0, beta_R=0.0, dt=0.02)


# ---------------------------------------------------------------------------------------------
# the equations of motion, a second time, in plain NumPy (docs/model.md)
# ---------------------------------------------------------------------------------------------
def derived(p: dict) -> dict:
    """Masses (g), inertias about the centres of mass (g cm^2), frontal areas (cm^2)."""
    m1 = p["rho_head"] * 4.0 / 3.0 * math.pi * p["b_head"] ** 2 * p["a_head"]
    m2 = p["rho_butt"] * 4.0 / 3.0 * math.pi * p["b_butt"] ** 2 * p["a_butt"]
    I1 = m1 / 5.0 * (p["a_head"] ** 2 + p["b_head"] ** 2)
    I2 = m2 / 5.0 * (p["a_butt"] ** 2 + p["b_butt"] ** 2)
    return dict(m1=m1, m2=m2, I1=I1, I2=I2, S_head=math.pi * p["b_head"] ** 2,
                S_butt=math.pi * p["b_butt"] ** 2)


def drag_numpy(p: dict, xdot: float, ydot: float) -> tuple[float, float]:
    """Drag forces (g cm/s^2) that enter h1, h2: D |xdot| xdot and D |ydot| ydot.

    Per body, 1/2 rho_air S Cd(Re) with Cd = 24/Re + 6/(1 + sqrt Re) + 0.4 is split into
    Stokes (6 mu_air S / b / |v|), intermediate and Newton terms; the Stokes term times
    |xdot| xdot is written as 6 mu_air S / b * xdot * (|xdot| / |v|), bounded by
    6 mu_air S / b * |xdot|, so |v| = 0 gives 0 without a special value of Cd.
    """
    speed = math.hypot(xdot, ydot)
    fx = fy = 0.0
    if speed == 0.0:
        return fx, fy
    for S, b in ((math.pi * p["b_head"] ** 2, p["b_head"]), (math.pi * p["b_butt"] ** 2, p["b_butt"])):
        Re = p["rho_air"] * speed * 2.0 * b / p["mu_air"]
        stokes = 6.0 * p["mu_air"] * S / b  # 1/2 rho S (24/Re) |v| = 6 mu S / b
        quad = 0.5 * p["rho_air"] * S * (6.0 / (1.0 + math.sqrt(Re)) + 0.4)
        fx += stokes * xdot * (abs(xdot) / speed) + quad * abs(xdot) * xdot
        fy += stokes * ydot * (abs(ydot) / speed) + quad * abs(ydot) * ydot
    return fx, fy


def rhs_numpy(x, u, p: dict | None = None) -> np.ndarray:
    """dx/dt for one state x[8] (STATE_NAMES order) and control u = (F, alpha, tau), CGS units.

    M(q) q'' = -h(q, q', u) with q = (x, y, theta, phi), solved by ``numpy.linalg.solve``.
    """
    p = TABLE_S1 if p is None else p
    d = derived(p)
    m1, m2, I1, I2 = d["m1"], d["m2"], d["I1"], d["I2"]
    L1, L2, L3, g = p["L1"], p["L2"], p["L3"], p["g"]
    _, xd, _, yd, th, thd, ph, phd = (float(v) for v in x)
    F, alpha, tau = (float(v) for v in u)
    s1, c1, s2, c2 = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
    M = np.array([
        [m1 + m2, 0.0, -L1 * m1 * s1, -L2 * m2 * s2],
        [0.0, m1 + m2, L1 * m1 * c1, L2 * m2 * c2],
        [-L1 * m1 * s1, L1 * m1 * c1, I1 + m1 * L1 ** 2, 0.0],
        [-L2 * m2 * s2, L2 * m2 * c2, 0.0, I2 + m2 * L2 ** 2],
    ])
    fx, fy = drag_numpy(p, xd, yd)
    torque = p["K"] * (ph - th - math.pi - p["beta_R"]) + p["c"] * (phd - thd)
    h = np.array([
        fx - F * math.cos(th + alpha) - m1 * L1 * c1 * thd ** 2 - m2 * L2 * c2 * phd ** 2,
        fy - F * math.sin(th + alpha) + (m1 + m2) * g - m1 * L1 * s1 * thd ** 2 - m2 * L2 * s2 * phd ** 2,
        m1 * L1 * g * c1 - tau - torque - F * L3 * math.sin(alpha),
        m2 * L2 * g * c2 + tau + torque,
    ])
    qdd = np.linalg.solve(M, -h)
    return np.array([xd, qdd[0], yd, qdd[1], thd, qdd[2], phd, qdd[3]])


# ---------------------------------------------------------------------------------------------
# inputs and scales
# ---------------------------------------------------------------------------------------------
def state_scale(ranges) -> np.ndarray:
    """Per-state scale for differences: the width of the Table S3 sampling range; x and y (range
    of zero width, x0 = y0 = 0) use the distance the widest velocity range covers in one stroke
    (3000 cm/s * 0.02 s = 60 cm)."""
    lo, hi = (np.array(b, dtype=np.float64) for b in ranges.state_bounds())
    w = hi - lo
    for i, vi in ((0, 1), (2, 3)):
        if w[i] == 0.0:
            w[i] = w[vi] * TABLE_S1["dt"]
    return w


def make_inputs(ranges) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x0 (n, 8), u (n, 3), kind (n,) str): sampled rows, box corners, (near-)zero speeds."""
    import moth_ocp as mo

    x0s, us = mo.sample_inputs(SEED, ranges, 0, N_SAMPLED)
    (slo, shi), (clo, chi) = ranges.state_bounds(), ranges.control_bounds()
    slo, shi, clo, chi = (np.array(a) for a in (slo, shi, clo, chi))
    rng = np.random.default_rng(SEED)
    # corners: every state and control at one end of its range; the first two are all-low and
    # all-high, the rest random
    pick = rng.random((N_CORNERS, 11)) < 0.5
    pick[0], pick[1] = True, False
    x0c = np.where(pick[:, :8], slo, shi)
    uc = np.where(pick[:, 8:], clo, chi)
    # (near-)zero speed: exact rest, tiny speeds, and zero speed with everything else sampled
    x0z = np.zeros((N_SLOW, 8))
    x0z[:, 4] = rng.uniform(0.0, 2 * math.pi, N_SLOW)
    x0z[:, 6] = x0z[:, 4] + math.pi
    x0z[:, [5, 7]] = rng.uniform(-25.0, 25.0, (N_SLOW, 2))
    x0z[0, [5, 7]] = 0.0  # at rest, spring relaxed
    x0z[2, 1], x0z[2, 3] = 1e-9, 0.0  # tiny speeds, one component zero
    x0z[3, 1], x0z[3, 3] = 0.0, -1e-6
    x0z[4, 1], x0z[4, 3] = 1e-3, -1e-3
    x0z[5, 1], x0z[5, 3] = -0.5, 0.2  # Re of a few (Stokes and intermediate terms comparable)
    uz = np.column_stack([rng.uniform(0.0, 44300.0, N_SLOW), rng.uniform(0.0, 2 * math.pi, N_SLOW),
                          rng.uniform(-1e5, 1e5, N_SLOW)])
    uz[0] = 0.0  # free fall from rest
    uz[1, 0] = 0.0  # no aerodynamic force
    # hover-like: force balancing gravity along the body axis
    p = TABLE_S1
    d = derived(p)
    uz[6] = [(d["m1"] + d["m2"]) * p["g"], math.pi / 2 - x0z[6, 4], 0.0]
    x0 = np.vstack([x0s, x0c, x0z])
    u = np.vstack([us, uc, uz])
    kind = np.array(["sampled"] * N_SAMPLED + ["corner"] * N_CORNERS + ["slow"] * N_SLOW)
    return x0, u, kind


# ---------------------------------------------------------------------------------------------
def integrate_dop853(x0: np.ndarray, u: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, int]:
    from scipy.integrate import solve_ivp

    xs = np.empty((x0.shape[0], len(t), 8))
    nfev = 0
    for i in range(x0.shape[0]):
        ui = u[i]
        sol = solve_ivp(lambda _t, x, ui=ui: rhs_numpy(x, ui), (t[0], t[-1]), x0[i], method="DOP853",
                        t_eval=t, rtol=RTOL, atol=ATOL)
        if not sol.success:
            raise RuntimeError(f"DOP853 failed on row {i}: {sol.message}")
        xs[i] = sol.y.T
        nfev += sol.nfev
    return xs, nfev


def integrate_odeint_default(x0: np.ndarray, u: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """The seed pipeline: scipy.integrate.odeint at its defaults, over [0, T]."""
    from scipy.integrate import odeint

    xf = np.empty_like(x0)
    ok = np.zeros(x0.shape[0], dtype=bool)
    for i in range(x0.shape[0]):
        ui = u[i]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            y, info = odeint(lambda x, _t, ui=ui: rhs_numpy(x, ui), x0[i], [0.0, T], full_output=True)
        xf[i] = y[-1]
        ok[i] = info["message"].startswith("Integration successful")
    return xf, ok


def build() -> dict:
    import casadi
    import scipy

    import moth_ocp as mo

    params = mo.MothParams()
    assert params.to_dict() == TABLE_S1, "moth_ocp.MothParams() differs from Table S1 written here"
    ranges = mo.SamplingRanges()
    x0, u, kind = make_inputs(ranges)
    t = np.linspace(0.0, params.dt, N_TIME)
    scale = state_scale(ranges)

    t0 = time.perf_counter()
    ref = mo.simulate(x0, u, params=params, method="reference", t_eval=t, workers=1)
    t_cvodes = time.perf_counter() - t0
    if not np.all(ref.status == mo.Status.OK):
        raise RuntimeError(f"CVODES did not certify rows {np.flatnonzero(ref.status != 0)}")
    t0 = time.perf_counter()
    xs_dop, nfev = integrate_dop853(x0, u, t)
    t_dop = time.perf_counter() - t0
    t0 = time.perf_counter()
    xf_ode, ode_ok = integrate_odeint_default(x0, u, params.dt)
    t_ode = time.perf_counter() - t0

    diff = np.abs(ref.xs - xs_dop) / scale  # (n, T, 8)
    agreement = float(diff.max())
    per_state = diff.max(axis=(0, 1))
    mag = np.abs(ref.xs[:, -1]).max(axis=0)
    agreement_mag = float((np.abs(ref.xs[:, -1] - xs_dop[:, -1]) / mag).max())
    odeint_err = np.abs(xf_ode - ref.xf) / scale
    print(f"rows {x0.shape[0]} ({N_SAMPLED} sampled, {N_CORNERS} corners, {N_SLOW} slow), grid {N_TIME}")
    print(f"CVODES {t_cvodes:.1f} s, DOP853 {t_dop:.1f} s ({nfev} RHS calls), odeint {t_ode:.1f} s")
    print(f"max |CVODES - DOP853| / range: {agreement:.3e}  (per state: "
          + ", ".join(f"{n} {v:.1e}" for n, v in zip(STATE_NAMES, per_state, strict=True)) + ")")
    print(f"max |CVODES - DOP853| / max|xf|: {agreement_mag:.3e}")
    print(f"odeint default: {int((~ode_ok).sum())} rows reported unfinished; "
          f"max error / range {odeint_err.max():.3e}")
    if not agreement <= AGREEMENT_LIMIT:
        raise AssertionError(f"CVODES and DOP853 disagree: {agreement:.3e} > {AGREEMENT_LIMIT:g}")

    pnames = np.array(list(TABLE_S1))
    return dict(
        x0=x0, u=u, t=t, xs=ref.xs, xf=ref.xf, xs_dop853=xs_dop, xf_dop853=xs_dop[:, -1],
        xf_odeint_default=xf_ode, odeint_default_ok=ode_ok, kind=kind,
        state_names=np.array(STATE_NAMES), control_names=np.array(CONTROL_NAMES),
        state_scale=scale, horizon_s=np.float64(params.dt),
        param_names=pnames, param_values=np.array([TABLE_S1[k] for k in pnames]),
        range_names=np.array(list(ranges.to_dict())),
        range_values=np.array(list(ranges.to_dict().values()), dtype=np.float64),
        seed=np.int64(SEED), rtol=np.float64(RTOL), atol=np.float64(ATOL),
        agreement_scaled=np.float64(agreement), agreement_per_state=per_state,
        agreement_rel_max=np.float64(agreement_mag),
        script=np.array("tests/data/make_reference.py"),
        methods=np.array(["CasADi CVODES via moth_ocp.simulate(method='reference')",
                          "scipy.integrate.solve_ivp DOP853 on make_reference.rhs_numpy"]),
        versions=np.array([f"casadi {casadi.__version__}", f"scipy {scipy.__version__}",
                           f"numpy {np.__version__}", f"python {platform.python_version()}",
                           f"moth_ocp {mo.__version__}"]),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--check", action="store_true",
                    help="recompute and compare with the existing file instead of writing it")
    a = ap.parse_args(argv)
    data = build()
    if a.check:
        old = np.load(a.out, allow_pickle=False)
        d = np.abs(old["xf"] - data["xf"]) / data["state_scale"]
        same_inputs = np.array_equal(old["x0"], data["x0"]) and np.array_equal(old["u"], data["u"])
        print(f"inputs identical: {same_inputs}; max |xf_old - xf_new| / range: {d.max():.3e}")
        return 0 if same_inputs and d.max() <= AGREEMENT_LIMIT else 1
    np.savez_compressed(a.out, **data)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parent.parent))  # run from a clone without installing
    sys.exit(main())
