"""The paper-scale pruning study (issue 10): one protocol, N networks, resumable pieces, a JSON report.

Run (or resume) a study, one network batch per piece; after every finished piece the JSON report
is rewritten from the pieces finished so far (``complete: false`` and ``networks_done`` until the
last one), so partial results can be committed:

    python -m benchmarks.paper_study --protocol paper \
        --train /work/data/paper_train_10M_seed101.h5 --test /work/data/paper_test_5M_seed102.h5 \
        --networks 16 --parallel 4 --seed 0 --out benchmarks/results/paper_study \
        --data-command "moth-ocp generate --n 10000000 --seed 101 \
            --out paper_train_10M_seed101.h5 --workers 2" \
        --data-command "moth-ocp generate --n 5000000 --seed 102 --out paper_test_5M_seed102.h5 --workers 2"

Kill it at any point and rerun the same command: finished pieces are skipped (each piece is one
``batch_{b:05d}.h5`` run file of ``nets.run_montecarlo``, written under a temporary name and renamed
into place when complete), so at most the batch in progress is lost.

On a 2-core machine, one process per core, each with one XLA thread and its own batch, does more
work than one process on both cores (measured on 300k rows, one pruning level: two batches in 95 s
side by side against one batch in 60 s alone, 1.26x); each process rewrites the JSON when its piece
is done, and ``--report-only`` afterwards makes the final one from all pieces:

    export XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    taskset -c 0 python -m benchmarks.paper_study ... --batches 2 &
    taskset -c 1 python -m benchmarks.paper_study ... --batches 3 &

    --batches 2,3          run only these batches (the others are left to other processes)
    --report-only          rewrite the JSON (and the optimal networks file) from the finished pieces
    --fresh FILE           evaluate the committed optimal networks on FILE (a dataset drawn with a
                           seed never used for training or selection) and add "fresh" to the JSON

Layout: OUT/<protocol>/manifest.json + batch_*.h5 (the pieces, with the weights of every level:
~40 MB each, git-ignored); OUT/<protocol>_pieces/batch_*.npz (one compact summary per finished piece,
committed: losses, batch counts, masks' layer and input counts and ghost returns per level, and the
weights at each network's optimal level; the report and a resumed run read these, so the study
survives the loss of the large pieces, e.g. on a fresh clone);
OUT/optimal_networks.npz (paper) or OUT/optimal_networks_improved.npz: the optimally sparse
networks at their optimal level with the training scalers (``nets.load_predictors``);
benchmarks/results/paper_study.json (paper) / paper_study_improved.json (improved).

Data: the training file is split 80:20 into train/validation (file order; with ``--test`` no test
split is carved from it, otherwise the last 10 % of its rows are the test split).  Scalers are fitted
on the training split.  Validation loss is evaluated at every level on a fixed random subset of
``--val-rows`` validation rows and the training loss on ``--eval-train-rows`` rows (the protocol's
cap); the test rows (``--test`` file, first ``--test-rows`` rows) are evaluated once, for the
optimally sparse networks, through ``nets.load_predictors``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

import moth_ocp
import nets

RESULTS = Path(__file__).resolve().parent / "results"
MAX_NPZ_BYTES = 10 * 1024 * 1024


def _json_path(protocol: str) -> Path:
    return RESULTS / ("paper_study.json" if protocol == "paper" else f"paper_study_{protocol}.json")


def _npz_name(protocol: str) -> str:
    return "optimal_networks.npz" if protocol == "paper" else f"optimal_networks_{protocol}.npz"


def _subset(n: int, k: int | None, seed: int, salt: int) -> np.ndarray | None:
    if k is None or k >= n:
        return None
    return np.sort(np.random.default_rng([seed, salt]).choice(n, k, replace=False))


def load_splits(args):
    """Scaled splits (train full, val subset, test empty) + data description with the scalers."""
    t = time.time()
    test_fraction = 0.0 if args.test else 0.1
    data = moth_ocp.load_network_data(
        args.train, test_fraction=test_fraction, val_fraction=0.2, max_rows=args.max_rows
    )
    vrows = _subset(len(data.X_val), args.val_rows, args.seed, 0x7A1)
    Xv, Yv = (data.X_val, data.Y_val) if vrows is None else (data.X_val[vrows], data.Y_val[vrows])
    e = np.zeros((0, data.X_train.shape[1]), np.float32)
    splits = nets.Splits(
        data.X_train, data.Y_train, Xv, Yv, e, np.zeros((0, data.Y_train.shape[1]), np.float32)
    )
    info = {
        "path": os.path.basename(args.train),
        "max_rows": args.max_rows,
        "val_fraction": 0.2,
        "test_fraction": test_fraction,
        "n_train": int(len(data.X_train)),
        "n_val": int(len(data.X_val)),
        "n_val_evaluated": int(len(Xv)),
        "n_excluded_failed": int(data.n_excluded),
        "input_names": list(data.input_names),
        "output_names": list(data.output_names),
        "x_scaler": json.loads(data.x_scaler.to_json()),
        "y_scaler": json.loads(data.y_scaler.to_json()),
    }
    held_out = None
    if not args.test and len(data.X_test):
        held_out = (
            data.x_scaler.inverse_transform(data.X_test),
            data.y_scaler.inverse_transform(data.Y_test),
        )
    print(
        f"data: {info['n_train']} train / {len(Xv)} of {info['n_val']} val rows ({time.time() - t:.0f} s)",
        file=sys.stderr,
        flush=True,
    )
    return splits, info, held_out


def physical_rows(path, max_rows: int | None):
    """Physical network inputs/outputs of all certified rows of a dataset file (first max_rows)."""
    d = moth_ocp.load_network_data(path, test_fraction=0.0, val_fraction=0.0, max_rows=max_rows)
    return d.x_scaler.inverse_transform(d.X_train), d.y_scaler.inverse_transform(d.Y_train)


def protocol_of(args) -> nets.Protocol:
    train, prune = {}, {}
    if args.schedule:
        prune["schedule"] = tuple(float(v) for v in args.schedule.split(","))
    for item in args.set or []:
        key, _, val = item.partition("=")
        grp, _, field = key.partition(".")
        if grp not in ("train", "prune") or not field or not _:
            raise SystemExit(f"--set: expected train.FIELD=VALUE or prune.FIELD=VALUE, got {item!r}")
        (train if grp == "train" else prune)[field] = json.loads(val)
    kw = {} if args.threshold is None else {"threshold": args.threshold}
    if args.eval_train_rows is not None:
        kw["eval_train_rows"] = None if args.eval_train_rows <= 0 else args.eval_train_rows
    return nets.get_protocol(args.protocol, train=train or None, prune=prune or None, **kw)


SUMMARY_FORMAT = "moth_ocp.paper_study.piece"


def _summary_dir(out: Path, protocol: str) -> Path:
    return Path(out) / f"{protocol}_pieces"


def summarize_piece(piece: Path, threshold: float, split: str) -> dict:
    """The compact summary of one finished piece (a ``nets.run_montecarlo`` batch file).

    Returns arrays: sparsity (L,), network_id (P,), {train,val,test}_loss (P, L), n_batches (P, L),
    stopped (P, L), layer_remaining (P, L, n_layers) and input_connections (P, L, n_in) counted from
    the masks, ghost_returns (P,) (weights pruned at one level and back at the next, summed over
    levels), opt_level (P,) (the highest level with ``split`` loss <= threshold, -1: none) and the
    effective weights/biases W{i}, b{i} and masks MW{i}, Mb{i} (P, ...) at that level (level 0
    where none), plus the run's metadata JSON.
    """
    r = nets.read_run(piece)
    P, L = r.train_loss.shape
    lv = nets.optimal_levels(r.loss(split), threshold)
    layer_rem, in_conn, ghosts = [], [], np.zeros(P, np.int64)
    prev = None
    for lvl in range(L):
        _, m = nets.read_level(piece, lvl)
        cur = [np.asarray(w) > 0 for w in m.weights]  # (P, n_in, n_out) per layer
        layer_rem.append(np.stack([c.sum(axis=(1, 2)) for c in cur], axis=1))
        in_conn.append(cur[0].sum(axis=2))
        if prev is not None and lvl >= 2:  # returns between pruned levels (level 0 is dense)
            ghosts += sum(((~a) & b).sum(axis=(1, 2)) for a, b in zip(prev, cur, strict=True))
        prev = cur
    out = {
        "format": np.array(SUMMARY_FORMAT),
        "threshold": np.array(float(threshold)),
        "split": np.array(split),
        "meta": np.array(json.dumps(r.meta)),
        "sparsity": r.sparsity,
        "network_id": r.network_id,
        "train_loss": r.train_loss,
        "val_loss": r.val_loss,
        "test_loss": r.test_loss,
        "n_batches": r.n_batches,
        "stopped": r.stopped,
        "layer_remaining": np.stack(layer_rem, axis=1).astype(np.int32),
        "input_connections": np.stack(in_conn, axis=1).astype(np.int32),
        "ghost_returns": ghosts,
        "opt_level": lv.astype(np.int64),
    }
    per_level = {}
    for j in range(P):
        lvl = max(int(lv[j]), 0)
        if lvl not in per_level:
            per_level[lvl] = nets.read_level(piece, lvl)
        p, m = per_level[lvl]
        for i in range(len(p.weights)):
            arrays = (("W", p.weights[i]), ("b", p.biases[i]), ("MW", m.weights[i]), ("Mb", m.biases[i]))
            for key, arr in arrays:
                out.setdefault(f"{key}{i}", []).append(np.asarray(arr[j], np.float32))
    for k in [k for k in out if isinstance(out[k], list)]:
        out[k] = np.stack(out[k])
    return out


def _write_summary(path: Path, summary: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **summary)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _read_summary(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if str(d.get("format")) != SUMMARY_FORMAT:
        raise ValueError(f"{path}: not a paper-study piece summary (format {d.get('format')!r})")
    d["meta"] = json.loads(str(d["meta"]))
    return d


def finished_pieces(out: Path, pr: nets.Protocol) -> list[tuple[str, dict]]:
    """(name, summary) of every finished piece, in batch order.

    A piece counts when its committed summary (OUT/<protocol>_pieces/batch_*.npz) or its complete
    batch file exists; a batch file without a summary is summarised (and the summary written) here.
    A summary made with another threshold or split is re-made from its batch file, or refused.
    """
    big = Path(out) / pr.name
    sdir = _summary_dir(out, pr.name)
    names = sorted({f.stem for f in big.glob("batch_*.h5")} | {f.stem for f in sdir.glob("batch_*.npz")})
    pieces = []
    for name in names:
        spath, piece = sdir / f"{name}.npz", big / f"{name}.h5"
        summ = _read_summary(spath) if spath.exists() else None
        if summ is not None and (float(summ["threshold"]) != pr.threshold or str(summ["split"]) != pr.split):
            if not piece.exists():
                raise SystemExit(
                    f"{spath}: made for threshold {float(summ['threshold'])} / split {summ['split']}, "
                    f"this report needs {pr.threshold} / {pr.split}, and {piece} (the full piece) is gone"
                )
            summ = None
        if summ is None:
            try:
                summ = summarize_piece(piece, pr.threshold, pr.split)
            except (ValueError, OSError, KeyError):
                continue  # unfinished or unreadable piece: not counted
            _write_summary(spath, summ)
            summ["meta"] = json.loads(str(summ["meta"]))
        pieces.append((name, summ))
    return pieces


def run(args, pr: nets.Protocol, splits, info) -> None:
    mc = pr.montecarlo(args.networks, args.parallel, args.seed)
    out = Path(args.out) / pr.name
    wanted = None if not args.batches else {int(v) for v in args.batches.split(",")}
    if wanted is not None and not wanted <= set(range(mc.n_batches)):
        raise SystemExit(f"--batches {args.batches}: this study has batches 0..{mc.n_batches - 1}")
    for b in range(mc.n_batches):
        if args.max_pieces is not None and b >= args.max_pieces:
            break
        if wanted is not None and b not in wanted:
            continue
        if (_summary_dir(Path(args.out), pr.name) / f"batch_{b:05d}.npz").exists():
            print(f"batch {b}: done (committed summary), skipped", file=sys.stderr, flush=True)
            continue
        nets.run_montecarlo(
            splits, out, pr.mlp, pr.train, pr.prune, mc, data_info=info, batches=[b], progress=False
        )
        report(args, pr, info)


def _optimal(loss, threshold):
    return nets.optimal_levels(loss, threshold)


def report(args, pr: nets.Protocol, info: dict | None = None, fresh: dict | None = None) -> dict:
    """The JSON report from the finished pieces (and the optimal networks file).  One process at a
    time (an exclusive lock on OUT/.report.lock): processes of other --batches that finish while
    one writes the report wait, then write one that includes every piece finished by then."""
    import fcntl

    Path(args.out).mkdir(parents=True, exist_ok=True)
    with open(Path(args.out) / ".report.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _report(args, pr, info, fresh)


def _report(args, pr: nets.Protocol, info: dict | None, fresh: dict | None) -> dict:
    out = Path(args.out) / pr.name
    pieces = finished_pieces(Path(args.out), pr)
    runs = [sm for _, sm in pieces]
    mpath = out / "manifest.json"
    manifest = json.loads(mpath.read_text()) if mpath.exists() else {}
    if not manifest and runs:
        manifest = runs[0]["meta"]  # the run metadata of a piece carries the same config and data
    info = info or manifest.get("data", {})
    jpath = Path(args.json) if args.json else _json_path(pr.name)
    old = json.loads(jpath.read_text()) if jpath.exists() else {}
    n_total = int(manifest.get("config", {}).get("montecarlo", {}).get("n_networks", args.networks))
    if not runs:
        print("no finished pieces yet", file=sys.stderr)
        return {}
    split = pr.split
    sparsity = runs[0]["sparsity"]
    loss = np.concatenate([r[f"{split}_loss"] for r in runs])
    loss_val = np.concatenate([r["val_loss"] for r in runs])
    loss_train = np.concatenate([r["train_loss"] for r in runs])
    ids = np.concatenate([r["network_id"] for r in runs])
    n_batches = np.concatenate([r["n_batches"] for r in runs])
    lv = _optimal(loss, pr.threshold)
    opt_sp = [float(sparsity[v]) if v >= 0 else None for v in lv]
    names = info.get("input_names") or list(nets.PAPER_INPUT_NAMES)
    layer_remaining, input_conn, ghosts = [], [], []
    sel_p, sel_m, sel_rows = [], [], []
    n_layers = len(pr.mlp.weight_shapes())
    off = 0
    for r in runs:
        P = len(r["network_id"])
        for j in range(P):
            level = int(lv[off + j])
            ghosts.append(int(r["ghost_returns"][j]))
            if level < 0:
                layer_remaining.append(None)
                input_conn.append(None)
                continue
            layer_remaining.append(r["layer_remaining"][j, level].astype(int).tolist())
            input_conn.append(r["input_connections"][j, level].astype(int).tolist())
            sel_p.append(nets.MLPParams(tuple(r[f"W{i}"][j : j + 1] for i in range(n_layers)),
                                        tuple(r[f"b{i}"][j : j + 1] for i in range(n_layers))))
            sel_m.append(nets.MLPParams(tuple(r[f"MW{i}"][j : j + 1] for i in range(n_layers)),
                                        tuple(r[f"Mb{i}"][j : j + 1] for i in range(n_layers))))
            sel_rows.append(off + j)
        off += P
    wall = [float(r["meta"].get("seconds", np.nan)) for r in runs]
    res = {
        "protocol": pr.name,
        "protocol_config": json.loads(json.dumps(pr.to_json())),
        "commands": list(
            dict.fromkeys((old.get("commands") or []) + list(args.data_command or []) + [_this_command()])
        ),
        "complete": len(ids) >= n_total,
        "networks": n_total,
        "networks_done": int(len(ids)),
        "network_ids": ids.tolist(),
        "parallel": int(manifest.get("config", {}).get("montecarlo", {}).get("parallel", args.parallel)),
        "rows_train": int(info.get("n_train", 0)),
        "rows_val_evaluated": int(info.get("n_val_evaluated", info.get("n_val", 0))),
        "rows_train_evaluated": pr.eval_train_rows or int(info.get("n_train", 0)),
        "data": {k: v for k, v in info.items() if k not in ("x_scaler", "y_scaler")},
        "threshold": pr.threshold,
        "split": split,
        "levels": sparsity.tolist(),
        "loss": loss.tolist(),
        "loss_train": loss_train.tolist(),
        "loss_val": loss_val.tolist(),
        "n_batches": n_batches.tolist(),
        "optimal_level": lv.tolist(),
        "optimal_sparsity": opt_sp,
        "layer_remaining": layer_remaining,
        "layer_sizes": [a * b for a, b in pr.mlp.weight_shapes()],
        "input_names": names,
        "input_connections": input_conn,
        "ghost_returns": ghosts,
        "wall_s": float(np.nansum(wall)),
        "batch_wall_s": wall,
        "pieces": [_repo_relative(_summary_dir(Path(args.out), pr.name) / f"{n}.npz") for n, _ in pieces],
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "backend": _backend()},
        "summary": _summary(loss, lv, sparsity, layer_remaining, input_conn, names),
    }
    if sel_p:
        stack = nets.MLPParams(
            *(
                tuple(np.concatenate([getattr(p, k)[i] for p in sel_p]) for i in range(len(sel_p[0].weights)))
                for k in ("weights", "biases")
            )
        )
        mstack = nets.MLPParams(
            *(
                tuple(np.concatenate([getattr(m, k)[i] for m in sel_m]) for i in range(len(sel_m[0].weights)))
                for k in ("weights", "biases")
            )
        )
        sc = nets.scalers_from(info["x_scaler"], info["y_scaler"]) if "x_scaler" in info else None
        npz = Path(args.out) / _npz_name(pr.name)
        meta = {
            "mlp": dataclasses.asdict(pr.mlp),
            "protocol": pr.name,
            "input_names": names,
            "output_names": info.get("output_names") or list(nets.PAPER_OUTPUT_NAMES),
            "threshold": pr.threshold,
            "split": split,
            "per_network": {
                "network_id": [int(ids[i]) for i in sel_rows],
                "level": [int(lv[i]) for i in sel_rows],
                "sparsity": [float(sparsity[lv[i]]) for i in sel_rows],
                f"{split}_loss": [float(loss[i, lv[i]]) for i in sel_rows],
            },
        }
        if sc is not None:
            nets.save_networks(npz, stack, mstack, meta, scalers=sc)
            size = npz.stat().st_size
            res["optimal_networks"] = {
                "path": _repo_relative(npz),
                "networks": len(sel_rows),
                "bytes": size,
            }
            if size > MAX_NPZ_BYTES:
                print(f"warning: {npz} is {size / 2**20:.1f} MiB (> 10 MiB)", file=sys.stderr)
    if getattr(args, "held_out", None) is not None and sel_p:
        res["test"] = _evaluate_file(args.out, pr.name, *args.held_out, label=args.held_out_label)
    elif old.get("test") and old.get("networks_done") == res["networks_done"]:
        res["test"] = old["test"]
    if fresh is not None:
        res["fresh"] = fresh
    elif old.get("fresh") and old.get("networks_done") == res["networks_done"]:
        res["fresh"] = old["fresh"]
    jpath.parent.mkdir(parents=True, exist_ok=True)
    tmp = jpath.with_name(f".{jpath.name}.{os.getpid()}.tmp")  # one per process (--batches)
    tmp.write_text(json.dumps(res, indent=1, default=_nan_none))
    tmp.replace(jpath)
    s = res["summary"]
    print(
        f"{pr.name}: {res['networks_done']}/{n_total} networks; median dense {split} loss "
        f"{s['median_dense_loss']:.3g}; optimal >= 0.93: {s['share_optimal_ge_0.93']:.2f}; "
        f"median optimal sparsity {s['median_optimal_sparsity']} -> {jpath}",
        file=sys.stderr,
        flush=True,
    )
    return res


def _summary(loss, lv, sparsity, layer_remaining, input_conn, names) -> dict:
    L = len(sparsity)
    counts = nets.optimal_counts(lv, L)
    opt = np.array([sparsity[v] if v >= 0 else -1.0 for v in lv])
    ok = opt >= 0
    at93 = [i for i, v in enumerate(lv) if v >= 0 and abs(sparsity[v] - 0.93) < 1e-9]
    out = {
        "median_dense_loss": float(np.nanmedian(loss[:, 0])),
        "median_loss_by_level": [float(v) for v in np.nanmedian(loss, axis=0)],
        "optimal_count_by_level": {f"{s:.2f}": int(c) for s, c in zip(sparsity, counts, strict=True)},
        "never_under_threshold": int((~ok).sum()),
        "share_optimal_ge_0.93": float(np.mean(opt >= 0.93 - 1e-9)),
        "share_optimal_ge_0.95": float(np.mean(opt >= 0.95 - 1e-9)),
        "median_optimal_sparsity": float(np.median(opt[ok])) if ok.any() else None,
        "median_optimal_sparsity_all": float(np.median(np.where(ok, opt, 0.0))),
        "paper": {
            "median_dense_loss": 7.9e-4,
            "share_optimal_at_0.93": 858 / 1320,
            "table1_mean_remaining": [280, 11199, 11199, 447, 8],
            "table1_variance": [23, 0, 0, 0.04, 6],
        },
    }
    if at93:
        lr = np.array([layer_remaining[i] for i in at93], float)
        ic = np.array([input_conn[i] for i in at93], float)
        out["table1_at_0.93"] = {
            "networks": len(at93),
            "mean_remaining": lr.mean(axis=0).tolist(),
            "variance": lr.var(axis=0).tolist(),
        }
        out["input_connections_at_0.93"] = {
            n: {
                "median": float(np.median(ic[:, j])),
                "min": float(ic[:, j].min()),
                "max": float(ic[:, j].max()),
                "networks_fully_pruned": int((ic[:, j] == 0).sum()),
            }
            for j, n in enumerate(names)
        }
    return out


def _evaluate_file(out_dir, protocol, X, Y, label) -> dict:
    preds = nets.load_predictors(Path(out_dir) / _npz_name(protocol))
    t = time.time()
    losses = [p.loss(X, Y) for p in preds]
    return {
        "file": label,
        "rows": int(len(X)),
        "network_id": [p.meta.get("network_id") for p in preds],
        "sparsity": [p.sparsity for p in preds],
        "loss": losses,
        "max_loss": float(max(losses)),
        "median_loss": float(np.median(losses)),
        "seconds": time.time() - t,
    }


def _nan_none(v):
    if isinstance(v, float | np.floating):
        return None if not np.isfinite(v) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    raise TypeError(type(v))


def _repo_relative(path: Path) -> str:
    root = RESULTS.parent.parent
    p = Path(path).resolve()
    return str(p.relative_to(root)) if p.is_relative_to(root) else str(path)


def _this_command() -> str:
    return "python -m benchmarks.paper_study " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _backend() -> str:
    import jax

    return f"jax {jax.__version__} {jax.default_backend()}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.paper_study", description=__doc__.split("\n")[0])
    ap.add_argument("--train", help="training dataset (moth-ocp generate); split 80:20 train/val")
    ap.add_argument("--test", default=None, help="separate test dataset (scaled with the training scalers)")
    ap.add_argument(
        "--test-rows", type=int, default=1_000_000, help="test rows evaluated (first N; 1,000,000)"
    )
    ap.add_argument("--protocol", choices=sorted(nets.PROTOCOLS), default="paper")
    ap.add_argument("--networks", type=int, default=16)
    ap.add_argument("--parallel", type=int, default=4, help="networks per batch (one piece)")
    ap.add_argument("--seed", type=int, default=0, help="network i starts from fold_in(PRNGKey(seed), i)")
    ap.add_argument("--out", default=str(RESULTS / "paper_study"), help="pieces folder")
    ap.add_argument(
        "--json", default=None, help="report path (default benchmarks/results/paper_study[_improved].json)"
    )
    ap.add_argument("--max-rows", type=int, default=None, help="use only the first N rows of --train")
    ap.add_argument(
        "--val-rows", type=int, default=200_000, help="validation rows evaluated per level (subset)"
    )
    ap.add_argument(
        "--eval-train-rows",
        type=int,
        default=None,
        help="training rows evaluated per level (default: the protocol's 1,000,000; 0 = all)",
    )
    ap.add_argument("--schedule", default=None, help="override the sparsity schedule (timing runs)")
    ap.add_argument("--threshold", type=float, default=None, help="optimality threshold (protocol: 1e-3)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="train.FIELD=JSON",
        help="override a TrainConfig/PruneConfig field of the protocol (recorded; repeatable)",
    )
    ap.add_argument("--max-pieces", type=int, default=None, help="stop after this many batches (timing runs)")
    ap.add_argument(
        "--batches",
        default=None,
        help="run only these batch indices, e.g. 2 or 2,3 (one process per core: each takes its own)",
    )
    ap.add_argument(
        "--data-command",
        action="append",
        default=[],
        help="the command that made a data file (recorded in the JSON; repeatable)",
    )
    ap.add_argument("--report-only", action="store_true", help="only rewrite the JSON from finished pieces")
    ap.add_argument(
        "--fresh", default=None, help="dataset drawn with an unused seed: evaluate the optimal networks"
    )
    ap.add_argument("--fresh-rows", type=int, default=None, help="rows of --fresh used (first N; all)")
    args = ap.parse_args(argv)
    pr = protocol_of(args)
    args.held_out = None
    args.held_out_label = None
    if args.fresh:
        X, Y = physical_rows(args.fresh, args.fresh_rows)
        fresh = _evaluate_file(args.out, pr.name, X, Y, os.path.basename(args.fresh))
        print(
            f"fresh rows {len(X)}: loss median {fresh['median_loss']:.3g}, max {fresh['max_loss']:.3g}",
            file=sys.stderr,
        )
        report(args, pr, fresh=fresh)
        return 0
    if args.report_only:
        if args.test:
            args.held_out = physical_rows(args.test, args.test_rows)
            args.held_out_label = f"{os.path.basename(args.test)} (first {args.test_rows} rows)"
        report(args, pr)
        return 0
    if not args.train:
        ap.error("--train is required to run")
    splits, info, held = load_splits(args)
    t0 = time.time()
    run(args, pr, splits, info)
    del splits
    if args.test:
        args.held_out = physical_rows(args.test, args.test_rows)
        args.held_out_label = f"{os.path.basename(args.test)} (first {args.test_rows} rows)"
    elif held is not None:
        args.held_out = held
        args.held_out_label = f"{os.path.basename(args.train)} test split (last 10 %)"
    report(args, pr, info)
    print(f"done in {time.time() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
