"""Training throughput of nets (P networks at once) against an authors'-style reference loop, and an
optional laptop-scale Monte Carlo study.

    .venv/bin/python -m benchmarks.training                      # throughput, P = 1, 8, 32, 128
    .venv/bin/python -m benchmarks.training --P 1,8 --hidden 64,64,64,16
    .venv/bin/python -m benchmarks.training --study --data F.h5 --rows 1000000 --networks 16

Throughput is network-samples per second: P * batch * batches / wall time, after compilation.
The reference does what the authors' JAX script does per batch: a stacked einsum forward with
weight*mask and bias*mask, jitted value_and_grad of the loss averaged over all networks, plus three
extra loss evaluations (validation batch, per-network train and validation losses), each its own
dispatch, the Adam update, losses kept in Python lists and the early-stop check on the host every
100 batches.  Ours: one jitted lax.scan over a block of batches (nets.train_phase).
Results are printed and written to benchmarks/results/training.json (merged with earlier sections).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "training.json"


def _data(n, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.5, 0.5, (n, 10)).astype(np.float32)
    Y = (0.4 * np.tanh(X @ rng.normal(size=(10, 7)))).astype(np.float32)
    return X, Y


def bench_ours(P, sizes, steps, batch, X, Y):
    import jax

    from nets import MLPConfig, TrainConfig, init_stacked, init_state, network_keys, ones_masks, train_phase

    mlp = MLPConfig(sizes=sizes)
    tc = TrainConfig(batch_size=batch, early_stopping=False, block=min(100, steps), shuffle=False)
    p = init_stacked(network_keys(0, np.arange(P)), mlp)
    Xs, Ys = X[: steps * batch], Y[: steps * batch]
    st = init_state(p, ones_masks(p), tc)
    train_phase(st, Xs[: tc.block * batch], Ys[: tc.block * batch], mlp, tc, max_epochs=1)  # compile
    st = init_state(p, ones_masks(p), tc)
    t = time.perf_counter()
    st, log = train_phase(st, Xs, Ys, mlp, tc, max_epochs=1)
    jax.block_until_ready(st.params)
    dt = time.perf_counter() - t
    return P * batch * steps / dt, float(np.mean(log.losses[-5:]))


def bench_reference(P, sizes, steps, batch, X, Y, Xv, Yv):
    """Authors'-style loop (see module docstring)."""
    import jax
    import jax.numpy as jnp
    import optax

    rng = np.random.default_rng(0)
    W = [
        jnp.asarray(rng.normal(0, 1, (P, sizes[i], sizes[i + 1])) / 5.0, jnp.float32)
        for i in range(len(sizes) - 1)
    ]
    B = [jnp.zeros((P, sizes[i + 1]), jnp.float32) for i in range(len(sizes) - 1)]
    M = [jnp.ones_like(w) for w in W]
    BM = [jnp.ones_like(b) for b in B]

    def forward(w, b, m, bm, x):
        h = jnp.einsum("ijk,lj->ilk", w[0] * m[0], x) + b[0][:, None] * bm[0][:, None]
        h = jnp.tanh(h)
        for wi, bi, mi, bmi in zip(w[1:-1], b[1:-1], m[1:-1], bm[1:-1], strict=True):
            h = jnp.tanh(jnp.einsum("ijk,ikl->ijl", h, wi * mi) + bi[:, None] * bmi[:, None])
        return jnp.einsum("ijk,ikl->ijl", h, w[-1] * m[-1]) + b[-1][:, None] * bm[-1][:, None]

    lossf = jax.jit(lambda w, b, m, bm, x, y: jnp.mean((forward(w, b, m, bm, x) - y) ** 2))
    lossf2 = jax.jit(lambda w, b, m, bm, x, y: jnp.mean((forward(w, b, m, bm, x) - y) ** 2, axis=(1, 2)))
    vg = jax.jit(
        jax.value_and_grad(
            lambda w, b, m, bm, x, y: jnp.mean((forward(w, b, m, bm, x) - y) ** 2), argnums=(0, 1)
        )
    )
    tx = optax.adam(5e-4)
    params = (W, B)
    opt = tx.init(params)

    @jax.jit
    def update(params, opt, g):
        u, opt = tx.update(g, opt, params)
        return optax.apply_updates(params, u), opt

    def run(n):
        nonlocal params, opt
        losses, val_losses, all_l, all_v = [], [], [], []
        for i in range(n):
            x, y = X[i * batch : (i + 1) * batch], Y[i * batch : (i + 1) * batch]
            xv, yv = Xv[i * batch : (i + 1) * batch], Yv[i * batch : (i + 1) * batch]
            err, g = vg(*params, M, BM, x, y)
            val_losses.append(lossf(*params, M, BM, xv, yv))
            all_l.append(lossf2(*params, M, BM, x, y))
            all_v.append(lossf2(*params, M, BM, xv, yv))
            params, opt = update(params, opt, g)
            losses.append(err)
            if (i + 1) % 100 == 0 and len(val_losses) > 1000:
                if np.mean(val_losses[-1000:-500]) / np.mean(val_losses[-500:]) < 1.01:
                    break
        jax.block_until_ready(params)
        return float(np.mean(losses[-5:]))

    run(2)  # compile
    t = time.perf_counter()
    loss = run(steps)
    dt = time.perf_counter() - t
    return P * batch * steps / dt, loss


