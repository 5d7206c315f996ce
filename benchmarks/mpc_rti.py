"""Benchmark of issue 12, part 3: real-time-iteration MPC against the converged Ipopt MPC, one run.

    .venv/bin/python -m benchmarks.mpc_rti [--duration 4] [--phase-seed 3] [--repeats 2]

Flower task with phases drawn from ``--phase-seed`` (built here: y_g = sum_f (1/f) sin(2 pi f t +
phi_f), its derivative for ydot_g; phase seed 0 = all phases zero, the library's flower_task).
Both controllers run on the same plant (CVODES reference), nominal and with the heavier, noisy moth
(``--mass-factor 1.2 --noise 1`` of ``moth-ocp mpc``); each closed loop is repeated ``--repeats``
times, interleaved, and the per-stroke compute times of the fastest repeat (by median) are kept.
Reports RMS tracking error from ``--rms-from`` s on, per-stroke compute time percentiles (wall, and
the CPU time of the deciding thread with the strokes where the two differ by over 1 ms: time spent
waiting for a core), and the RTI/Ipopt ratios against the targets.  The first stroke of each run is
the cold start (for RTI the converged Ipopt MPC) and counts in the percentiles.  JSON goes to
benchmarks/results/mpc_rti.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from moth_ocp import mpc
from moth_ocp.model import MothParams

NOISE_UNIT = (1e-3, 1e-1, 1e-3, 1e-1, 1e-3, 1e-1, 1e-3, 1e-1)  # moth-ocp mpc --noise 1


def flower_with_phases(duration: float, phase_seed: int) -> mpc.Task:
    fr = np.asarray(mpc.FLOWER_FREQUENCIES)
    ph = (np.zeros_like(fr) if phase_seed == 0
          else np.random.default_rng(phase_seed).uniform(0, 2 * np.pi, fr.size))
    base = mpc.rest_state(math.pi / 4)

    def ref(t):
        t = np.asarray(t, dtype=np.float64)[:, None]
        arg = 2 * np.pi * fr * t + ph
        out = np.tile(base, (t.shape[0], 1))
        out[:, 2] = np.sum(np.sin(arg) / fr, axis=1) - np.sum(np.sin(ph) / fr)  # starts at y = 0
        out[:, 3] = np.sum(2 * np.pi * np.cos(arg), axis=1)
        return out

    return mpc.Task(f"flower(phase_seed={phase_seed})", base.copy(), ref, float(duration))


class _CPUTimed:
    """The controller, with the CPU time of this thread per decision recorded next to its wall time
    (``last_solve_time``): where the two differ, the process waited for a core."""

    def __init__(self, ctrl) -> None:
        self._c = ctrl
        self.cpu: list[float] = []
        self.ivcsw: list[int] = []

    def __getattr__(self, name):
        return getattr(self._c, name)

    def reset(self) -> None:
        self.cpu, self.ivcsw = [], []
        self._c.reset()

    def step(self, x, t, goal):
        r0 = resource.getrusage(resource.RUSAGE_THREAD).ru_nivcsw
        c0 = time.thread_time()
        u = self._c.step(x, t, goal)
        self.cpu.append(time.thread_time() - c0)
        self.ivcsw.append(resource.getrusage(resource.RUSAGE_THREAD).ru_nivcsw - r0)
        return u


def run_one(task, ctrl, sim_settings, rms_from: float) -> dict:
    timed = _CPUTimed(ctrl)
    t0 = time.perf_counter()
    res = mpc.run_closed_loop(task, timed, mpc.PlantSimulator(sim_settings))
    wall = time.perf_counter() - t0
    sel = res.t >= rms_from
    err = res.x[sel] - res.goal[sel]
    st = res.stroke_time
    finite = bool(np.all(np.isfinite(res.x)))
    out = {"rms_from_s": rms_from,
           "rms_y_cm": float(np.sqrt(np.mean(err[:, 2] ** 2))),
           "rms_x_cm": float(np.sqrt(np.mean(err[:, 0] ** 2))),
           "rms_theta_rad": float(np.sqrt(np.mean(err[:, 4] ** 2))),
           "max_abs_y_err_cm": float(np.max(np.abs(err[:, 2]))),
           "rms_y_all_cm": res.rms["y"],
           "stroke_ms": {"median": float(np.median(st) * 1e3), "p90": float(np.percentile(st, 90) * 1e3),
                         "p99": float(np.percentile(st, 99) * 1e3), "max": float(st.max() * 1e3),
                         "first": float(st[0] * 1e3)},
           "stroke_ms_after_first": {"median": float(np.median(st[1:]) * 1e3),
                                     "p99": float(np.percentile(st[1:], 99) * 1e3),
                                     "max": float(st[1:].max() * 1e3)},
           "strokes": int(len(st)), "finite": finite, "wall_s": wall,
           "statuses": {str(k): int(v) for k, v in zip(*np.unique(res.status.astype(str), return_counts=True),
                                                       strict=True)}}
    # CPU time of the deciding thread per stroke (same grouping as stroke_time) and the involuntary
    # context switches (preemptions) in it: wall >> CPU in a stroke means it waited for a core
    per = len(res.solve_time) // len(st)
    cpu = np.asarray(timed.cpu).reshape(len(st), per).sum(axis=1)
    sw = np.asarray(timed.ivcsw).reshape(len(st), per).sum(axis=1)
    waited = st - cpu > 1e-3
    out["stroke_cpu_ms"] = {"median": float(np.median(cpu) * 1e3), "p90": float(np.percentile(cpu, 90) * 1e3),
                            "p99": float(np.percentile(cpu, 99) * 1e3), "max": float(cpu.max() * 1e3),
                            "first": float(cpu[0] * 1e3)}
    out["strokes_waiting_over_1ms"] = {"n": int(waited.sum()),
                                       "with_preemption": int(np.sum(waited & (sw > 0))),
                                       "wall_ms": [float(v * 1e3) for v in st[waited]][:20],
                                       "cpu_ms": [float(v * 1e3) for v in cpu[waited]][:20]}
    if hasattr(ctrl, "last_qp_time"):
        out["note"] = "stroke time = whole decision: linearisation, condensing, QP, update, shift"
    # diverged: tracking error beyond 10 cm (the flower's amplitude is ~ 8 cm)
    out["diverged"] = (not finite) or out["max_abs_y_err_cm"] > 10.0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=4.0, help="flower task length, s")
    ap.add_argument("--phase-seed", type=int, default=3)
    ap.add_argument("--horizon", type=int, default=4)
    ap.add_argument("--qp-solver", default="daqp")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rms-from", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0, help="plant noise seed")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "mpc_rti.json"))
    a = ap.parse_args(argv)
    if not 0.0 <= a.rms_from < a.duration:
        ap.error(f"--rms-from ({a.rms_from:g} s) must be in [0, --duration) = [0, {a.duration:g}) s")
    task = flower_with_phases(a.duration, a.phase_seed)
    s = mpc.MPCSettings(horizon=a.horizon)
    ctrls = {"ipopt_mpc": mpc.MPCController(mpc.PredictionModel(), s),
             "rti": mpc.RTIController(mpc.PredictionModel(), mpc.RTISettings(mpc=s, qp_solver=a.qp_solver))}
    p = MothParams()
    heavy = p.replace(rho_head=p.rho_head * 1.2, rho_butt=p.rho_butt * 1.2)
    cases = {"nominal": mpc.SimulatorSettings(seed=a.seed),
             "mass1.2_noise1": mpc.SimulatorSettings(params=heavy, noise_std=NOISE_UNIT, seed=a.seed)}
    result = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "loadavg_start": os.getloadavg()},
              "args": vars(a), "task": task.name, "cases": {}}
    for case, sim in cases.items():
        best: dict = {}
        for _ in range(a.repeats):
            for name, ctrl in ctrls.items():  # interleaved
                r = run_one(task, ctrl, sim, a.rms_from)
                if name not in best or r["stroke_ms"]["median"] < best[name]["stroke_ms"]["median"]:
                    best[name] = r
        ip, rt = best["ipopt_mpc"], best["rti"]
        cmp_ = {"rms_y_ratio_rti_over_ipopt": rt["rms_y_cm"] / ip["rms_y_cm"],
                "median_speedup_ipopt_over_rti": ip["stroke_ms"]["median"] / rt["stroke_ms"]["median"],
                "targets": {"rms_y_ratio_max": 1.2, "median_speedup_min": 10.0, "rti_p99_ms_max": 3.0}}
        cmp_["met"] = {"rms_y": cmp_["rms_y_ratio_rti_over_ipopt"] <= 1.2,
                       "speedup": cmp_["median_speedup_ipopt_over_rti"] >= 10.0,
                       "p99": rt["stroke_ms"]["p99"] <= 3.0, "no_divergence": not rt["diverged"]}
        result["cases"][case] = {**best, "comparison": cmp_}
        for name, r in best.items():
            sm = r["stroke_ms"]
            print(f"{case:15s} {name:9s}: RMS y (t >= {a.rms_from:g} s) {r['rms_y_cm']:.4f} cm  x "
                  f"{r['rms_x_cm']:.4f} cm  theta {r['rms_theta_rad']:.4f} rad   per stroke median "
                  f"{sm['median']:.3f} ms  p90 {sm['p90']:.3f}  p99 {sm['p99']:.3f}  max {sm['max']:.1f}"
                  f"  diverged {r['diverged']}")
            c, wt = r["stroke_cpu_ms"], r["strokes_waiting_over_1ms"]
            print(f"{'':15s} {'':9s}  CPU per stroke median {c['median']:.3f} ms  p99 {c['p99']:.3f}  max "
                  f"{c['max']:.1f}; strokes with wall - CPU > 1 ms: {wt['n']} ({wt['with_preemption']} "
                  "preempted)")
        print(f"{case:15s} RTI/Ipopt RMS y {cmp_['rms_y_ratio_rti_over_ipopt']:.3f} (<= 1.2), "
              f"speedup {cmp_['median_speedup_ipopt_over_rti']:.1f}x (>= 10), met {cmp_['met']}")
    result["machine"]["loadavg_end"] = os.getloadavg()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2))
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
