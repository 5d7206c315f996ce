"""Continue finished paper-study networks from one level with another pruning rule (recipe screening).

A full 16-network study takes hours here, so candidate rules for the high-sparsity end are screened
by taking the networks of a finished piece at one level (e.g. the paper protocol's 0.90 or 0.93
networks) and continuing the sequence from there with the changed rule, on the same data:

    python -m benchmarks.paper_study_continue \
        --piece benchmarks/results/paper_study/paper/batch_00000.h5 --level 9 \
        --train /work/data/paper_train_10M_seed101.h5 --set prune.scope='"global"' \
        --out benchmarks/results/paper_study/continue_global_from_0.90.json

The continued networks start from the piece's effective weights at ``--level`` (treated as the
trained "dense" start: level 0 of the output is that level re-evaluated) and run the rest of the
piece's schedule under ``Protocol.paper()`` with the ``--set`` overrides.  Losses are on the same
splits as the study (train subset of ``--eval-train-rows``, validation subset of ``--val-rows``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import nets
from benchmarks import paper_study


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.paper_study_continue",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--piece", required=True, help="a finished study piece (batch_*.h5 with weights)")
    ap.add_argument("--level", type=int, required=True, help="start from this level of the piece")
    ap.add_argument("--train", required=True, help="the study's training dataset")
    ap.add_argument("--set", action="append", default=[], metavar="prune.FIELD=JSON",
                    help="override a TrainConfig/PruneConfig field of Protocol.paper() (repeatable)")
    ap.add_argument("--val-rows", type=int, default=200_000)
    ap.add_argument("--eval-train-rows", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="JSON result")
    args = ap.parse_args(argv)
    r = nets.read_run(args.piece)
    if not (0 <= args.level < len(r.sparsity)):
        raise SystemExit(f"--level: the piece has levels 0..{len(r.sparsity) - 1}, got {args.level}")
    s0 = float(r.sparsity[args.level])
    sched = tuple(float(s) for s in r.sparsity if s > s0 + 1e-9)
    if not sched:
        raise SystemExit(f"--level {args.level} is the piece's last level: nothing to continue")
    ns = argparse.Namespace(train=args.train, test="given", max_rows=None, val_rows=args.val_rows,
                            seed=args.seed)
    splits, _, _ = paper_study.load_splits(ns)
    ps_args = argparse.Namespace(schedule=",".join(map(str, sched)), set=args.set, threshold=None,
                                 eval_train_rows=args.eval_train_rows, protocol="paper")
    pr = paper_study.protocol_of(ps_args)
    params, _ = nets.read_level(args.piece, args.level)
    t = time.time()
    res = nets.run_sequence(params, splits, pr.mlp, pr.train, pr.prune, dense_trained=True,
                            eval_train=True, eval_train_rows=args.eval_train_rows)
    P = len(r.network_id)
    out = {
        "command": "python -m benchmarks.paper_study_continue "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "piece": str(args.piece),
        "start_level": args.level,
        "start_sparsity": s0,
        "overrides": args.set,
        "network_id": r.network_id.tolist(),
        "sparsity": res.sparsity.tolist(),
        "train_loss": res.train_loss.tolist(),
        "val_loss": res.val_loss.tolist(),
        "n_batches": res.n_batches.tolist(),
        "optimal_sparsity_train_1e-3": [
            float(res.sparsity[v]) if v >= 0 else None for v in nets.optimal_levels(res.train_loss, 1e-3)
        ],
        "piece_train_loss_same_levels": r.train_loss[:, args.level:].tolist(),
        "layer_remaining_last": [[int(np.asarray(m[j]).sum()) for m in res.masks.weights] for j in range(P)],
        "wall_s": time.time() - t,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    np.set_printoptions(precision=3, linewidth=160)
    print(res.sparsity, res.train_loss * 1e3, out["optimal_sparsity_train_1e-3"], sep="\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
