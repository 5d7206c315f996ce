"""``moth-ocp train | prune | montecarlo | analyze``: the networks on the foundation's HDF5 datasets.

Outputs (file layouts: see ``nets/_io.py`` and ``nets/_montecarlo.py``):
    train       --out NETS.h5|.npz   a networks file: P dense networks, masks all ones; meta holds the
                                     configs, network ids, seed, per-network dense train/val/test
                                     loss, scalers (JSON) and data description; extra_batch_loss (n, P)
    prune       --out RUN.h5         a run file: losses per network and level, batch losses, weights
                                     and masks per level
    montecarlo  --out DIR            manifest.json + batch_{b:05d}.h5 run files (resumable)
    analyze     SOURCE               prints the summary; writes JSON (default SOURCE/analysis.json for a
                                     directory, RUN.analysis.json for a file)
Imports of jax (nets) happen inside run_* only; ``add_arguments_*`` need only argparse.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = [
    "add_arguments_train",
    "run_train",
    "add_arguments_prune",
    "run_prune",
    "add_arguments_montecarlo",
    "run_montecarlo",
    "add_arguments_analyze",
    "run_analyze",
]


def _floats(s: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in s.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None


def _ints(s: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in s.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None


def _add_data(p):
    g = p.add_argument_group("data")
    g.add_argument("--data", required=True, help="HDF5 dataset written by `moth-ocp generate`")
    g.add_argument("--max-rows", type=int, default=None, help="use only the first N rows of the file")
    g.add_argument("--val-fraction", type=float, default=0.2, help="validation share of non-test rows (0.2)")
    g.add_argument("--test-fraction", type=float, default=0.1, help="test share of all rows (0.1)")


def _add_net(p):
    g = p.add_argument_group("network and training")
    g.add_argument("--hidden", type=_ints, default=(400, 400, 400, 16), help="hidden widths (400,400,400,16)")
    g.add_argument("--activation", choices=("tanh", "arctan"), default="tanh")
    g.add_argument("--init", choices=("normal", "lecun", "glorot"), default="normal")
    g.add_argument("--init-scale", type=float, default=0.2, help="std of the normal init (0.2 = 1/5)")
    g.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate (5e-4)")
    g.add_argument("--batch-size", type=int, default=128)
    g.add_argument("--max-epochs", type=int, default=100, help="cap on dense epochs (early stop ends sooner)")
    g.add_argument("--no-early-stop", action="store_true", help="train every phase to its epoch cap")
    g.add_argument("--no-shuffle", action="store_true", help="fixed batch order (as the authors' code)")
    g.add_argument(
        "--data-seed", type=int, default=0, help="seed of the batch order (shared by all networks)"
    )
    g.add_argument("--block", type=int, default=100, help="batches per jitted call")


def _add_prune(p):
    g = p.add_argument_group("pruning")
    g.add_argument(
        "--schedule", type=_floats, default=None, help="absolute sparsities (default 0.15,...,0.98)"
    )
    g.add_argument("--mode", choices=("masked", "manual"), default="masked")
    g.add_argument("--scope", choices=("layer", "global"), default="layer")
    g.add_argument("--prune-biases", action="store_true", help="prune biases too (own ranking)")
    g.add_argument("--keep-optimizer", action="store_true", help="keep Adam moments across levels")
    g.add_argument("--level-epochs", type=int, default=1, help="retraining epochs per level (1)")


def _configs(args, n_in=10, n_out=7):
    from nets import MLPConfig, TrainConfig

    mlp = MLPConfig(
        sizes=(n_in, *args.hidden, n_out),
        activation=args.activation,
        init=args.init,
        init_scale=args.init_scale,
    )
    tc = TrainConfig(
        learning_rate=args.lr,
        batch_size=args.batch_size,
        max_epochs=args.max_epochs,
        early_stopping=not args.no_early_stop,
        shuffle=not args.no_shuffle,
        data_seed=args.data_seed,
        block=args.block,
    )
    return mlp, tc


def _prune_config(args):
    from nets import DEFAULT_SCHEDULE, PruneConfig

    return PruneConfig(
        schedule=args.schedule or DEFAULT_SCHEDULE,
        mode=args.mode,
        scope=args.scope,
        prune_biases=args.prune_biases,
        reset_optimizer=not args.keep_optimizer,
        level_epochs=args.level_epochs,
    )


def _load(args):
    from nets import Splits

    from ..data import load_network_data as load_data

    t = time.time()
    data = load_data(
        args.data, test_fraction=args.test_fraction, val_fraction=args.val_fraction, max_rows=args.max_rows
    )
    splits = Splits.from_data(data)
    info = {
        "path": str(Path(args.data).resolve()),
        "max_rows": args.max_rows,
        "val_fraction": args.val_fraction,
        "test_fraction": args.test_fraction,
        "n_train": len(splits.X_train),
        "n_val": len(splits.X_val),
        "n_test": len(splits.X_test),
        "input_names": list(data.input_names),
        "output_names": list(data.output_names),
        "x_scaler": json.loads(data.x_scaler.to_json()),
        "y_scaler": json.loads(data.y_scaler.to_json()),
    }
    print(
        f"data: {info['n_train']} train / {info['n_val']} val / {info['n_test']} test rows "
        f"({time.time() - t:.1f} s)",
        file=sys.stderr,
    )
    return splits, info


def _bar(desc, total, args):
    """Progress in optimizer steps (one step = one minibatch); the early stop may end sooner."""
    from nets import progress_bar

    return progress_bar(total, desc, "step", quiet=args.quiet)


def _add_quiet(p):
    p.add_argument("--quiet", action="store_true",
                   help="no progress (a bar on a terminal, a line every 10 s or 10%% otherwise)")


# ---------------------------------------------------------------- train
def add_arguments_train(p: argparse.ArgumentParser) -> None:
    _add_data(p)
    _add_quiet(p)
    _add_net(p)
    p.add_argument("--networks", type=int, default=1, help="networks trained at once (P)")
    p.add_argument("--seed", type=int, default=0, help="network i starts from fold_in(PRNGKey(seed), i)")
    p.add_argument("--out", required=True, help="networks file (.h5 or .npz)")


def run_train(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from nets import check_xy, init_stacked, network_keys, save_networks, train_dense
    from nets import eval_all as _eval_all

    from .._util import check_output_path

    check_output_path(args.out, "--out")  # before any training: a read-only target fails now
    if args.networks < 1:
        raise ValueError(f"--networks must be >= 1, got {args.networks}")
    splits, info = _load(args)
    mlp, tc = _configs(args, splits.X_train.shape[1], splits.Y_train.shape[1])
    check_xy(splits.X_train, splits.Y_train, mlp, "training split")
    ids = np.arange(args.networks)
    params = init_stacked(network_keys(args.seed, ids), mlp)
    t = time.time()
    from nets import step_budget

    bar = _bar(f"train {args.networks} nets", step_budget(len(splits.X_train), tc), args)
    try:
        state, log = train_dense(params, splits, mlp, tc, progress=bar.update)
    finally:
        bar.close()
    tr, va, te = _eval_all(state.params, state.masks, splits, mlp, tc, True)
    meta = {
        "format_note": "moth-ocp train output",
        "mlp": dataclasses.asdict(mlp),
        "train": dataclasses.asdict(tc),
        "seed": args.seed,
        "network_ids": ids.tolist(),
        "data": info,
        "seconds": time.time() - t,
        "n_batches": log.n_steps.tolist(),
        "stopped": log.stopped.tolist(),
        "loss": {"train": tr.tolist(), "val": va.tolist(), "test": [None if np.isnan(v) else v for v in te]},
    }
    save_networks(args.out, state.params, None, meta, extra={"batch_loss": log.losses})
    print(
        f"trained {args.networks} network(s) in {time.time() - t:.1f} s; val loss median "
        f"{np.median(va):.3g} [{va.min():.3g}, {va.max():.3g}] -> {args.out}"
    )
    return 0


# ---------------------------------------------------------------- prune
def add_arguments_prune(p: argparse.ArgumentParser) -> None:
    _add_data(p)
    _add_quiet(p)
    _add_net(p)
    _add_prune(p)
    p.add_argument(
        "--trained",
        dest="init_file",
        default=None,
        help="networks file from `moth-ocp train` (dense, trained); its architecture is used "
        "(default: none, train from scratch)",
    )
    p.add_argument(
        "--networks", type=int, default=1, help="without --trained: networks to train from scratch"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-weights", action="store_true", help="store losses only, not weights/masks per level")
    p.add_argument("--out", required=True, help="run file (.h5)")


def run_prune(args: argparse.Namespace) -> int:
    import dataclasses

    import jax.numpy as jnp
    import numpy as np

    from nets import check_xy, init_stacked, load_networks, mlp_from_meta, network_keys, run_sequence_to_file

    splits, info = _load(args)
    mlp, tc = _configs(args, splits.X_train.shape[1], splits.Y_train.shape[1])
    pc = _prune_config(args)
    if args.init_file:
        params, masks, meta = load_networks(args.init_file)
        mlp = mlp_from_meta(meta)
        if any(np.any(np.asarray(m) == 0) for m in masks.weights):
            raise ValueError(
                f"{args.init_file}: networks are already pruned; prune starts from dense networks"
            )
        params = type(params)(
            tuple(jnp.asarray(w) for w in params.weights), tuple(jnp.asarray(b) for b in params.biases)
        )
        ids = np.asarray(meta.get("network_ids", range(params.weights[0].shape[0])))
        dense_trained = True
    else:
        ids = np.arange(args.networks)
        params = init_stacked(network_keys(args.seed, ids), mlp)
        dense_trained = False
    check_xy(splits.X_train, splits.Y_train, mlp, "training split")
    sparsity = np.array((0.0,) + pc.schedule)
    t = time.time()
    from nets import step_budget

    bar = _bar(f"prune {len(ids)} nets", step_budget(len(splits.X_train), tc, pc, dense=not dense_trained),
               args)
    meta = {
        "config": {
            "mlp": dataclasses.asdict(mlp),
            "train": dataclasses.asdict(tc),
            "prune": dataclasses.asdict(pc),
        },
        "data": info,
        "network_ids": ids.tolist(),
        "init_file": args.init_file,
        "seed": args.seed,
    }
    try:
        res = run_sequence_to_file(args.out, params, ids, splits, mlp, tc, pc, meta,
                                   store_weights=not args.no_weights, progress=bar.update,
                                   dense_trained=dense_trained)
    finally:
        bar.close()
    print("sparsity  median val loss")
    for s, v in zip(sparsity, np.nanmedian(res.val_loss, axis=0), strict=False):
        print(f"  {s:5.2f}   {v:.3e}")
    print(f"-> {args.out} ({time.time() - t:.1f} s)")
    return 0


# ---------------------------------------------------------------- montecarlo
def add_arguments_montecarlo(p: argparse.ArgumentParser) -> None:
    _add_data(p)
    _add_quiet(p)
    _add_net(p)
    _add_prune(p)
    p.add_argument("--networks", type=int, default=1320, help="networks in the study (paper 1320)")
    p.add_argument("--parallel", type=int, default=400, help="networks trained at once (paper 400)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-weights", action="store_true", help="store losses only")
    p.add_argument(
        "--no-train-eval", action="store_true", help="skip whole-training-split evaluation per level"
    )
    p.add_argument("--out", required=True, help="output directory (rerun to resume)")
    p.add_argument(
        "--protocol",
        choices=("paper", "improved"),
        default=None,
        help="a named procedure (nets.Protocol): 'paper' = the authors' published procedure (joint "
        "early stop, one Adam for the whole sequence, int(cN)+1 counts with masks rebuilt each level, "
        "optimality on the training split); 'improved' = this project's recipe (the paper's training, "
        "a floor of one weight per output so no output is cut off, per-network stop, monotone masks, "
        "validation split).  Network, training and "
        "pruning flags that differ from their defaults override the protocol's values.  Without "
        "--protocol the flags alone define the study (default: none)",
    )
    p.add_argument("--dense-batches", type=int, default=None,
                   help="batch budget of the dense phase (default: the protocol's; none without --protocol)")
    p.add_argument("--level-batches", type=int, default=None,
                   help="batch budget of each pruning level (default: the protocol's; none without it)")
    p.add_argument(
        "--eval-train-rows",
        type=int,
        default=None,
        help="evaluate the training split on this many fixed random rows (default: the protocol's; all rows "
        "without --protocol)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:8786",
        help="run the batches on this Dask cluster (--data and --out on a filesystem the workers share)",
    )


# montecarlo flag -> (config, field) it overrides under --protocol
_PROTOCOL_OVERRIDES = {
    "lr": ("train", "learning_rate"), "batch_size": ("train", "batch_size"),
    "max_epochs": ("train", "max_epochs"), "data_seed": ("train", "data_seed"), "block": ("train", "block"),
    "schedule": ("prune", "schedule"), "mode": ("prune", "mode"), "scope": ("prune", "scope"),
    "prune_biases": ("prune", "prune_biases"), "level_epochs": ("prune", "level_epochs"),
    "dense_batches": ("train", "dense_batches"), "level_batches": ("prune", "level_batches"),
}


def _protocol_configs(args, n_in: int, n_out: int):
    """(mlp, train, prune, montecarlo) configs of ``--protocol`` with the explicitly changed flags applied."""
    import dataclasses

    from nets import get_protocol

    defaults = argparse.ArgumentParser()
    add_arguments_montecarlo(defaults)
    default = vars(defaults.parse_args(["--data", "-", "--out", "-"]))
    over: dict[str, dict] = {"train": {}, "prune": {}}
    for flag, (cfg, name) in _PROTOCOL_OVERRIDES.items():
        if getattr(args, flag) != default[flag]:
            over[cfg][name] = getattr(args, flag)
    if args.no_early_stop:
        over["train"]["early_stopping"] = False
    if args.no_shuffle:
        over["train"]["shuffle"] = False
    if args.keep_optimizer:
        over["prune"]["reset_optimizer"] = False
    kw = {} if args.eval_train_rows is None else {"eval_train_rows": args.eval_train_rows}
    pr = get_protocol(args.protocol, train=over["train"], prune=over["prune"], **kw)
    mlp = pr.mlp
    changed = {f: getattr(args, f) for f in ("hidden", "activation", "init", "init_scale")
               if getattr(args, f) != default[f]}
    if changed or mlp.sizes[0] != n_in or mlp.sizes[-1] != n_out:
        sizes = (n_in, *changed.pop("hidden", mlp.sizes[1:-1]), n_out)
        mlp = dataclasses.replace(mlp, sizes=sizes, **changed)
    mc = pr.montecarlo(args.networks, args.parallel, args.seed, store_weights=not args.no_weights)
    if args.no_train_eval:
        mc = dataclasses.replace(mc, eval_train=False)
    return pr, mlp, pr.train, pr.prune, mc


def run_montecarlo(args: argparse.Namespace) -> int:
    from nets import MonteCarloConfig
    from nets import run_montecarlo as run

    splits, info = _load(args)
    if args.protocol:
        pr, mlp, tc, pc, mc = _protocol_configs(args, splits.X_train.shape[1], splits.Y_train.shape[1])
        info = {**info, "protocol": pr.name, "optimality_split": pr.split, "threshold": pr.threshold}
        print(f"protocol {pr.name}: optimality on the {pr.split} split at {pr.threshold:g}", file=sys.stderr)
    else:
        mc = MonteCarloConfig(
            n_networks=args.networks,
            parallel=args.parallel,
            seed=args.seed,
            store_weights=not args.no_weights,
            eval_train=not args.no_train_eval,
            eval_train_rows=args.eval_train_rows,
        )
        mlp, tc = _configs(args, splits.X_train.shape[1], splits.Y_train.shape[1])
        pc = _prune_config(args)
        if args.dense_batches is not None or args.level_batches is not None:
            import dataclasses

            tc = dataclasses.replace(tc, dense_batches=args.dense_batches)
            pc = dataclasses.replace(pc, level_batches=args.level_batches)
    t = time.time()
    if getattr(args, "scheduler", None):
        from ..distributed import montecarlo_dask

        data_args = {"path": args.data, "test_fraction": args.test_fraction,
                     "val_fraction": args.val_fraction, "max_rows": args.max_rows}
        paths = montecarlo_dask(args.scheduler, data_args, args.out, mlp, tc, pc, mc, splits=splits,
                                data_info=info)
    else:
        paths = run(splits, args.out, mlp, tc, pc, mc, data_info=info, progress=not args.quiet)
    print(
        f"{len(paths)} batch file(s) in {args.out} ({time.time() - t:.1f} s); "
        f"`moth-ocp analyze {args.out}` summarises them"
    )
    return 0


# ---------------------------------------------------------------- analyze
def add_arguments_analyze(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="montecarlo output directory or one run file")
    p.add_argument("--threshold", type=float, default=1e-3, help="loss threshold for optimal sparsity (1e-3)")
    p.add_argument(
        "--relative-threshold",
        type=float,
        default=None,
        metavar="R",
        help="threshold = R x the median dense (level 0) loss on the split, instead of --threshold "
        "(the paper's ratio: 1e-3 / 7.9e-4 = 1.27; default: none, the absolute --threshold)",
    )
    p.add_argument(
        "--split",
        choices=("val", "test", "train"),
        default=None,
        help="split whose loss decides optimality (default: the run's --protocol split, else val)",
    )
    p.add_argument("--level", type=int, default=None, help="level index for the layer table (default: mode)")
    p.add_argument("--out", default=None,
                   help="JSON output path (default: SOURCE/analysis.json, or RUN.analysis.json for a file)")


def run_analyze(args: argparse.Namespace) -> int:
    from nets import analyze, format_report

    src = Path(args.source)
    split = args.split
    if split is None:  # a montecarlo run made with --protocol records the split that decides optimality
        manifest = src / "manifest.json"
        data = json.loads(manifest.read_text()).get("data", {}) if manifest.is_file() else {}
        split = data.get("optimality_split", "val")
    a = analyze(args.source, threshold=args.threshold, split=split, level=args.level,
                relative_threshold=args.relative_threshold)
    out = (
        Path(args.out)
        if args.out
        else (src / "analysis.json" if src.is_dir() else src.with_suffix(".analysis.json"))
    )
    print(format_report(a))
    from .._util import write_text_atomic

    write_text_atomic(out, json.dumps(a, indent=1, default=float))
    print(f"-> {out}")
    return 0
