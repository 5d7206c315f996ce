"""Issue 12, part 1: the fast integrator against the seed pipeline rebuilt independently, the
held-out accuracy, ``moth-ocp generate`` against ``simulate``, and the kernel's physical limit.

    .venv/bin/python -m benchmarks.throughput_issue12 [--n-fast 200000] [--n-slow 8000]
        [--n-generate 1000000] [--rounds 3] [--out benchmarks/results/throughput_issue12.json]

In one run, interleaved, best of ``--rounds``:

* ``moth_ocp.simulate`` (default tolerances, ``integrate.FAST_RTOL``; the earlier default
  rtol = atol = 3e-7; and rtol = atol = 1e-6), ``--n-fast``
  trajectories of the Table S3 box, all cores;
* the seed pipeline rebuilt independently (``benchmarks._odeint_seed_independent``: odeint at its
  defaults, a numba right-hand side typed from the equations, one process per core) and the older
  rebuild whose numba right-hand side is our CasADi graph (``benchmarks._odeint_seed``), on the
  first ``--n-slow`` of the same trajectories;
* ``moth-ocp generate --n N --seed 1 --workers W`` as a subprocess (wall time of the command,
  the library's own elapsed time from its summary line, the peak RSS of the command's process
  tree, the CPU seconds of the command and its writer process beside ``simulate``'s: what the
  sampling, digest, journal and HDF5 writing add, on cores the integrator also wants) against
  ``simulate`` on the same N rows, and against the same rows sampled and integrated by a fresh
  interpreter that writes nothing (``run_fresh_simulate``: the start-up and exit that any command
  pays, which the warm in-process ``simulate`` does not).  The package's modules are byte-compiled first
  (``compileall``, as ``pip install`` does for an installed package): an editable checkout run with
  ``PYTHONDONTWRITEBYTECODE=1`` would otherwise compile about 60 modules from source at every start
  (0.1 s of the command's 0.35-0.5 s start-up, measured on a Zen 3).

Accuracy (fast method, each tolerance): max error against CVODES at rtol = atol = 1e-12, scaled
per state by the largest |xf| of the set, on held-out states: 3000 fresh samples, 500 random box
corners and 300 states at or near zero speed (exactly zero, 1e-12..1e-2 cm/s, xdot = 0 only),
plus the committed reference set on its 11-point time grid; uncertified counts.
"""

from __future__ import annotations

import argparse
import compileall
import json
import multiprocessing as mp
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import moth_ocp as mo
from benchmarks import _odeint_seed, _odeint_seed_independent

ROOT = Path(__file__).resolve().parent.parent
REF = ROOT / "tests" / "data" / "reference_trajectories.npz"
TOLS = {"default": None, "rtol_3e-7": 3e-7, "rtol_1e-6": 1e-6}


def samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n states (n, 8) and controls (n, 3) uniform in the Table S3 box."""
    rng = np.random.default_rng(seed)
    r = mo.SamplingRanges()
    lo, hi = r.state_bounds()
    x0 = rng.uniform(lo, hi, (n, 8))
    lo, hi = r.control_bounds()
    return x0, rng.uniform(lo, hi, (n, 3))


def held_out() -> tuple[np.ndarray, np.ndarray, dict[str, slice]]:
    """Held-out states (seeds used nowhere else): fresh, box corners, near-zero speeds."""
    rng = np.random.default_rng(1212)
    r = mo.SamplingRanges()
    slo, shi = map(np.array, r.state_bounds())
    clo, chi = map(np.array, r.control_bounds())
    xs, us = samples(3000, 1213)
    cx = np.where(rng.random((500, 8)) < 0.5, slo, shi)
    cu = np.where(rng.random((500, 3)) < 0.5, clo, chi)
    sx, su = samples(300, 1214)
    sx[:100, [1, 3]] = 0.0
    sx[100:200, [1, 3]] *= 10.0 ** rng.uniform(-12, -2, (100, 1)) / 1500.0
    sx[200:, 1] = 0.0
    parts = {"fresh": slice(0, 3000), "corners": slice(3000, 3500), "near_zero_speed": slice(3500, 3800)}
    return np.vstack([xs, cx, sx]), np.vstack([us, cu, su]), parts


def odeint_pool(mod, x0, u, workers: int, pool) -> np.ndarray:
    parts = np.array_split(np.arange(len(x0)), workers * 4)
    return np.concatenate(pool.map(mod.integrate_rows, [(x0[p], u[p], 0.02) for p in parts]))


_CVODES: dict = {}


def accuracy(rtol) -> dict:
    X, U, parts = held_out()
    if "xf" not in _CVODES:  # the reference once for all tolerances
        cv = mo.simulate(X, U, method="reference")
        if not np.all(cv.status == mo.Status.OK):
            raise RuntimeError("CVODES failed on a held-out state")
        _CVODES["xf"] = cv.xf
    cv_xf = _CVODES["xf"]
    scale = np.abs(cv_xf).max(axis=0)
    f = mo.simulate(X, U, rtol=rtol, atol=rtol)
    e = (np.abs(f.xf - cv_xf) / scale).max(axis=1)
    ref = np.load(REF, allow_pickle=False)
    r = mo.simulate(ref["x0"], ref["u"], rtol=rtol, atol=rtol, t_eval=ref["t"])
    out = {f"max_scaled_error_{k}": float(e[s].max()) for k, s in parts.items()}
    out["max_scaled_error_held_out"] = float(e.max())
    out["uncertified_held_out"] = int(f.info["uncertified"])
    out["max_scaled_error_reference_set_time_grid"] = float(
        (np.abs(r.xs - ref["xs"]) / ref["state_scale"]).max())
    out["uncertified_reference_set"] = int(r.info["uncertified"])
    out["margin_to_1e-6"] = 1e-6 / max(out["max_scaled_error_held_out"],
                                       out["max_scaled_error_reference_set_time_grid"])
    return out


def _cpu_s(who: int) -> float:
    """User + system CPU seconds so far of ``who`` (resource.RUSAGE_SELF or RUSAGE_CHILDREN)."""
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def _run_command(cmd: list[str]) -> dict:
    """Run ``cmd``: wall time from start to exit, CPU seconds of it and its children (reaped),
    peak RSS of its process tree (sampled every 50 ms), stdout; RuntimeError if it fails."""
    c0 = _cpu_s(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, MOTH_OCP_QUIET="1"))
    res: dict = {}

    def wait() -> None:  # the wall time from the command's exit, not from the next RSS sample
        res["so"], res["se"] = p.communicate()
        res["end"] = time.perf_counter()

    waiter = threading.Thread(target=wait)
    waiter.start()
    peak = 0
    while waiter.is_alive():  # sum of the RSS of the command and its children, sampled
        peak = max(peak, _tree_rss(p.pid))
        waiter.join(0.05)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {res['se'][-2000:]}")
    return {"wall_s": res["end"] - t, "cpu_s": _cpu_s(resource.RUSAGE_CHILDREN) - c0,
            "peak_rss_tree_mb": peak / 2**20, "stdout": res["so"]}


def run_generate(n: int, workers: int, directory: str) -> dict:
    """``moth-ocp generate`` as a subprocess: wall time, the summary's rows/s, peak RSS (tree)."""
    out = os.path.join(directory, "gen.h5")
    cmd = [sys.executable, "-m", "moth_ocp.cli", "generate", "--n", str(n), "--seed", "1",
           "--workers", str(workers), "--out", out, "--overwrite"]
    r = _run_command(cmd)
    so = r["stdout"]
    size = os.path.getsize(out)
    os.remove(out)
    m = re.search(r"; ([0-9.]+) s \(", so)
    return {"command": " ".join(["moth-ocp", *cmd[3:]]), "wall_s": r["wall_s"],
            "rows_per_s_wall": n / r["wall_s"],
            "library_elapsed_s": float(m.group(1)) if m else None, "cpu_s": r["cpu_s"],
            "peak_rss_tree_mb": r["peak_rss_tree_mb"], "file_mb": size / 1e6, "stdout": so.strip()[-300:]}


