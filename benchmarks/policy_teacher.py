"""Does the fast teacher (:class:`moth_ocp.policy.SQPTeacher`, converged Gauss-Newton SQP on the RTI
controller's QP) give the Ipopt MPC's labels?  Both label the same states: a learner policy flies
flower tasks (DAgger-style: per stroke the learner's control, or with probability ``--beta`` the
Ipopt MPC's), and at every stroke both teachers solve from the plant's state with the control applied
last, each warm-started from its own previous solution, as in the data generator.

    python -m benchmarks.policy_teacher [--policy benchmarks/results/policy/flower_policy.npz]
        [--rollouts 6] [--duration 1.0] [--seed 7] [--out benchmarks/results/policy_teacher.json]

Reported: the absolute differences of the scaled first-stroke controls (Fx/F_max, Fy/F_max,
tau/tau_max) - median, 99th percentile, max, the share of states within 1e-4 and 1e-3 - SQP
iterations, Ipopt fallbacks and the compute per label of each teacher.  The rollouts use data phase
seeds (0..99; never the benchmark's held-out 1000..) and the data's perturbations.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
import time

import numpy as np


def compare(policy_path: str, rollouts: int, duration: float, seed: int, beta: float) -> dict:
    from moth_ocp import control, policy
    from moth_ocp.policy._data import _draws

    spec = policy.PolicyDataSpec(kind="mpc", n_rollouts=rollouts, duration=duration, seed=seed)
    diffs, iters, t_ipopt, t_sqp, status_ipopt, n_states = [], [], [], [], [], 0
    fallbacks = 0
    for i in range(rollouts):
        d = _draws(spec, i)
        task = control.flower_task(duration=duration, phase_seed=d["phase_seed"])
        model = control.PredictionModel()
        dt = model.params.dt
        mpc = control.MPCController(model)
        teacher = policy.SQPTeacher(model)
        learner = policy.PolicyController(policy_path, sparse=False)
        sim = control.PlantSimulator(control.SimulatorSettings(
            params=policy.plant_params(d["mass_factor"]),
            noise_std=tuple(d["noise"] * s for s in policy.NOISE_UNIT), seed=d["plant_seed"]))
        rng = np.random.default_rng([seed, 99, i])
        x = task.x0 + d["offset"]
        w_prev = policy.initial_w_prev(x, model.params)
        for k in range(int(round(duration / dt))):
            t = k * dt
            goal = task.goal(t + dt * np.arange(1, mpc.H + 1))
            if mpc._x is not None:
                mpc._w_prev = w_prev
                teacher._w_prev = w_prev
            u_mpc = mpc.step(x, t, goal)
            w_mpc = np.asarray(mpc._w_prev, float).copy()
            teacher.step(x, t, goal)
            w_sqp = teacher.first_controls_scaled
            if mpc.last_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
                diffs.append(np.abs(w_sqp - w_mpc))
                iters.append(teacher.last_iterations)
                t_ipopt.append(mpc.last_solve_time)
                t_sqp.append(teacher.last_solve_time)
            status_ipopt.append(mpc.last_status)
            n_states += 1
            if rng.random() >= beta:
                learner._w_prev = w_prev
                u = learner.step(x, t, goal)
            else:
                u = u_mpc
            w_prev = policy.labels_from_controls(u)
            try:
                x = sim.advance(x, u, dt)
            except RuntimeError:
                break
            if policy._fly._lost(x - task.goal([t + dt])[0], policy.DIVERGENCE_LIMITS):
                break
        fallbacks += teacher.fallbacks
        print(f"rollout {i}: {n_states} states so far", file=sys.stderr, flush=True)
    D = np.array(diffs)
    m = D.max(axis=1)
    return {"states": n_states, "compared": int(len(D)),
            "ipopt_not_solved": int(sum(s not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
                                        for s in status_ipopt)),
            "abs_diff_scaled_controls": {
                "median": np.median(D, axis=0).tolist(), "p99": np.percentile(D, 99, axis=0).tolist(),
                "max": D.max(axis=0).tolist(),
                "columns": ["Fx_over_Fmax", "Fy_over_Fmax", "tau_over_taumax"]},
            "share_within_1e-4": float(np.mean(m < 1e-4)), "share_within_1e-3": float(np.mean(m < 1e-3)),
            "share_within_1e-2": float(np.mean(m < 1e-2)),
            "sqp_iterations": {"median": float(np.median(iters)), "max": int(np.max(iters))},
            "sqp_fallbacks_to_ipopt": int(fallbacks),
            "label_time_s": {"ipopt_median": float(np.median(t_ipopt)), "sqp_median": float(np.median(t_sqp)),
                             "ipopt_total": float(np.sum(t_ipopt)), "sqp_total": float(np.sum(t_sqp))}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="benchmarks/results/policy/flower_policy.npz")
    ap.add_argument("--rollouts", type=int, default=6)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--beta", type=float, default=0.5)
    ap.add_argument("--out", default="benchmarks/results/policy_teacher.json")
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    res = compare(a.policy, a.rollouts, a.duration, a.seed, a.beta)
    cmd = "python -m benchmarks.policy_teacher " + " ".join(argv if argv is not None else sys.argv[1:])
    out = {"issue": 11,
           "what": "SQPTeacher labels vs the Ipopt MPC's first-stroke controls on the same states",
           "policy": a.policy, "policy_sha256": hashlib.sha256(open(a.policy, "rb").read()).hexdigest(),
           "rollouts": a.rollouts, "duration_s": a.duration, "seed": a.seed,
           "beta": a.beta, "command": cmd,
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                       "note": "2 cores shared with other jobs: timings are upper bounds"},
           "wall_s": time.perf_counter() - t0, **res}
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(json.dumps({k: out[k] for k in ("compared", "share_within_1e-4", "share_within_1e-3",
                                          "abs_diff_scaled_controls", "sqp_iterations",
                                          "sqp_fallbacks_to_ipopt", "label_time_s")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
