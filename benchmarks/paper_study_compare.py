# ruff: noqa: E501, E741
"""Small-data comparison of protocol variants behind Protocol.improved (see nets.IMPROVED_NOTES).

Run: PYTHONPATH=. python benchmarks/paper_study_compare.py P VARIANT[,VARIANT...] OUT.jsonl  (data: /tmp/n300k.h5,
made by `moth-ocp generate --n 300000 --seed 7 --out /tmp/n300k.h5 --workers 2`).
"""  # noqa: E501

import dataclasses
import json
import sys
import time

import numpy as np

import moth_ocp
import nets
from nets import optimal_levels

P = int(sys.argv[1])
names = sys.argv[2].split(",")
out = sys.argv[3]
data = moth_ocp.load_network_data("/tmp/n300k.h5")
sp = nets.Splits.from_data(data)
print("rows", len(sp.X_train), len(sp.X_val), len(sp.X_test), flush=True)
D, LB = 8000, 1500
base = nets.Protocol.improved(train={"dense_batches": D}, prune={"level_batches": LB})
V = {
    "paper": nets.Protocol.paper(),
    "project_default": nets.Protocol("default", train=nets.TrainConfig(), prune=nets.PruneConfig()),
    "improved": base,
    "improved_sub1": nets.Protocol.improved(
        train={"dense_batches": D}, prune={"level_batches": LB, "substeps": 1}
    ),
    "improved_lr5e-4": nets.Protocol.improved(
        train={"dense_batches": D, "learning_rate": 5e-4}, prune={"level_batches": LB}
    ),
    "improved_keepadam": nets.Protocol.improved(
        train={"dense_batches": D}, prune={"level_batches": LB, "reset_optimizer": False}
    ),
    "improved_const_lr": nets.Protocol.improved(
        train={"dense_batches": D, "lr_schedule": "constant", "learning_rate": 5e-4},
        prune={"level_batches": LB},
    ),
    "improved_v2": dataclasses.replace(
        nets.Protocol.improved(
            train={"dense_batches": D, "learning_rate": 5e-4},
            prune={"level_batches": LB, "reset_optimizer": False},
        ),
        mlp=nets.MLPConfig(init="lecun"),
    ),
    "improved_es": nets.Protocol.improved(
        train={"dense_batches": D, "early_stopping": True, "lr_schedule": "constant", "learning_rate": 5e-4},
        prune={"level_batches": LB},
    ),
}
for name in names:
    pr = V[name]
    t = time.time()
    params = nets.init_stacked(nets.network_keys(0, np.arange(P)), pr.mlp)
    r = nets.run_sequence(params, sp, pr.mlp, pr.train, pr.prune, eval_train=True)
    wall = time.time() - t
    rec = {
        "variant": name,
        "P": P,
        "wall_s": wall,
        "sparsity": r.sparsity.tolist(),
        "val": r.val_loss.tolist(),
        "train": r.train_loss.tolist(),
        "test": r.test_loss.tolist(),
        "n_batches": r.n_batches.tolist(),
        "opt_val_1e-3": [float(r.sparsity[l]) if l >= 0 else None for l in optimal_levels(r.val_loss, 1e-3)],
        "opt_val_2e-3": [float(r.sparsity[l]) if l >= 0 else None for l in optimal_levels(r.val_loss, 2e-3)],
        "prune": dataclasses.asdict(pr.prune),
        "train_cfg": dataclasses.asdict(pr.train),
    }
    med = np.median(r.val_loss, axis=0)
    print(
        f"{name}: {wall:.0f}s dense val {med[0]:.3g} | 0.90 {med[9]:.3g} 0.93 {med[12]:.3g} 0.95 {med[14]:.3g} 0.98 {med[17]:.3g} | opt1e-3 {rec['opt_val_1e-3']} opt2e-3 {rec['opt_val_2e-3']}",
        flush=True,
    )
    with open(out, "a") as f:
        f.write(json.dumps(rec) + "\n")