def throughput(args) -> dict:
    import jax

    sizes = (10, *args.hidden, 7)
    rows = []
    for P in args.P:
        steps = args.steps or int(np.clip(1600 // P, 10, 200))
        X, Y = _data(steps * args.batch + 256, 0)
        Xv, Yv = _data(steps * args.batch + 256, 1)
        ours, l1 = bench_ours(P, sizes, steps, args.batch, X, Y)
        ref, l2 = bench_reference(P, sizes, steps, args.batch, X, Y, Xv, Yv)
        row = {
            "P": P,
            "steps": steps,
            "ours_net_samples_per_s": ours,
            "reference_net_samples_per_s": ref,
            "speedup": ours / ref,
            "final_batch_loss_ours": l1,
            "final_batch_loss_reference": l2,
        }
        rows.append(row)
        print(
            f"P={P:4d} steps={steps:4d}  ours {ours:12.0f}  reference {ref:12.0f} net-samples/s  "
            f"speedup {ours / ref:5.2f}x",
            flush=True,
        )
    return {
        "sizes": list(sizes),
        "batch": args.batch,
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "rows": rows,
        "target_speedup": 3.0,
    }


def study(args) -> dict:
    from nets import (
        DEFAULT_SCHEDULE,
        MLPConfig,
        MonteCarloConfig,
        PruneConfig,
        Splits,
        TrainConfig,
        analyze,
        load_data,
        run_montecarlo,
    )

    data_path = args.data
    if data_path is None:
        from moth_ocp.data import DatasetSpec, generate_dataset

        data_path = Path(tempfile.mkdtemp()) / "study.h5"
        print(f"generating {args.rows} rows -> {data_path}", file=sys.stderr)
        generate_dataset(
            data_path, DatasetSpec(n=args.rows, seed=args.seed, method=args.method), workers=args.workers
        )
    data = load_data(data_path, max_rows=args.rows)
    splits = Splits.from_data(data)
    mlp = MLPConfig(sizes=(10, *args.hidden, 7))
    tc = TrainConfig(max_epochs=args.max_epochs)
    pc = PruneConfig(schedule=DEFAULT_SCHEDULE)
    mc = MonteCarloConfig(n_networks=args.networks, parallel=args.parallel or args.networks, seed=args.seed)
    out = Path(args.out_dir or tempfile.mkdtemp(prefix="nets_study_"))
    t = time.time()
    run_montecarlo(
        splits,
        out,
        mlp,
        tc,
        pc,
        mc,
        data_info={"path": str(data_path), "rows": args.rows, "input_names": list(data.input_names)},
    )
    a = analyze(out, threshold=1e-3)
    levels = {k: v for k, v in a["optimal_count"].items() if v}
    return {
        "rows": args.rows,
        "n_train": len(splits.X_train),
        "networks": args.networks,
        "sizes": list(mlp.sizes),
        "seconds": time.time() - t,
        "out_dir": str(out),
        "median_dense_val_loss": a["median_dense_loss"],
        "optimal_count": levels,
        "never_under_threshold": a["never_under_threshold"],
        "analysed_sparsity": a["analysed_sparsity"],
        "layer_table": a.get("layer_table"),
        "input_connections": a.get("input_connections"),
        "paper": {
            "median_dense_loss": 7.9e-4,
            "optimal_at_0.93": "858/1320",
            "optimal_at_0.95": "5/1320",
            "table1_mean_remaining": [280, 11199, 11199, 447, 8],
        },
    }


def main(argv=None) -> int:
    ints = lambda s: tuple(int(v) for v in s.split(","))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--P", type=ints, default=(1, 8, 32, 128), help="networks at once (1,8,32,128)")
    ap.add_argument("--hidden", type=ints, default=(400, 400, 400, 16))
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument(
        "--steps", type=int, default=None, help="timed batches per P (default clip(1600/P, 10, 200))"
    )
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--study", action="store_true", help="also run the laptop-scale Monte Carlo study")
    ap.add_argument("--data", default=None, help="study dataset (default: generate --rows rows)")
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--networks", type=int, default=16)
    ap.add_argument("--parallel", type=int, default=None)
    ap.add_argument("--max-epochs", type=int, default=100)
    ap.add_argument("--method", default="fast", help="integrator when generating the study dataset")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out-dir", default=None, help="study output directory (resumable)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    res = json.loads(Path(args.out).read_text()) if Path(args.out).exists() else {}
    if not args.no_throughput:
        res["throughput"] = throughput(args)
    if args.study:
        res["study"] = study(args)
        print(json.dumps(res["study"], indent=1, default=float))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1, default=float))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
