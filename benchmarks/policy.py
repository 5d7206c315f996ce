"""Benchmark of issue 11: the pruned policy network vs the Ipopt MPC and the sampler, in closed loop
on flower tasks with held-out phase seeds (the data used seeds 0..99; these default to 1000..1019).

    python -m benchmarks.policy [--policy benchmarks/results/policy/flower_policy.npz]
        [--seeds 1000-1019] [--mpc-seeds 20] [--sampler-seeds 5] [--duration 4] [--workers 2]
        [--cache DIR]

Two conditions: the nominal moth, and ``--mass-factor 1.2 --noise 1`` (a heavier plant than the
controllers' model, state noise; noise seed = phase seed, the same for every controller).  Per
controller and condition: RMS y / x / theta from 1 s on (median, max over seeds), divergence count,
controller compute per stroke (median of the per-run medians).  RMS figures are over the runs that
did not diverge, except the sampler's: it flies every run to the end (its body angle leaves the
divergence limit while it still follows the flower in y) and all its runs count.

The MPC and the sampler run on the first ``--mpc-seeds`` / ``--sampler-seeds`` of the seeds (all
of them for the full run); the JSON says which.  Runs go in processes; JSON goes to
benchmarks/results/policy.json.  With ``--cache DIR`` every finished run is kept as DIR/<run>.json
(the policy's by its file digest), so an interrupted benchmark resumes; the JSON records when each
run was made (``made_utc``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

CONDITIONS = {"nominal": (1.0, 0.0), "mass1.2_noise1": (1.2, 1.0)}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part.strip():
            out.append(int(part))
    return out


def one_run(controller: str, condition: str, seed: int, duration: float, policy_path: str,
            samples: int) -> dict:
    """One flight (a pure function of its arguments: runs in a worker process)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from moth_ocp import control, policy

    mass, noise = CONDITIONS[condition]
    task = control.flower_task(duration=duration, phase_seed=seed)
    if controller == "policy":
        ctl = policy.PolicyController(policy_path)
    elif controller == "mpc":
        ctl = control.MPCController()
    else:
        ctl = control.SamplingController(settings=control.SamplingSettings(n_samples=samples, seed=0))
    sim = control.PlantSimulator(control.SimulatorSettings(
        params=policy.plant_params(mass), noise_std=tuple(noise * s for s in policy.NOISE_UNIT), seed=seed))
    t0 = time.perf_counter()
    # The sampler's body angle strays beyond the divergence limit (theta) while it still follows the
    # flower in y: it flies on to the end so that its RMS y exists; the others stop when they diverge.
    _, s = policy.fly(task, ctl, sim, stop_on_divergence=controller != "sampler")
    s.update(controller=controller, condition=condition, phase_seed=seed, wall_s=time.perf_counter() - t0,
             made_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    return s


def _key(controller, condition, seed, duration, samples, digest) -> str:
    tail = {"policy": digest[:16], "sampler": f"n{samples}_full", "mpc": "default"}[controller]
    return f"{controller}_{condition}_{seed}_{duration:g}s_{tail}"


def _agg(runs: list[dict]) -> dict:
    if not runs:
        return {}
    def col(k):
        return np.array([r[k] for r in runs], float)
    ok = [r for r in runs if not r["diverged"]]
    out = {"runs": len(runs), "seeds": sorted(r["phase_seed"] for r in runs),
           "diverged": int(sum(r["diverged"] for r in runs)),
           "diverged_seeds": sorted(r["phase_seed"] for r in runs if r["diverged"]),
           "stroke_time_median_s": float(np.median(col("stroke_time_median_s")))}
    for k in ("rms_y_cm_after_1s", "rms_x_cm_after_1s", "rms_theta_rad_after_1s", "rms_y_cm"):
        v = np.array([r[k] for r in (runs if runs[0]["controller"] == "sampler" else ok)], float)
        out[f"{k}_median"] = float(np.median(v)) if len(v) else None
        out[f"{k}_max"] = float(np.max(v)) if len(v) else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="benchmarks/results/policy/flower_policy.npz")
    ap.add_argument("--seeds", default="1000-1019", help="held-out phase seeds, e.g. 1000-1019")
    ap.add_argument("--mpc-seeds", type=int, default=None, help="MPC on the first N seeds (default all)")
    ap.add_argument("--sampler-seeds", type=int, default=None,
                    help="sampler on the first N seeds (default all)")
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--samples", type=int, default=2500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--out", default="benchmarks/results/policy.json")
    ap.add_argument("--cache", default=None, help="keep each finished run here (resume)")
    ap.add_argument("--controllers", default="policy,mpc,sampler")
    a = ap.parse_args(argv)
    from moth_ocp import policy

    pol = policy.load_policy(a.policy)
    seeds = _seeds(a.seeds)
    used = policy.data_phase_seeds(pol) | set(pol.meta.get("selection", {}).get("seeds", []))
    if used & set(seeds):
        raise SystemExit(f"seeds {sorted(used & set(seeds))[:10]} were used to make the data or to choose "
                         "the policy; choose held-out ones")
    n_mpc = len(seeds) if a.mpc_seeds is None else a.mpc_seeds
    n_smp = len(seeds) if a.sampler_seeds is None else a.sampler_seeds
    conds = [c for c in a.conditions.split(",") if c]
    jobs = []
    ctls = a.controllers.split(",")
    for c in conds:
        jobs += [("policy", c, s) for s in seeds if "policy" in ctls]
        jobs += [("mpc", c, s) for s in seeds[:n_mpc] if "mpc" in ctls]
        jobs += [("sampler", c, s) for s in seeds[:n_smp] if "sampler" in ctls]
    # slowest first, so the pool stays busy to the end
    order = {"sampler": 0, "mpc": 1, "policy": 2}
    jobs.sort(key=lambda j: order[j[0]])
    t0 = time.perf_counter()
    runs: list[dict] = []
    digest = hashlib.sha256(Path(a.policy).read_bytes()).hexdigest()
    cache = Path(a.cache) if a.cache else None
    todo = []
    for j in jobs:
        cp = cache / (_key(*j, a.duration, a.samples, digest) + ".json") if cache else None
        if cp is not None and cp.exists():
            runs.append(json.loads(cp.read_text()))
        else:
            todo.append((j, cp))
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
        print(f"{len(runs)} runs from {cache}, {len(todo)} to run", file=sys.stderr)
    with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(one_run, *j, a.duration, a.policy, a.samples): cp for j, cp in todo}
        for fu in as_completed(futs):
            r = fu.result()
            runs.append(r)
            if futs[fu] is not None:
                futs[fu].write_text(json.dumps(r, default=float))
            print(f"[{len(runs)}/{len(jobs)} {time.perf_counter() - t0:.0f} s] {r['controller']} "
                  f"{r['condition']} "
                  f"seed {r['phase_seed']}: rms y after 1 s {r['rms_y_cm_after_1s']:.4g} cm, diverged "
                  f"{r['diverged']}, {r['stroke_time_median_s'] * 1e6:.1f} us/stroke",
                  file=sys.stderr, flush=True)
    res: dict = {"issue": 11, "policy": a.policy, "policy_sha256": digest,
                 "policy_command": pol.meta.get("command"),
                 "sparsity": pol.sparsity, "nonzero_weights": pol.n_nonzero, "dense_weights": pol.n_weights,
                 "sizes": pol.meta.get("sizes"), "merged_members": pol.meta.get("merged_members"),
                 "member_sizes": pol.meta.get("merged_member_sizes"),
                 "member_nonzero": pol.meta.get("merged_member_nonzero"), "duration_s": a.duration,
                 "seeds": {"policy": seeds, "mpc": seeds[:n_mpc], "sampler": seeds[:n_smp],
                           "data_phase_seeds": pol.meta.get("data_phase_seeds", [0, 99]),
                           "note": "held out: never used for data or for choosing the network"},
                 "sampler_samples": a.samples, "conditions": {c: {"mass_factor": CONDITIONS[c][0],
                                                                  "noise": CONDITIONS[c][1]} for c in conds},
                 "divergence_limits": policy.DIVERGENCE_LIMITS,
                 "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                             "note": "2 cores shared with other jobs: timings are upper bounds; runs "
                                     "taken from --cache were made earlier on the same machine (made_utc "
                                     "per run)"},
                 "command": "python -m benchmarks.policy " + " ".join(sys.argv[1:] if argv is None else argv),
                 "wall_s": time.perf_counter() - t0, "results": {}, "targets": {}}
    for c in conds:
        res["results"][c] = {k: _agg([r for r in runs if r["controller"] == k and r["condition"] == c])
                             for k in ("policy", "mpc", "sampler")}
    for c in conds:
        R = res["results"][c]
        p, m, s = R["policy"], R.get("mpc", {}), R.get("sampler", {})
        # paired comparison on the seeds every controller flew
        common = sorted(set(p.get("seeds", [])) & set(m.get("seeds", [])))
        def med(ctrl, seeds_=common, c=c):
            v = [r["rms_y_cm_after_1s"] for r in runs if r["controller"] == ctrl and r["condition"] == c
                 and r["phase_seed"] in seeds_ and (ctrl == "sampler" or not r["diverged"])]
            return float(np.median(v)) if v else None
        pm, mm = med("policy"), med("mpc")
        common_s = sorted(set(p.get("seeds", [])) & set(s.get("seeds", [])))
        ps, ss = med("policy", common_s), med("sampler", common_s)
        def div_on(seeds_, c=c):
            return sorted(r["phase_seed"] for r in runs if r["controller"] == "policy" and r["condition"] == c
                          and r["phase_seed"] in seeds_ and r["diverged"])
        dm, ds = div_on(common), div_on(common_s)
        res["targets"][c] = {
            "rms_y_after_1s_policy_over_mpc": None if not (pm and mm) else pm / mm,
            "rms_y_after_1s_policy_over_sampler": None if not (ps and ss) else ps / ss,
            "note": "medians over the paired seeds the policy did not diverge on; a target counts as met "
                    "only if the policy diverged on none of them",
            "paired_seeds_mpc": common, "paired_seeds_sampler": common_s,
            "policy_diverged_on_paired_seeds_mpc": dm, "policy_diverged_on_paired_seeds_sampler": ds,
            "policy_diverged": p.get("diverged"), "policy_runs": p.get("runs"),
            "compute_ratio_mpc_over_policy": (m["stroke_time_median_s"] / p["stroke_time_median_s"]
                                              if m and p else None),
            "met": {"rms_le_2x_mpc": None if not (pm and mm) else (pm <= 2 * mm and not dm),
                    "rms_le_third_sampler": None if not (ps and ss) else (ps <= ss / 3 and not ds),
                    "no_divergence": p.get("diverged") == 0,
                    "compute_1000x": (m["stroke_time_median_s"] / p["stroke_time_median_s"] >= 1000)
                    if m and p else None,
                    "sparsity_ge_0.9": pol.sparsity >= 0.9}}
    res["runs"] = sorted(runs, key=lambda r: (r["condition"], r["controller"], r["phase_seed"]))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1, default=float) + "\n")
    print(json.dumps({c: res["targets"][c] for c in conds}, indent=1, default=float))
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
