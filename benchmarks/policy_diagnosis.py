"""Issue 11: why the policy's nominal RMS y is about 13x the Ipopt MPC's - measured, channel by channel.

    python -m benchmarks.policy_diagnosis [--policy benchmarks/results/policy/flower_policy.npz]
        [--fit-seeds 700,701] [--seeds 700-707] [--duration 3] [--data DIR] [--workers 2]

All flights are flower tasks on diagnosis phase seeds (default 700..707: neither the data's 0..99, the
build's selection 500..599 nor the benchmark's 1000..1019), the moth starting at rest; RMS figures
are from 1 s on.

1. ``fit``: the MPC flies the nominal moth; on its own states the policy's labels (scaled controls
   Fx / F_max, Fy / F_max, tau / tau_max) against the MPC's: mean and RMS error per channel, and the
   labels' spread.  ``resolution``: how much of the policy's scaled input range (1.0 = the whole
   [-0.5, 0.5]) those nominal inputs span, per input.
2. ``channel_swap``: closed loop with the MPC's forces and the policy's torque, and the policy's
   forces and the MPC's torque: which channel carries the error.
3. ``per_seed``: the policy alone, nominal plant, per seed; the same with its force deviation from
   gravity compensation scaled by ``--gain`` (a lower loop gain), and with the heavier moth (mass 1.2,
   no noise).
4. ``affine_forces`` (with ``--data DIR``, the ``data/`` folder of a ``moth-ocp policy build``): an
   affine least-squares model of the MPC's force labels fitted on the near-nominal rows only, its
   error on the MPC's nominal states of 1.

Writes benchmarks/results/policy_diagnosis.json.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.policy import _seeds  # "1000-1019,7" -> seed list

DT = 0.02




def _rms_after(E: np.ndarray) -> dict:
    """E (n, 8) errors at t = dt, 2 dt, ...: RMS and mean of y, x, theta from 1 s on."""
    e = E[int(round(1.0 / DT)) - 1:]
    return {f"{n}_{k}": float(f(e[:, i])) for n, i in (("y_cm", 2), ("x_cm", 0), ("theta_rad", 4))
            for k, f in (("rms", lambda v: np.sqrt(np.mean(v ** 2))), ("mean", np.mean))}


def flight(policy_path: str, seed: int, duration: float, mode: str, gain: float = 1.0,
           mass: float = 1.0) -> dict:
    """One closed-loop flight.  mode: "mpc" (records the policy's labels on the MPC's states),
    "mpc_forces" (MPC forces, policy torque), "policy_forces" (policy forces, MPC torque), "policy"
    (the policy alone, force deviation from gravity compensation scaled by gain)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from moth_ocp import control, policy

    task = control.flower_task(duration=duration, phase_seed=seed)
    pol = policy.PolicyController(policy_path, sparse=False)
    mpc = control.MPCController() if mode != "policy" else None
    sim = control.PlantSimulator(control.SimulatorSettings(params=policy.plant_params(mass)))
    x = task.x0.copy()
    E, Z, Lm, Lp = [], [], [], []
    w_prev = None
    for k in range(int(round(duration / DT))):
        t = k * DT
        goal = task.goal(t + DT * np.arange(1, pol.H + 1))
        wp = policy.labels_from_controls(pol.step(x, t, goal))
        if mpc is not None:
            if mpc._x is not None:  # the control applied last, as in the data's rollouts
                mpc._w_prev = w_prev
            wm = policy.labels_from_controls(mpc.step(x, t, goal))
        if mode == "mpc":
            w = wm
            Z.append(policy.policy_inputs(x, goal, None, prev_control=False))
            Lm.append(wm)
            Lp.append(wp)
        elif mode == "mpc_forces":
            w = np.r_[wm[:2], wp[2]]
        elif mode == "policy_forces":
            w = np.r_[wp[:2], wm[2]]
        else:
            g = policy.initial_w_prev(x, pol.model.params)  # gravity-cancelling force, scaled
            w = np.r_[g[:2] + gain * (wp[:2] - g[:2]), wp[2]]
        u = policy.controls_from_labels(w)
        w_prev = policy.labels_from_controls(u)
        pol._w_prev = w_prev
        x = sim.advance(x, u, DT)
        E.append(x - task.goal([t + DT])[0])
        if abs(E[-1][4]) > np.pi / 2 or abs(E[-1][0]) > 10 or abs(E[-1][2]) > 10:
            return {"seed": seed, "mode": mode, "gain": gain, "mass": mass, "diverged": True,
                    "diverged_at_s": t + DT}
    out = {"seed": seed, "mode": mode, "gain": gain, "mass": mass, "diverged": False,
           **_rms_after(np.array(E))}
    if mode == "mpc":
        n0 = int(round(1.0 / DT))
        out["inputs"] = np.array(Z[n0:]).tolist()
        out["labels_mpc"] = np.array(Lm[n0:]).tolist()
        out["labels_policy"] = np.array(Lp[n0:]).tolist()
    return out


