"""Monte Carlo study: many networks differing only in their random initialisation.

Output directory layout:
    manifest.json            configs (mlp, train, prune, montecarlo), data description; a rerun with
                             other settings is refused (names the differing fields)
    batch_{b:05d}.h5         one run file (see ``nets._io``) per batch of ``parallel`` networks:
                             networks b*parallel ... min((b+1)*parallel, n_networks) - 1
Network i is initialised from fold_in(PRNGKey(seed), i), and every network sees the same batch
order, so results do not depend on how networks are grouped - unless the training couples the
networks of a batch (``TrainConfig.stop_rule="joint"`` or ``joint_grad_scale``, the authors'
choices in ``Protocol.paper()``): then a network's result depends on its batch-mates, and a
resumed run is identical only with the same ``parallel``.  A finished batch is renamed into
place atomically; a rerun skips finished batches (resume after an interruption).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ._io import _temp_for, read_run, run_sequence_to_file
from ._mlp import MLPConfig, init_stacked, network_keys
from ._prune import PruneConfig
from ._sequence import Splits
from ._train import TrainConfig, check_xy

__all__ = ["MonteCarloConfig", "run_montecarlo", "configs_to_json"]


@dataclass(frozen=True)
class MonteCarloConfig:
    """n_networks total (paper 1320), parallel per batch (paper <= 400), seed of the init keys."""

    n_networks: int = 1320  # paper
    parallel: int = 400  # paper: at most 400 at a time on one GPU
    seed: int = 0
    store_weights: bool = True  # weights and masks per network and level in the batch files
    eval_train: bool = True  # also evaluate the training split at every level
    eval_train_rows: int | None = None  # None: every training row; else a fixed random subset

    def __post_init__(self) -> None:
        for f in ("n_networks", "parallel"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"MonteCarloConfig.{f}: must be >= 1, got {getattr(self, f)}")
        if self.eval_train_rows is not None and int(self.eval_train_rows) < 1:
            raise ValueError(
                f"MonteCarloConfig.eval_train_rows: must be >= 1 or None, got {self.eval_train_rows}"
            )
        if int(self.seed) < 0:
            raise ValueError(f"MonteCarloConfig.seed: must be >= 0, got {self.seed}")

    @property
    def n_batches(self) -> int:
        return -(-self.n_networks // self.parallel)

    def batch_ids(self, b: int) -> np.ndarray:
        return np.arange(b * self.parallel, min((b + 1) * self.parallel, self.n_networks))


def configs_to_json(**cfgs: Any) -> dict:
    return {k: dataclasses.asdict(v) for k, v in cfgs.items()}


def _diff(a, b, prefix=""):
    out = []
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
    elif a != b:
        out.append(prefix.rstrip("."))
    return out


def run_montecarlo(
    splits: Splits,
    out_dir: str | os.PathLike[str],
    mlp: MLPConfig,
    tc: TrainConfig,
    pc: PruneConfig,
    mc: MonteCarloConfig,
    *,
    data_info: dict | None = None,
    progress: bool = True,
    log: TextIO | None = None,
    batches: Sequence[int] | None = None,
) -> list[Path]:
    """Run (or resume) the study; returns the batch file paths.  log: text stream (default sys.stderr).

    batches: compute only these batch indices (None: all); ``moth_ocp.distributed`` runs one per task.
    """
    log = sys.stderr if log is None else log
    check_xy(splits.X_train, splits.Y_train, mlp, "training split")
    check_xy(splits.X_val, splits.Y_val, mlp, "validation split")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "format": "nets.montecarlo",
        "version": 1,
        "config": json.loads(json.dumps(configs_to_json(mlp=mlp, train=tc, prune=pc, montecarlo=mc))),
        "data": data_info or {},
    }
    mpath = out / "manifest.json"
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{mpath} is unreadable ({e}); remove it or use another directory") from None
        diff = _diff(old.get("config"), manifest["config"]) + _diff(
            old.get("data"), manifest["data"], "data."
        )
        if diff:
            raise ValueError(
                f"{out} holds a run with other settings ({', '.join(diff)}); "
                "use another --out or the same settings"
            )
    else:
        tmp = _temp_for(mpath)
        try:
            tmp.write_text(json.dumps(manifest, indent=1))
            tmp.replace(mpath)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    L = 1 + len(pc.schedule)
    paths = []
    for b in range(mc.n_batches):
        path = out / f"batch_{b:05d}.h5"
        paths.append(path)
        if batches is not None and b not in batches:
            continue
        ids = mc.batch_ids(b)
        if path.exists():
            try:
                r = read_run(path)
                if np.array_equal(r.network_id, ids):
                    print(f"batch {b}: done, skipped", file=log)
                    continue
            except (ValueError, OSError):
                pass
            print(f"batch {b}: unreadable or foreign file, recomputing", file=log)
        t0 = time.time()
        params = init_stacked(network_keys(mc.seed, ids), mlp)
        bar = None
        if progress:
            from ._progress import progress_bar, step_budget

            bar = progress_bar(step_budget(len(splits.X_train), tc, pc),
                               f"run file {b + 1}/{mc.n_batches} ({len(ids)} nets)", "step", leave=False)
        try:
            res = run_sequence_to_file(
                path, params, ids, splits, mlp, tc, pc,
                dict(manifest, network_ids=ids.tolist(), levels=L),
                store_weights=mc.store_weights,
                progress=bar.update if bar is not None else None,
                eval_train=mc.eval_train,
                eval_train_rows=mc.eval_train_rows,
            )
        finally:
            if bar is not None:
                bar.close()
        med = float(np.nanmedian(res.val_loss[:, 0]))
        print(
            f"batch {b}: {len(ids)} networks in {time.time() - t0:.1f} s; median dense val loss {med:.3g}",
            file=log,
        )
    return paths
