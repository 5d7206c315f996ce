"""Two named training-and-pruning protocols: ``paper`` (the authors' procedure) and ``improved``.

A :class:`Protocol` bundles the configs of one study (architecture, training, pruning), the split
that decides optimality and the training-split evaluation cap.  ``PROTOCOLS[name]()`` or
``Protocol.paper()`` / ``Protocol.improved()`` build them; keyword overrides replace fields of the
train/prune configs (``Protocol.paper(train={"max_epochs": 2})``).

``paper`` - Zahn et al. 2022 (PLOS Comput Biol) as published and as the authors' JAX code does it;
each point below is a deviation of this project's defaults from the authors, restored here:

1. ``TrainConfig.stop_rule="joint"``: the authors average the batch loss over all P networks and
   stop all of them together (one ``break`` in their loop).  Paper, Methods: "early stopping was
   used on the training data ... to evaluate the decrease in loss across batches, rather than
   epochs"; rule as in the spec (windows of 500 batches, ratio 1.01, checked every 100 batches
   after 1000).
2. ``TrainConfig.joint_grad_scale=True``: their loss is that mean over P networks, so each
   network's gradient is scaled by 1/P before Adam (Adam is scale invariant except for its
   epsilon, which then acts like eps * P).
3. ``PruneConfig.reset_optimizer=False``: one Adam state for the whole sequence (authors' code).
4. ``split="train"``: optimality (loss <= 1e-3) is judged on the training split.  Paper, Methods:
   "cross-validation was omitted ... early stopping was used on the training data"; the 7.9e-4
   median dense loss and the 858/1320 networks are losses on the training data.  Evaluating all
   ~8M training rows at every level is costly, so ``eval_train_rows`` (default 1,000,000) evaluates
   a fixed random subset of the training split (the same rows for every level and network; the
   standard error of an MSE over 1M rows is ~0.1 % of the MSE); ``None`` evaluates all rows.
5. ``PruneConfig.count_rule="paper"``: int(s*N) + 1 weights pruned per matrix (Table 1: 11199 of
   160000 and 447 of 6400 remain at 0.93), and ``mask_rule="rebuild"``: the masks are rebuilt from
   the magnitudes of the raw weights at every level, so a weight pruned at one level can come back
   later ("ghost" weights; the variance of Table 1's counts).
6. Dense phase: one epoch with the early stop (``TrainConfig.max_epochs=1``; the authors' code),
   and each level one epoch with the early stop (``level_epochs=1``; paper, Methods).
Unchanged from the project: tanh (authors' code; the paper says arctan), N(0,1)/5 init, Adam 5e-4,
batch 128, layer-wise magnitude pruning of weights only (the Keras toolkit never prunes biases), the
paper's schedule 0.15 ... 0.98, evaluation on whole splits, per-epoch reshuffling (the authors used
a fixed order; ``TrainConfig.shuffle=False`` restores it).

``improved`` - this project's recipe for the same question (what is the sparsest network under the
threshold), chosen by measurement on a 300k-row dataset (see ``IMPROVED_NOTES``): LeCun
initialisation N(0, 1/n_in), per-network budgets (no coupling between networks, so results do not
depend on the grouping), a fixed batch budget per phase (dense 20,000 batches, 3,000 per level)
with a cosine learning-rate decay inside each phase (5e-4 to 1e-5) instead of the early stop, one
Adam state kept across levels, monotone masks (pruned weights stay pruned) with the project's
round-half-up count, gradual pruning in 3 sub-steps inside each level, and optimality judged on the
validation split (held-out rows; training loss evaluated on 200k rows, reported only).
It is the best of the recipes measured so far by the 1e-3 criterion, not yet a proven improvement
at high sparsity: see IMPROVED_NOTES.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from ._mlp import MLPConfig
from ._montecarlo import MonteCarloConfig
from ._prune import PruneConfig
from ._train import TrainConfig

__all__ = ["Protocol", "PROTOCOLS", "get_protocol", "IMPROVED_NOTES"]

_SPLITS = ("train", "val", "test")

IMPROVED_NOTES = """\
Measured on a 300k-row dataset (moth-ocp generate --n 300000 --seed 7; 216k train / 54k val rows),
2 networks (seed 0, ids 0 and 1) per recipe, the paper's architecture and schedule, on the 2-core CPU
under load (benchmarks/paper_study_compare.py; raw numbers in
benchmarks/results/paper_study_small_compare.jsonl).  Val loss of network 0 / network 1:

recipe                                   dense           0.65            0.93            opt. sparsity
                                                                                         at 1e-3 (val)
paper (Protocol.paper())                 1.0e-2/2.7e-2   7.8e-4/1.3e-3   1.6e-3/2.0e-3   0.75 / none
v1: N(0,1)/5 init, lr 1e-3 cosine, fresh 9.9e-4/1.1e-2   1.8e-3/5.1e-3   1.7e-3/9.0e-3   0.45 / none
    Adam per level, 8000 dense + 1500
    batches per level, 3 sub-steps