def _job(a):
    return flight(*a)


def _near_rows(X: np.ndarray, Y: np.ndarray, T: np.ndarray):
    from moth_ocp import policy

    Zd = policy.transform_inputs(X, 4, False, "drift")
    return ((np.abs(Zd[:, 7]) < 0.05) & (np.abs(Zd[:, 6]) < 0.05) & (np.abs(X[:, 10]) < 0.05) & (T >= 0.3)
            & (np.abs(Y[:, 0]) < 0.5) & (np.abs(Y[:, 1]) < 0.5))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="benchmarks/results/policy/flower_policy.npz")
    ap.add_argument("--fit-seeds", default="700,701", help="seeds of the MPC flights (1, 2)")
    ap.add_argument("--seeds", default="700-707", help="seeds of the policy flights (3)")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--gain", type=float, default=0.85)
    ap.add_argument("--data", default=None, help="data/ folder of a 'moth-ocp policy build' (4)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/policy_diagnosis.json")
    a = ap.parse_args(argv)
    from moth_ocp import policy
    from moth_ocp.policy._features import input_columns

    pol = policy.load_policy(a.policy)
    if pol.horizon != 4 or pol.prev_control_input:
        raise SystemExit(f"{a.policy}: the diagnosis expects a horizon-4 policy without the previous control")
    fit_seeds, seeds = _seeds(a.fit_seeds), _seeds(a.seeds)
    used = policy.data_phase_seeds(pol)
    bad = sorted(s for s in set(fit_seeds) | set(seeds)
                 if s in used or 500 <= s <= 599 or 1000 <= s <= 1019)
    if bad:
        raise SystemExit(f"seeds {bad} are data, selection or benchmark seeds; choose diagnosis seeds")
    jobs = [(a.policy, s, a.duration, m) for s in fit_seeds for m in ("mpc", "mpc_forces", "policy_forces")]
    jobs += [(a.policy, s, a.duration, "policy", g, ms) for s in seeds
             for g, ms in ((1.0, 1.0), (a.gain, 1.0), (1.0, 1.2))]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("spawn")) as ex:
        runs = list(ex.map(_job, jobs))
    res: dict = {"issue": 11, "policy": a.policy,
                 "policy_sha256": hashlib.sha256(Path(a.policy).read_bytes()).hexdigest(),
                 "duration_s": a.duration,
                 "seeds": {"fit": fit_seeds, "policy_flights": seeds,
                           "note": "diagnosis seeds: not data (0-99), selection (500-599) or benchmark "
                                   "(1000-1019)"},
                 "command": "python -m benchmarks.policy_diagnosis "
                            + " ".join(sys.argv[1:] if argv is None else argv),
                 "machine": {"cpus": os.cpu_count(), "platform": platform.platform()}}
    # 1. fit on the MPC's nominal states, input resolution
    mp_runs = [r for r in runs if r["mode"] == "mpc" and not r["diverged"]]
    Z = np.concatenate([np.array(r["inputs"]) for r in mp_runs])
    Lm = np.concatenate([np.array(r["labels_mpc"]) for r in mp_runs])
    Lp = np.concatenate([np.array(r["labels_policy"]) for r in mp_runs])
    d = Lp - Lm
    S = pol.x_scaler.transform(pol.network_inputs(Z))
    span = S.max(axis=0) - S.min(axis=0)
    names = pol.meta["input_names"]
    res["fit"] = {"channels": ["Fx_over_Fmax", "Fy_over_Fmax", "tau_over_taumax"],
                  "rows": len(Z), "policy_error_mean": d.mean(0).tolist(),
                  "policy_error_rms": np.sqrt((d ** 2).mean(0)).tolist(),
                  "mpc_label_std": Lm.std(0).tolist(), "mpc_label_mean": Lm.mean(0).tolist(),
                  "mpc_flights": [{k: r[k] for k in r if k not in ("inputs", "labels_mpc", "labels_policy")}
                                  for r in runs if r["mode"] == "mpc"]}
    res["resolution"] = {"span_of_scaled_range": dict(zip(names, span.tolist(), strict=True)),
                         "median_span": float(np.median(span)),
                         "note": "spread of the MPC's nominal inputs (t >= 1 s) in the policy's scaled "
                                 "input range, 1.0 = all of [-0.5, 0.5]"}
    res["channel_swap"] = [r for r in runs if r["mode"] in ("mpc_forces", "policy_forces")]
    res["per_seed"] = [r for r in runs if r["mode"] == "policy"]
    # 4. affine model of the MPC's force labels on the near-nominal rows of a build's data
    if a.data:
        files = sorted(glob.glob(os.path.join(a.data, "*.h5")))
        X, Y, T = [], [], []
        for f in files:
            D = policy.read_policy_data(f)
            ok = D["mpc_ok"].astype(bool)
            X.append(D["inputs"][ok][:, input_columns(4, False)])
            Y.append(D["labels"][ok])
            T.append(D["t"][ok])
        Xa, Ya, Ta = np.concatenate(X), np.concatenate(Y), np.concatenate(T)
        near = _near_rows(Xa, Ya, Ta)
        A = np.c_[Xa[near], np.ones(int(near.sum()))]
        coef = np.linalg.lstsq(A, Ya[near], rcond=None)[0]
        e = np.c_[Z, np.ones(len(Z))] @ coef - Lm
        res["affine_forces"] = {"data": [os.path.basename(f) for f in files], "rows": int(len(Xa)),
                                "near_nominal_rows": int(near.sum()),
                                "near_rule": "|dy_g1 - dt ydot| < 0.05 cm, |dx_g1 - dt xdot| < 0.05 cm, "
                                             "|theta_g - theta| < 0.05 rad, t >= 0.3 s, "
                                             "|Fx|, |Fy| < 0.5 F_max",
                                "error_mean_on_mpc_states": e.mean(0)[:2].tolist(),
                                "error_rms_on_mpc_states": np.sqrt((e ** 2).mean(0))[:2].tolist()}
    res["wall_s"] = time.perf_counter() - t0
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1, default=float) + "\n")
    summary = {k: res[k] for k in ("fit",) if k in res}
    summary["fit"] = {k: v for k, v in res["fit"].items() if k != "mpc_flights"}
    print(json.dumps(summary, indent=1, default=float))
    for r in res["channel_swap"]:
        print(f"seed {r['seed']} {r['mode']}: {r.get('y_cm_rms', 'diverged')}")
    for g, ms in ((1.0, 1.0), (a.gain, 1.0), (1.0, 1.2)):
        rr = [r for r in res["per_seed"] if r["gain"] == g and r["mass"] == ms]
        print(f"policy gain {g} mass {ms}: " + " ".join(
            "div" if r["diverged"] else f"{r['y_cm_rms']:.3f}" for r in rr))
    if "affine_forces" in res:
        print("affine forces:", res["affine_forces"]["near_nominal_rows"], "rows,",
              res["affine_forces"]["error_rms_on_mpc_states"])
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
