"""Real-time-iteration MPC: one Gauss-Newton SQP step per stroke on a condensed QP.

The optimal control problem is the Ipopt MPC's (:class:`MPCController`: same prediction model, one
3-stage Radau IIA step per stroke, same cost, bounds and force-vector controls), written in the
multiple-shooting layout: the stroke-end states s_1..s_H and the Radau stage states of every
stroke are decision variables next to the controls.  Each stroke:

1. *linearise* (one compiled C function, generated from the CasADi graph): at the shifted previous
   iterate, the collocation equations of every stroke are linearised and solved for the stage and
   end-state increments as affine functions of the start-state and control increments ("lifted"
   collocation: one Newton step on the stages per SQP step); the shooting gaps, the Gauss-Newton
   Hessian of the tracking and rate cost and the linearised force-disk constraint are condensed
   onto the 3H control increments (initial-value embedding: s_0 is the measured state);
2. *solve* the dense QP (3H variables; ``daqp`` by default, any CasADi ``conic`` plugin works);
3. take the full step, apply the first control, shift the iterate by one stroke.

The force disk |(Fx, Fy)| <= F_max enters linearised (the SQP constraint) plus the tangent octagon,
both outer approximations; the applied force is clipped to F_max.  Units as in :mod:`._mpc`.
"""

from __future__ import annotations

import ctypes
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._util import build_shared_library, interruptible
from ..model import NU, NX
from ..ocp import NLP_STATE_SCALE, RADAU_A, force_vector_rhs
from ._checks import check_positive as _check_positive
from ._mpc import MPCController, MPCSettings, PredictionModel, _to_controls

__all__ = ["RTISettings", "RTIController"]


@dataclass(frozen=True)
class RTISettings:
    """Real-time-iteration MPC settings.

    mpc: the optimal control problem (horizon, weights, bounds), shared with :class:`MPCSettings`
        (its Ipopt options are unused).
    qp_solver: CasADi ``conic`` plugin for the dense condensed QP (``daqp``, ``qpoases``, ...).
    first_iterations: SQP iterations at the first decision after a reset (cold start); afterwards
        one per stroke (the real-time iteration).
    iterations: SQP iterations per later decision (1 = RTI).
    cold_start: how the first decision after a reset is solved: ``"ipopt"`` (the converged Ipopt MPC
        of the same problem, once; the default: the problem is non-convex and SQP from hover
        thrust can stop in a worse local minimum) or ``"sqp"`` (``first_iterations`` SQP steps).
    first_max_step: trust region (a box on the scaled control step) of the cold-start iterations,
        which start far from the solution (full steps there can diverge); the real-time iterations
        take full steps.
    """

    mpc: MPCSettings = MPCSettings()
    qp_solver: str = "daqp"
    first_iterations: int = 15
    iterations: int = 1
    first_max_step: float = 0.2
    cold_start: str = "ipopt"

    def __post_init__(self) -> None:
        if not isinstance(self.mpc, MPCSettings):
            raise TypeError(f"RTISettings.mpc must be an MPCSettings, got {type(self.mpc).__name__}")
        _check_positive("RTISettings", "first_iterations", self.first_iterations, integer=True)
        _check_positive("RTISettings", "iterations", self.iterations, integer=True)
        _check_positive("RTISettings", "first_max_step", self.first_max_step)
        if self.cold_start not in ("ipopt", "sqp"):
            raise ValueError(f"RTISettings.cold_start must be 'ipopt' or 'sqp', got {self.cold_start!r}")
        if not isinstance(self.qp_solver, str) or not self.qp_solver:
            raise ValueError(f"RTISettings.qp_solver must be a conic plugin name, got {self.qp_solver!r}")


_OCT = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]]) / math.sqrt(2.0)
_LIBS: dict = {}
_LOCK = threading.Lock()