v2 = improved: LeCun init, lr 5e-4       5.2e-4/8.0e-4   5.7e-4/9.1e-4   1.7e-2/1.3e-2   0.65 / 0.65
    cosine, Adam kept, same budgets

Wall time per recipe: 816 s (paper), 1236 s (v1), 1259 s (v2).  Kept: v2 (best dense loss, the only
recipe with every network under 1e-3; best median optimal sparsity counting "none" as 0).  Not
kept: v1 (a fresh Adam at lr 1e-3 at every level spikes the loss, e.g. 1.5e-2 at 0.85).  Open:
v2 breaks down from 0.75 on, earlier than the paper's N(0,1)/5 networks (which hold ~1.6e-3 up to
0.93); a longer budget near 0.85-0.95 or the paper's init with v2's budgets are the next things to
measure.  Not measured for lack of time: the substeps (3 vs 1), cosine vs constant lr, and
early stop vs fixed budget one at a time."""


@dataclass(frozen=True)
class Protocol:
    """One study's procedure.

    name: "paper", "improved" or a custom name.  mlp/train/prune: the configs.  split: the split
    whose loss decides optimality ("train" for the paper, "val" for improved).  eval_train_rows:
    evaluate the training split on this many fixed random rows (None: all rows).
    threshold: the optimality threshold on the scaled loss (paper 1e-3).
    """

    name: str
    mlp: MLPConfig = field(default_factory=MLPConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    prune: PruneConfig = field(default_factory=PruneConfig)
    split: str = "val"
    eval_train_rows: int | None = None
    threshold: float = 1e-3

    def __post_init__(self) -> None:
        if self.split not in _SPLITS:
            raise ValueError(f"Protocol.split: one of {_SPLITS}, got {self.split!r}")
        if self.eval_train_rows is not None and int(self.eval_train_rows) < 1:
            raise ValueError(f"Protocol.eval_train_rows: must be >= 1 or None, got {self.eval_train_rows}")

    @classmethod
    def paper(cls, *, train: dict | None = None, prune: dict | None = None, **kw: Any) -> Protocol:
        """The authors' procedure (module docstring, points 1-6)."""
        tc = TrainConfig(
            learning_rate=5e-4,
            batch_size=128,
            early_stopping=True,
            stop_rule="joint",  # 1. mean loss over P networks, all stop together
            joint_grad_scale=True,  # 2. gradient of the mean-over-P loss (1/P)
            max_epochs=1,  # 6. dense phase: one epoch with the early stop
        )
        pc = PruneConfig(
            reset_optimizer=False,  # 3. one Adam state for the whole sequence
            level_epochs=1,  # 6. one epoch with the early stop per level
            count_rule="paper",  # 5. int(s*N) + 1
            mask_rule="rebuild",  # 5. masks rebuilt from |w| each level (ghost weights)
        )
        kw.setdefault("split", "train")  # 4. no cross-validation: training loss decides
        kw.setdefault("eval_train_rows", 1_000_000)
        return cls("paper", train=_replace(tc, train), prune=_replace(pc, prune), **kw)

    @classmethod
    def improved(cls, *, train: dict | None = None, prune: dict | None = None, **kw: Any) -> Protocol:
        """The project's recipe (module docstring; measurements in IMPROVED_NOTES)."""
        mlp = MLPConfig(init="lecun")  # N(0, 1/n_in): dense loss 5e-4..8e-4 vs 1e-2..2.7e-2 (notes)
        tc = TrainConfig(
            learning_rate=5e-4,
            batch_size=128,
            early_stopping=False,  # fixed budgets instead
            stop_rule="network",
            joint_grad_scale=False,
            lr_schedule="cosine",
            lr_final=0.02,
            max_epochs=100,
            dense_batches=20_000,
        )
        pc = PruneConfig(
            reset_optimizer=False,  # a fresh Adam at a high lr shocks the pruned net (notes: v1)
            level_epochs=100,
            level_batches=3_000,
            count_rule="round",
            mask_rule="monotone",
            substeps=3,
        )
        kw.setdefault("split", "val")
        kw.setdefault("eval_train_rows", 200_000)  # reported only: the validation split decides
        kw.setdefault("mlp", mlp)
        return cls("improved", train=_replace(tc, train), prune=_replace(pc, prune), **kw)

    def montecarlo(self, n_networks: int, parallel: int, seed: int = 0, **kw: Any) -> MonteCarloConfig:
        """The MonteCarloConfig of a study under this protocol (training split evaluated, capped)."""
        return MonteCarloConfig(
            n_networks=n_networks,
            parallel=parallel,
            seed=seed,
            eval_train=True,
            eval_train_rows=self.eval_train_rows,
            **kw,
        )

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def _replace(cfg, over: dict | None):
    return dataclasses.replace(cfg, **over) if over else cfg


PROTOCOLS = {"paper": Protocol.paper, "improved": Protocol.improved}


def get_protocol(name: str, **kw: Any) -> Protocol:
    """PROTOCOLS[name](**kw) with an error naming the choices."""
    try:
        return PROTOCOLS[name](**kw)
    except KeyError:
        raise ValueError(f"protocol: one of {sorted(PROTOCOLS)}, got {name!r}") from None