# the least a fresh process must do to produce generate's rows: start, import, sample, integrate
_FRESH_SIMULATE = ("import sys; from moth_ocp.data import sample_inputs; "
                   "from moth_ocp.integrate import simulate; n, w = int(sys.argv[1]), int(sys.argv[2]); "
                   "x0, u = sample_inputs(1, None, 0, n); simulate(x0, u, workers=w)")


def run_fresh_simulate(n: int, workers: int) -> dict:
    """``simulate`` on generate's n rows in a fresh interpreter (no output written): the wall time
    of a command that pays a process's start-up and exit but writes nothing."""
    r = _run_command([sys.executable, "-c", _FRESH_SIMULATE, str(n), str(workers)])
    return {"wall_s": r["wall_s"], "cpu_s": r["cpu_s"], "peak_rss_tree_mb": r["peak_rss_tree_mb"]}


def _tree_rss(pid: int) -> int:
    total = 0
    todo = [pid]
    while todo:
        q = todo.pop()
        try:
            with open(f"/proc/{q}/statm") as fh:
                total += int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            with open(f"/proc/{q}/task/{q}/children") as fh:
                todo += [int(c) for c in fh.read().split()]
        except (OSError, ValueError):
            pass
    return total


def kernel_model(steps_per_traj: float, rejected_per_traj: float, traj_per_s: float, cores: int,
                 ghz: float, lanes: int | None = None, vector_ops_per_cycle: float = 2.0) -> dict:
    """Operation counts of one Rodas4 step (from the generated C) and the implied limit.

    lanes: doubles per vector of the kernel's build (default: 8 with AVX-512, else 4);
    vector_ops_per_cycle: vector add/mul/FMA issued per cycle and core (2: two FMA units of
    the vector's width; a Zen 1 does one 256-bit operation per cycle on its two 128-bit pipes)."""
    if lanes is None:  # the kernel is built with -march=native: 8 lanes where the CPU has AVX-512F
        cpuinfo = Path("/proc/cpuinfo")
        lanes = 8 if cpuinfo.exists() and " avx512f" in cpuinfo.read_text() else 4
    lanes = int(lanes)
    vpc = float(vector_ops_per_cycle)
    from moth_ocp.integrate._rosenbrock import _lane_functions, _source

    src = _source(mo.MothParams())
    f, fj = _lane_functions(mo.MothParams())

    # the generated functions: moth_f / moth_fj per evaluation, moth_f_pre / moth_fj_pre (what
    # depends on the controls alone) once per step
    bodies = dict(re.findall(r"static inline void (moth_fj?(?:_pre)?)\(.*?\n(.*?)\n}", src, re.S))

    def evals(body: str) -> int:
        """sine/cosine evaluations: one v_sincos per angle (both taken), one v_sin / v_cos else"""
        return len(re.findall(r"v_sincos\(w", body)) + len(re.findall(r"v_(?:sin|cos)\(w", body))

    def count(fun) -> dict:
        import casadi as ca
        ops = [fun.instruction_id(k) for k in range(fun.n_instructions())]
        skip = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}
        trig = sum(o in (ca.OP_SIN, ca.OP_COS) for o in ops)
        # (arith counts the few control-only instructions of each evaluation, though they run
        # once per step)
        return {"arith": sum(o not in skip for o in ops) - trig, "trig": evals(bodies[fun.name()]),
                "trig_once": evals(bodies.get(fun.name() + "_pre", "")),
                "sqrt": sum(o == ca.OP_SQRT for o in ops)}

    cf, cj = count(f), count(fj)
    divs = {name: len(re.findall(r"= [^;]*/ ", body)) for name, body in bodies.items()
            if not name.endswith("_pre")}
    # linear algebra and stage arithmetic per step, counted from _rodas4.c (vector operations):
    # W and its LU (about 100), 6 solves of 72, the stage combinations (520), the error norm (88)
    la = 100 + 6 * 72 + 520 + 88 + 3
    per_step = {"jacobian_eval_ops": cj["arith"], "rhs_evals": 5, "rhs_ops_each": cf["arith"],
                "linear_algebra_and_stages_ops": la,
                "sincos_evals": cj["trig"] + 5 * cf["trig"] + cj["trig_once"] + cf["trig_once"],
                "divisions_after_reciprocals": divs.get("moth_fj", 0) + 5 * divs.get("moth_f", 0) + 14,
                "sqrt": cj["sqrt"] + 5 * cf["sqrt"]}
    arith = cj["arith"] + 5 * cf["arith"] + la
    # the inline v_sincos: 40 vector operations (reduction 6, two degree-5 polynomials 24 without
    # contraction, quadrant and range logic 10)
    trig_ops = 40 * per_step["sincos_evals"]
    # assumption: vpc vector add/mul/FMA per cycle per core, `lanes` lanes per op, divider and
    # square root overlapping with them.  Operations are counted before FMA contraction (the
    # kernel's build fuses some multiplication-addition pairs into one FMA), so the true limit is
    # somewhat higher and the fraction of it reached somewhat lower than reported
    cycles_per_block_step = (arith + trig_ops) / vpc
    lane_steps = steps_per_traj + rejected_per_traj
    limit = cores * ghz * 1e9 / (cycles_per_block_step * lane_steps / lanes)
    return {"per_step_vector_ops": per_step, "vector_ops_per_step_total": arith + trig_ops,
            "flops_per_trajectory_step": arith + trig_ops,
            "lanes": lanes, "vector_ops_per_cycle": vpc,
            "cycles_per_lane_block_step": cycles_per_block_step,
            "lane_steps_per_trajectory": lane_steps, "clock_ghz": ghz, "cores": cores,
            "limit_traj_per_s_full_simd": limit, "measured_traj_per_s": traj_per_s,
            "fraction_of_limit": traj_per_s / limit}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-fast", type=int, default=200_000)
    ap.add_argument("--n-slow", type=int, default=8000)
    ap.add_argument("--n-generate", type=int, default=1_000_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--ghz", type=float, default=2.1, help="core clock for the limit (cpuinfo: 2.1)")
    ap.add_argument("--vector-ops-per-cycle", type=float, default=2.0,
                    help="vector add/mul/FMA per cycle and core for the limit (2: two FMA units of the "
                         "vector width, AVX-512 Intel; a Zen 1: 1)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "throughput_issue12.json"))
    a = ap.parse_args(argv)
    W = a.workers
    res: dict = {"command": "python -m benchmarks.throughput_issue12 " + " ".join(argv or sys.argv[1:]),
                 "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                             "workers": W, "load_average_at_start": os.getloadavg()}}
    x0, u = samples(a.n_fast, 1)
    mo.simulate(x0[:8], u[:8])  # compile outside the timing
    fast: dict = {k: [] for k in TOLS}
    seeds: dict = {"seed_odeint_independent": [], "seed_odeint_casadi_graph_rhs": []}
    info: dict = {}
    ctx = mp.get_context("spawn")
    with ctx.Pool(W, initializer=_odeint_seed_independent.init_worker) as p_ind, \
            ctx.Pool(W, initializer=_odeint_seed.init_worker) as p_graph:
        pools = {"seed_odeint_independent": (_odeint_seed_independent, p_ind),
                 "seed_odeint_casadi_graph_rhs": (_odeint_seed, p_graph)}
        for mod, pool in pools.values():
            odeint_pool(mod, x0[: W * 4], u[: W * 4], W, pool)  # warm up every worker
        for _ in range(a.rounds):
            for k, rt in TOLS.items():
                t = time.perf_counter()
                r = mo.simulate(x0, u, rtol=rt, atol=rt, workers=W)
                fast[k].append(time.perf_counter() - t)
                info[k] = r.info
            for k, (mod, pool) in pools.items():
                t = time.perf_counter()
                odeint_pool(mod, x0[: a.n_slow], u[: a.n_slow], W, pool)
                seeds[k].append(time.perf_counter() - t)
    for k in TOLS:
        i = info[k]
        res[f"fast_{k}"] = {"n": a.n_fast, "seconds_best": min(fast[k]), "seconds_all": fast[k],
                            "traj_per_s": a.n_fast / min(fast[k]), "rtol": i["rtol"],
                            "steps_mean": i["steps_mean"], "steps_max": i["steps_max"],
                            "rejected_per_traj": i["rejected"] / a.n_fast,
                            "uncertified": i["uncertified"], "fallback": i["fallback"],
                            **accuracy(TOLS[k])}
    for k in seeds:
        res[k] = {"n": a.n_slow, "seconds_best": min(seeds[k]), "seconds_all": seeds[k],
                  "traj_per_s": a.n_slow / min(seeds[k])}
    ind = res["seed_odeint_independent"]["traj_per_s"]
    res["ratios"] = {f"fast_{k}_over_seed_independent": res[f"fast_{k}"]["traj_per_s"] / ind for k in TOLS}
    res["ratios"].update({f"fast_{k}_over_seed_casadi_graph_rhs":
                          res[f"fast_{k}"]["traj_per_s"] / res["seed_odeint_casadi_graph_rhs"]["traj_per_s"]
                          for k in TOLS})

    # generate vs simulate on the same rows, interleaved
    if a.n_generate:
        from moth_ocp.data import sample_inputs

        gx, gu = sample_inputs(1, None, 0, a.n_generate)
        compileall.compile_dir(str(ROOT / "moth_ocp"), quiet=1)  # what an installed package has
        sims, gens, fresh = [], [], []
        with tempfile.TemporaryDirectory(dir=ROOT / "benchmarks" / "results") as d:
            sim_cpu = []
            for _ in range(a.rounds):
                c = _cpu_s(resource.RUSAGE_SELF)
                t = time.perf_counter()
                mo.simulate(gx, gu, workers=W)
                sims.append(time.perf_counter() - t)
                sim_cpu.append(_cpu_s(resource.RUSAGE_SELF) - c)
                fresh.append(run_fresh_simulate(a.n_generate, W))
                gens.append(run_generate(a.n_generate, W, d))
        best = min(gens, key=lambda g: g["wall_s"])
        sim_rate = a.n_generate / min(sims)
        res["generate"] = {**best, "all_wall_s": [g["wall_s"] for g in gens], "bytecode": "precompiled",
                           "simulate_same_rows_s_best": min(sims), "simulate_traj_per_s": sim_rate,
                           "simulate_all_s": sims,
                           # each round's generate against the simulate run just before it (the same
                           # machine state): less moved by a busy or slow phase than the two bests
                           "wall_fraction_paired": [s / g["wall_s"] for s, g in zip(sims, gens, strict=True)],
                           # CPU seconds (all threads; generate: the command and its writer) per round:
                           # what generate does beyond integrating, on cores the integrator also wants
                           "cpu_s_all": {"simulate": sim_cpu, "generate": [g["cpu_s"] for g in gens]},
                           "extra_cpu_s_median": float(np.median([g["cpu_s"] - c for g, c in
                                                                  zip(gens, sim_cpu, strict=True)])),
                           "wall_fraction_of_simulate": best["rows_per_s_wall"] / sim_rate,
                           # the same rows sampled and integrated by a fresh interpreter that writes
                           # nothing: what any command pays for its start-up and exit (imports,
                           # sampling not overlapped, thread start, exit), the ceiling of a command's
                           # rate against the warm in-process simulate above
                           "fresh_process_simulate": {
                               "wall_s_best": min(f["wall_s"] for f in fresh),
                               "all_wall_s": [f["wall_s"] for f in fresh],
                               "cpu_s_all": [f["cpu_s"] for f in fresh],
                               "wall_fraction_of_simulate": min(sims) / min(f["wall_s"] for f in fresh),
                               "wall_fraction_paired": [s / f["wall_s"] for s, f in zip(sims, fresh,
                                                                                       strict=True)]},
                           "generate_fraction_of_fresh_process_simulate":
                               min(f["wall_s"] for f in fresh) / best["wall_s"],
                           "library_fraction_of_simulate":
                               (a.n_generate / best["library_elapsed_s"] / sim_rate
                                if best["library_elapsed_s"] else None)}
    d = res["fast_default"]
    res["physical_limit_default"] = kernel_model(d["steps_mean"], d["rejected_per_traj"], d["traj_per_s"],
                                                 W, a.ghz, vector_ops_per_cycle=a.vector_ops_per_cycle)
    d = res["fast_rtol_1e-6"]
    res["physical_limit_rtol_1e-6"] = kernel_model(d["steps_mean"], d["rejected_per_traj"], d["traj_per_s"],
                                                   W, a.ghz, vector_ops_per_cycle=a.vector_ops_per_cycle)
    res["target"] = {"ratio_over_seed_independent": 100, "max_scaled_error": 1e-6, "uncertified": 0,
                     "generate_fraction": 0.9}
    res["machine"]["load_average_at_end"] = os.getloadavg()

    for k in TOLS:
        f = res[f"fast_{k}"]
        print(f"fast {k}: {f['traj_per_s']:.0f} traj/s, {f['steps_mean']:.1f} steps + "
              f"{f['rejected_per_traj']:.2f} rejected per traj, held-out max scaled error "
              f"{f['max_scaled_error_held_out']:.2e} "
              f"(ref-set grid {f['max_scaled_error_reference_set_time_grid']:.2e}), "
              f"uncertified {f['uncertified']} + {f['uncertified_held_out']}; "
              f"{res['ratios'][f'fast_{k}_over_seed_independent']:.0f}x the independent seed, "
              f"{res['ratios'][f'fast_{k}_over_seed_casadi_graph_rhs']:.0f}x the graph-RHS seed")
    for k in seeds:
        print(f"{k}: {res[k]['traj_per_s']:.0f} traj/s")
    if "generate" in res:
        g = res["generate"]
        print(f"generate {a.n_generate}: {g['wall_s']:.2f} s wall ({g['rows_per_s_wall']:.0f} rows/s, "
              f"{g['wall_fraction_of_simulate']:.0%} of simulate's {g['simulate_traj_per_s']:.0f}/s; library "
              f"{g['library_elapsed_s']} s; {g['extra_cpu_s_median']:.2f} CPU-s more than simulate), "
              f"peak RSS {g['peak_rss_tree_mb']:.0f} MB, "
              f"file {g['file_mb']:.0f} MB")
        fr = g["fresh_process_simulate"]
        print(f"simulate in a fresh process (writes nothing): {fr['wall_s_best']:.2f} s wall, "
              f"{fr['wall_fraction_of_simulate']:.0%} of the in-process simulate; generate "
              f"{g['generate_fraction_of_fresh_process_simulate']:.0%} of it")
    for k in ("physical_limit_default", "physical_limit_rtol_1e-6"):
        m = res[k]
        print(f"{k}: {m['vector_ops_per_step_total']} vector ops per {m['lanes']}-lane step "
              f"({m['vector_ops_per_cycle']:g} per cycle), "
              f"{m['lane_steps_per_trajectory']:.1f} steps/traj -> "
              f"limit {m['limit_traj_per_s_full_simd']:.0f}/s; "
              f"measured {m['fraction_of_limit']:.0%} of it")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
