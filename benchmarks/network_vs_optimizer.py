"""Network versus optimizer (issue 5): accuracy, physical error, latency, warm start.

    .venv/bin/python -m benchmarks.network_vs_optimizer [--results demo_output] [--max-batch 1000000]

1. On a results folder of `moth-ocp demo` (its dataset.h5 and montecarlo/batch_00000.h5):
   moth_ocp.study.compare - control and physical errors per pruning level, the Monte Carlo's
   optimally sparse networks, the optimizer (cold and warm-started) on the same test problems,
   and latency of the chosen pruned network against its dense one.
2. The paper's architecture 10-400-400-400-16-7 at 93 % layer-wise magnitude sparsity: with
   ``--networks-file`` a trained network (the paper study's optimally sparse networks,
   ``benchmarks/results/paper_study/optimal_networks.npz``), else a random initialisation pruned
   by nets.magnitude_masks (timing does not depend on the weight values, but the exact compaction
   depends on where the zeros are): JAX dense and masked, torch, the
   sparse C kernels (moth_ocp.inference: the blocked batched kernel, batch as the inner dimension,
   and the one-call SELL single query "c"; the older CSR and CasADi SX single-query paths) and the
   dense blocked kernel, single query and batches up to --max-batch.
The speed-up over the optimizer divides the optimizer's mean solve time of one inverse problem
within its batch (trained.optimizer.solve_time.mean_abs; without a results folder, the one kept from
the previous run in --out, ~1.05 ms) by the pruned network's best single-query time (summary
sparse_single_query_s: the fastest of the "c", "csr" and "sx" paths, timed inside C; the Python
call is in single_query.sparse_fast_python_call); speedup_single_query_vs_optimizer_alone divides
the median time of the same problems solved one at a time (solve_time_one_problem_alone) by it.
Prints a summary and writes benchmarks/results/network_vs_optimizer.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _trained_network(path: str, index: int):
    """(params, masks, sparsity, label) of network ``index`` of a networks file (stacked, 1 network)."""
    import jax

    from nets import load_networks

    params, masks, meta = load_networks(path)
    n = params.weights[0].shape[0]
    if not 0 <= index < n:
        raise SystemExit(f"--network-index {index}: {path} holds networks 0..{n - 1}")
    p, m = jax.tree_util.tree_map(lambda a: a[index : index + 1], (params, masks))
    sparsity = 1.0 - sum(float(w.sum()) for w in m.weights) / sum(w.size for w in m.weights)
    nid = meta.get("per_network", {}).get("network_id", [None] * n)[index]
    return p, m, sparsity, f"trained, pruned {sparsity:.2f} ({Path(path).name} network {nid})"


def paper_architecture(max_batch: int, t_opt: float | None, t_opt_alone: float | None, min_time: float,
                       sparsity: float,
                       networks_file: str | None = None, index: int = 0) -> dict:
    """Latency of the paper's architecture pruned: a trained network from ``networks_file`` (the
    paper study's optimally sparse networks, whose zeros sit where training put them), else a
    random initialisation pruned to ``sparsity`` by magnitude."""
    import jax

    from moth_ocp.study import CompareConfig
    from moth_ocp.study import Net as _Net
    from moth_ocp.study import latency as _latency
    from nets import MLPConfig, init_stacked, magnitude_masks, network_keys, ones_masks

    mlp = MLPConfig()
    if networks_file:
        params_p, masks, sparsity, label = _trained_network(networks_file, index)
        params = params_p  # dense timing: same shapes, all weights (the values do not matter for time)
    else:
        params = init_stacked(network_keys(0, [0]), mlp)
        masks = magnitude_masks(params, None, sparsity)
        params_p = jax.tree_util.tree_map(lambda p, m: p * m, params, masks)
        label = f"pruned {sparsity:.2f}"
    dense = _Net(jax.device_get(params), jax.device_get(ones_masks(params)), mlp, "dense", 0.0)
    pruned = _Net(jax.device_get(params_p), jax.device_get(masks), mlp, label, sparsity)

    class Data:
        X_test = np.random.default_rng(0).uniform(-0.5, 0.5, (max(max_batch, 2000), 10)).astype(np.float32)

    cfg = CompareConfig(batch_sizes=tuple(sorted({1, 128, 10_000, max_batch})), min_time=min_time,
                        n_physical=0, n_optimizer=0)
    return _latency(pruned, dense, Data, cfg, t_opt, print, t_opt_alone)


def _previous(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--results", default=str(ROOT / "demo_output"), help="a `moth-ocp demo` output folder")
    ap.add_argument("--max-batch", type=int, default=1_000_000, help="largest batch (default 1000000)")
    ap.add_argument("--n-physical", type=int, default=500)
    ap.add_argument("--n-optimizer", type=int, default=50)
    ap.add_argument("--min-time", type=float, default=0.5, help="seconds per timing")
    ap.add_argument("--sparsity", type=float, default=0.93, help="paper-architecture sparsity (0.93)")
    ap.add_argument("--networks-file", default=None,
                    help="time this trained network (e.g. the paper study's "
                         "benchmarks/results/paper_study/optimal_networks.npz) instead of a random "
                         "initialisation pruned to --sparsity")
    ap.add_argument("--network-index", type=int, default=0, help="which network of --networks-file (0)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "network_vs_optimizer.json"))
    args = ap.parse_args(argv)
    from moth_ocp.study import CompareConfig, compare

    res_dir = Path(args.results)
    out: dict = {"command": "python -m benchmarks.network_vs_optimizer " + " ".join(sys.argv[1:]),
                 "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                             "load_average_at_start": os.getloadavg()}}
    t0 = time.perf_counter()
    ds, run = res_dir / "dataset.h5", res_dir / "montecarlo" / "batch_00000.h5"
    t_opt = t_alone = None
    if ds.exists() and run.exists():
        cfg = CompareConfig(n_physical=args.n_physical, n_optimizer=args.n_optimizer,
                            batch_sizes=tuple(sorted({1, 128, 10_000, args.max_batch})),
                            montecarlo=str(res_dir / "montecarlo"), min_time=args.min_time)
        out["trained"] = compare(ds, run, cfg, command=out["command"], log=print)
        t_opt = out["trained"].get("optimizer", {}).get("solve_time", {}).get("mean_abs")
        opt = out["trained"].get("optimizer", {})
        t_alone = opt.get("solve_time_one_problem_alone", {}).get("median_abs")
        out["optimizer_compared_to"] = ("trained.optimizer.solve_time.mean_abs: the optimizer's mean solve "
                                        "time of one inverse problem within its batch, and "
                                        "trained.optimizer.solve_time_one_problem_alone.median_abs: one "
                                        "problem solved alone, both measured in this run")
    else:
        print(f"{res_dir}: no dataset.h5 / montecarlo/batch_00000.h5 (run `moth-ocp demo` first); "
              "only the paper-architecture timing is run", file=sys.stderr)
        prev = _previous(Path(args.out))
        if prev is not None and "trained" in prev:  # keep the last trained comparison and its optimizer time
            out["trained"] = prev["trained"]
            out["trained_from"] = prev.get("command", "an earlier run")
            t_opt = prev["trained"].get("optimizer", {}).get("solve_time", {}).get("mean_abs")
            t_alone = prev["trained"].get("optimizer", {}).get("solve_time_one_problem_alone", {}).get(
                "median_abs")
            out["optimizer_compared_to"] = (f"trained.optimizer.solve_time.mean_abs = {t_opt} s: the "
                                            "optimizer's mean "
                                            f"solve time of one inverse problem in the earlier run "
                                            f"`{out['trained_from']}` (kept in this file)")
    what = args.networks_file or f"a random initialisation at sparsity {args.sparsity}"
    print(f"paper architecture 10-400-400-400-16-7: {what}")
    out["paper_architecture"] = paper_architecture(args.max_batch, t_opt, t_alone, args.min_time,
                                                   args.sparsity, args.networks_file, args.network_index)
    out["seconds"] = time.perf_counter() - t0
    p = Path(args.out)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(out, indent=1, default=float))
    for key in ("trained", "paper_architecture"):
        lat = out.get(key, {}).get("latency") if key == "trained" else out[key]
        if lat:
            print(f"\n[{key}] " + json.dumps(lat["summary"], indent=1, default=float))
    if "trained" in out and "optimizer" in out["trained"]:
        ws = out["trained"]["optimizer"]["warm_start"]
        print("[optimizer warm start] " + json.dumps(ws, default=float))
    print(f"-> {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