def _stroke_function(model: PredictionModel, H: int, vscale: np.ndarray) -> ca.Function:
    """The collocation equations of the H strokes and their Jacobians (SX, compiled).

    Inputs: sigma (8, H) start states, zeta (24, H) stage states (both scaled by NLP_STATE_SCALE),
    w (3, H) scaled controls.  Outputs: G (24, H) residuals (scaled like the Ipopt MPC's),
    Gz (24, 24 H), Gs (24, 8 H), Gw (24, 3 H): the Jacobians of stroke k side by side.
    """
    f = force_vector_rhs(model.params)
    xsc = ca.DM(NLP_STATE_SCALE)
    steps = model.stroke_steps
    if len(steps) != 1:
        raise ValueError("RTIController supports the one-Radau-step-per-stroke PredictionModel only")
    h = steps[0]
    sig = ca.SX.sym("sig", NX)
    zet = ca.SX.sym("zet", 3 * NX)
    w = ca.SX.sym("w", NU)
    xs = xsc * sig
    z = [xsc * zet[NX * i: NX * (i + 1)] for i in range(3)]
    v = w * ca.DM(vscale)
    fz = [f(zi, v) for zi in z]
    G = ca.vertcat(*[(z[i] - xs - h * sum(RADAU_A[i, j] * fz[j] for j in range(3))) / xsc for i in range(3)])
    one = ca.Function("stroke_jac", [sig, zet, w],
                      [G, ca.densify(ca.jacobian(G, zet)), ca.densify(ca.jacobian(G, sig)),
                       ca.densify(ca.jacobian(G, w))])
    Sg = ca.SX.sym("sigma", NX, H)
    Z = ca.SX.sym("zeta", 3 * NX, H)
    Wv = ca.SX.sym("w", NU, H)
    outs = [one(Sg[:, k], Z[:, k], Wv[:, k]) for k in range(H)]
    return ca.Function("moth_rti_jac", [Sg, Z, Wv], [ca.horzcat(*[o[i] for o in outs]) for i in range(4)],
                       ["sigma", "zeta", "w"], ["G", "Gz", "Gs", "Gw"])


def _compiled(model: PredictionModel, H: int, vscale: np.ndarray):
    """(ctypes library, Function, work sizes) of the compiled stroke Jacobians, cached per problem."""
    key = (model, H, tuple(vscale))
    with _LOCK:
        hit = _LIBS.get(key)
        if hit is not None:
            return hit
        fun = _stroke_function(model, H, vscale)
        cg = ca.CodeGenerator("moth_rti_jac", {"with_header": False, "casadi_real": "double",
                                               "casadi_int": "long long int"})
        cg.add(fun)
        lib = ctypes.CDLL(str(build_shared_library(cg.dump(), "moth_rti_jac", ["-O2", "-fPIC", "-shared"],
                                                   what="the RTI Jacobians")))
        lib.moth_rti_jac.restype = ctypes.c_int
        lib.moth_rti_jac.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                     ctypes.c_int]
        sz = [ctypes.c_longlong() for _ in range(4)]
        lib.moth_rti_jac_work(*[ctypes.byref(x) for x in sz])
        hit = (lib, fun, [x.value for x in sz])
        _LIBS[key] = hit
        return hit


def _step_library():
    """The compiled ``_rti_step.c`` linked to CasADi's DAQP, or None where it cannot be built."""
    with _LOCK:
        if "step" in _LIBS:
            return _LIBS["step"]
        lib = None
        try:
            cdir = Path(ca.__file__).parent
            src = (Path(__file__).with_name("_rti_step.c")).read_text()
            path = build_shared_library(src, "moth_rti_step",
                                        ["-O2", "-fPIC", "-shared", f"-I{cdir / 'include'}", "-DLINK_DAQP"],
                                        link_flags=("-Wl,--no-as-needed", f"-L{cdir}", "-ldaqp",
                                                    f"-Wl,-rpath,{cdir}"),
                                        what="the RTI step")
            ctypes.CDLL(str(cdir / "libdaqp.so"), mode=ctypes.RTLD_GLOBAL)
            lib = ctypes.CDLL(str(path))
            lib.moth_rti_step.restype = ctypes.c_int
            lib.moth_rti_step.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 15 + [ctypes.c_double] + \
                [ctypes.c_void_p] * 4
        except (OSError, RuntimeError):
            lib = None  # no compiler or no DAQP: the numpy + CasADi conic path
        _LIBS["step"] = lib
        return lib


class RTIController:
    """Real-time-iteration MPC (see the module docstring); the Controller protocol.

    ``step(x, t, goal) -> controls (3,)`` with goal (horizon, 8) at the next stroke ends.
    ``last_solve_time`` (s) is the whole decision (linearisation, QP, update, shift);
    ``last_qp_time`` the QP alone; ``last_status`` the QP solver's status.
    """

    def __init__(self, model: PredictionModel | None = None, settings: RTISettings | None = None) -> None:
        self.model = PredictionModel() if model is None else model
        self.settings = RTISettings() if settings is None else settings
        s = self.settings.mpc
        self.period = self.model.params.dt
        self.H = H = s.horizon
        fmax = s.F[1]
        tmax = max(abs(s.tau[0]), abs(s.tau[1]), 1.0)
        self.vscale = np.array([fmax, fmax, tmax])
        self._lib, self._fun, sz = _compiled(self.model, H, self.vscale)
        nw = NU * H
        self._iw = np.zeros(max(sz[2], 1), dtype=np.int64)
        self._w = np.zeros(max(sz[3], 1))
        self._ins = [np.zeros((NX, H), order="F"), np.zeros((3 * NX, H), order="F"),
                     np.zeros((NU, H), order="F")]
        self._outs = [np.zeros((3 * NX, H), order="F"), np.zeros((3 * NX, 3 * NX * H), order="F"),
                      np.zeros((3 * NX, NX * H), order="F"), np.zeros((3 * NX, NU * H), order="F")]
        self._arg = (ctypes.c_void_p * max(sz[0], 3))(*[a.ctypes.data for a in self._ins])
        self._res = (ctypes.c_void_p * max(sz[1], 4))(*[a.ctypes.data for a in self._outs])
        # Least-squares weights: tracking sqrt(w fac) * scale per stroke end; rate residual matrix.
        wq = np.sqrt(np.asarray(s.weights))
        self._sq = np.stack([wq * math.sqrt(s.terminal_factor if k == H - 1 else 1.0) for k in range(H)])
        rw = np.sqrt(np.asarray(s.rate_weight))
        E = np.zeros((nw, nw))
        for k in range(H):
            E[NU * k: NU * (k + 1), NU * k: NU * (k + 1)] = np.diag(rw)
            if k:
                E[NU * k: NU * (k + 1), NU * (k - 1): NU * k] = -np.diag(rw)
        self._E = E
        self._HE = 2.0 * E.T @ E
        A = np.zeros((5 * H, nw))
        for k in range(H):
            A[5 * k + 1: 5 * k + 5, NU * k: NU * k + 2] = _OCT
        self._A = A
        self.qp = ca.conic("moth_rti", self.settings.qp_solver,
                           {"h": ca.Sparsity.dense(nw, nw), "a": ca.Sparsity.dense(5 * H, nw)},
                           _qp_options(self.settings.qp_solver))
        self.lbw = np.tile([-1.0, -1.0, s.tau[0] / tmax], H)
        self.ubw = np.tile([1.0, 1.0, s.tau[1] / tmax], H)
        self._step_lib = _step_library() if self.settings.qp_solver == "daqp" and H <= 8 else None
        if self._step_lib is not None:
            self._dW = np.zeros(nw)
            self._dS = np.zeros((NX, H), order="F")
            self._dK = np.zeros((3 * NX, H), order="F")
            self._sqc = np.ascontiguousarray(self._sq)
            self._xsc = np.ascontiguousarray(NLP_STATE_SCALE, dtype=np.float64)
            self._rwc = np.ascontiguousarray(np.sqrt(np.asarray(s.rate_weight)))
            self._HEc = np.asfortranarray(self._HE)
            self._lbwc = np.ascontiguousarray(self.lbw)
            self._ubwc = np.ascontiguousarray(self.ubw)
            self._cbuf = (np.zeros((NU, H), order="F"), np.zeros((NX, H), order="F"),
                          np.zeros((3 * NX, H), order="F"), np.zeros((H, NX)), np.zeros(NU))
            self._it = ctypes.c_int(0)
            Wb, Sb, Kb, gb, pb = self._cbuf
            self._cptr_in = tuple(a.ctypes.data for a in (
                *self._outs, Sb, Kb, Wb, gb, pb, self._sqc, self._xsc, self._rwc, self._HEc,
                self._lbwc, self._ubwc))
            self._cptr_out = (self._dW.ctypes.data, self._dS.ctypes.data, self._dK.ctypes.data,
                              ctypes.addressof(self._it))
        self.reset()

    def reset(self) -> None:
        """Forget the iterate (the next decision cold-starts from gravity-cancelling controls)."""
        self._S: np.ndarray | None = None
        self._w_prev: np.ndarray | None = None
        self.last_solve_time = 0.0
        self.last_qp_time = 0.0
        self.last_status = ""
        self.last_iterations = 0

    def _cold_start(self, x: np.ndarray) -> None:
        p = self.model.params
        weight = (p.m1 + p.m2) * p.g
        alpha = math.pi / 2 - x[4]
        w = np.array([weight * math.cos(alpha), weight * math.sin(alpha), 0.0]) / self.vscale
        sx = x / NLP_STATE_SCALE
        self._W = np.tile(w[:, None], (1, self.H))
        self._S = np.tile(sx[:, None], (1, self.H))
        self._K = np.tile(sx[:, None], (3, self.H))
        self._w_prev = w

    def _ipopt_start(self, x: np.ndarray, goal: np.ndarray) -> None:
        if getattr(self, "_ipopt", None) is None:
            self._ipopt = MPCController(self.model, self.settings.mpc)
        m = self._ipopt
        m.reset()
        m.step(x, 0.0, goal)
        self._cold_start(x)
        if m._x is not None:
            H = self.H
            self._W = m._x[: NU * H].reshape(H, NU).T.copy()
            z = (m._x[NU * H:].reshape(-1, NX) * NLP_STATE_SCALE + x) / NLP_STATE_SCALE
            self._K = z.reshape(H, 3 * NX).T.copy()
            self._S = self._K[2 * NX:].copy()

    def _shift(self, x: np.ndarray) -> None:
        W, S, K = self._W, self._S, self._K
        assert S is not None  # shifted only after a start
        sx = x / NLP_STATE_SCALE
        pred = S[:, 0].copy()
        self._W = np.concatenate([W[:, 1:], W[:, -1:]], axis=1)
        last = S[:, -1:] + (S[:, -1:] - (S[:, -2:-1] if self.H > 1 else pred[:, None]))
        self._S = np.concatenate([S[:, 1:], last], axis=1)
        dK = np.tile(S[:, -1:] - (S[:, -2:-1] if self.H > 1 else pred[:, None]), (3, 1))
        K = np.concatenate([K[:, 1:], K[:, -1:] + dK], axis=1)
        # The first stroke starts at the measurement, not at the prediction: translate its stages.
        K[:, 0] += np.tile(sx - pred, 3)
        self._K = K

    def _sqp_step(self, x: np.ndarray, goal: np.ndarray, max_step: float = math.inf) -> str:
        if self._step_lib is not None:
            return self._sqp_step_c(x, goal, max_step)
        return self._sqp_step_py(x, goal, max_step)

    def _jacobians(self, x: np.ndarray) -> None:
        sig, zet, wv = self._ins
        assert self._S is not None  # linearised only after a start
        sig[:, 0] = x / NLP_STATE_SCALE
        sig[:, 1:] = self._S[:, :-1]
        zet[:] = self._K
        wv[:] = self._W
        if self._lib.moth_rti_jac(ctypes.addressof(self._arg), ctypes.addressof(self._res),
                                  self._iw.ctypes.data, self._w.ctypes.data, 0):
            raise RuntimeError("the RTI Jacobian function failed")

    def _sqp_step_c(self, x: np.ndarray, goal: np.ndarray, max_step: float) -> str:
        """The SQP step in C (``_rti_step.c``: condensing and DAQP), same maths as ``_sqp_step_py``."""
        H = self.H
        assert self._step_lib is not None  # _sqp_step calls this only with the C step
        self._jacobians(x)
        t0 = time.perf_counter()
        Wb, Sb, Kb, gb, pb = self._cbuf
        Wb[:] = self._W
        Sb[:] = self._S
        Kb[:] = self._K
        gb[:] = goal
        pb[:] = self._w_prev
        flag = self._step_lib.moth_rti_step(H, *self._cptr_in, float(max_step), *self._cptr_out)
        self.last_qp_time += time.perf_counter() - t0
        if flag < 1 or not np.all(np.isfinite(self._dW)):
            raise FloatingPointError(f"RTI QP failed (DAQP exit flag {flag})")
        self._W = Wb + self._dW.reshape(NU, H, order="F")
        self._S = Sb + self._dS
        self._K = Kb + self._dK
        return "optimal" if flag == 1 else f"daqp:{flag}"

    def _sqp_step_py(self, x: np.ndarray, goal: np.ndarray, max_step: float = math.inf) -> str:
        """The SQP step with numpy condensing and the CasADi conic plugin ``settings.qp_solver``."""
        H, xsc = self.H, NLP_STATE_SCALE
        S, K, W = self._S, self._K, self._W
        assert S is not None and self._w_prev is not None  # an iterate exists after a start
        self._jacobians(x)
        G, Gz, Gs, Gw = self._outs
        nz = 3 * NX
        Gz3 = Gz.reshape(nz, nz, H, order="F").transpose(2, 0, 1)
        rhs = np.concatenate([G.T[:, :, None], Gs.reshape(nz, NX, H, order="F").transpose(2, 0, 1),
                              Gw.reshape(nz, NU, H, order="F").transpose(2, 0, 1)], axis=2)
        D = -np.linalg.solve(Gz3, rhs)  # (H, 24, 1 + 8 + 3): stage increments per stroke
        nw = NU * H
        c_s = np.zeros(NX)
        M_s = np.zeros((NX, nw))
        cS = np.empty((H, NX))
        MS = np.empty((H, NX, nw))
        cK = np.empty((H, nz))
        MK = np.empty((H, nz, nw))
        for k in range(H):
            Dk = D[k]
            cz = Dk[:, 0] + Dk[:, 1:1 + NX] @ c_s
            Mz = Dk[:, 1:1 + NX] @ M_s
            Mz[:, NU * k: NU * (k + 1)] += Dk[:, 1 + NX:]
            cK[k], MK[k] = cz, Mz
            c_s = K[2 * NX:, k] + cz[2 * NX:] - S[:, k]
            M_s = Mz[2 * NX:]
            cS[k], MS[k] = c_s, M_s
        Wf = W.ravel(order="F")
        # Gauss-Newton: tracking residuals sq * (x_end - goal) and the rate residuals E dW + r_rate.
        scale = self._sq * xsc
        r0 = (self._sq * ((S.T + cS) * xsc - goal)).ravel()
        R = (scale[:, :, None] * MS).reshape(H * NX, nw)
        wl = np.concatenate([self._w_prev[:, None], W[:, :-1]], axis=1)
        rr = (np.sqrt(np.asarray(self.settings.mpc.rate_weight))[:, None] * (W - wl)).ravel(order="F")
        Hq = 2.0 * R.T @ R + self._HE
        g = 2.0 * R.T @ r0 + 2.0 * self._E.T @ rr
        A = self._A.copy()
        ubA = np.empty(5 * H)
        for k in range(H):
            wk = W[:2, k]
            A[5 * k, NU * k: NU * k + 2] = 2.0 * wk
            ubA[5 * k] = 1.0 - wk @ wk
            ubA[5 * k + 1: 5 * k + 5] = 1.0 - _OCT @ wk
        with interruptible():  # a conic plugin may swallow a Ctrl-C as a failed solve: raise it after
            t0 = time.perf_counter()
            r = self.qp(h=Hq, g=g, a=A, lba=-np.inf, uba=ubA, lbx=np.maximum(self.lbw - Wf, -max_step),
                        ubx=np.minimum(self.ubw - Wf, max_step))
            self.last_qp_time += time.perf_counter() - t0
        st = self.qp.stats()
        dw = np.array(r["x"]).ravel()
        if not np.all(np.isfinite(dw)):
            raise FloatingPointError("RTI QP returned a non-finite step")
        self._W = (Wf + dw).reshape(NU, H, order="F")
        self._S = S + (cS + MS @ dw).T
        self._K = K + (cK + MK @ dw).T
        return str(st.get("return_status", "success" if st.get("success", True) else "failed"))

    def step(self, x: ArrayLike, t: float, goal: ArrayLike) -> np.ndarray:
        """One real-time iteration from state x (8,) to goal (horizon, 8); returns (F, alpha, tau)."""
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64).reshape(self.H, NX)
        self.last_qp_time = 0.0
        if self._S is None and self.settings.cold_start == "ipopt":
            self._ipopt_start(x, goal)
            n, step = 0, math.inf
            status = "ipopt:" + self._ipopt.last_status
        elif self._S is None:
            self._cold_start(x)
            n = self.settings.first_iterations
            step = self.settings.first_max_step
        else:
            self._shift(x)
            n = self.settings.iterations
            step = math.inf
        try:
            for _ in range(n):
                status = self._sqp_step(x, goal, step)
        except FloatingPointError:
            self._cold_start(x)
            status = "reset"
        assert self._S is not None  # every branch above starts or keeps an iterate
        if not (np.all(np.isfinite(self._S)) and np.all(np.isfinite(self._K))):
            self._cold_start(x)
            status = "reset"
        w = self._W[:, 0].copy()
        nrm = math.hypot(w[0], w[1])
        if nrm > 1.0:
            w[:2] /= nrm
        self._w_prev = self._W[:, 0].copy()
        self.last_status = status
        self.last_iterations = n
        self.last_solve_time = time.perf_counter() - t0
        return _to_controls(w * self.vscale)


def _qp_options(plugin: str) -> dict[str, Any]:
    opts: dict[str, Any] = {"error_on_fail": False}
    if plugin == "qpoases":
        opts.update({"printLevel": "none", "sparse": False})
    elif plugin in ("osqp",):
        opts.update({"verbose": False, "osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9}})
    elif plugin == "daqp":
        pass
    return opts
