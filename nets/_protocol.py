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
threshold).  The paper-scale study showed that the paper's procedure trains and prunes the big
layers well up to 0.93 and that its limit there is the 112-weight output matrix: layer-wise pruning
leaves 6 weights for 7 outputs at 0.94, so one output is cut off (docs/networks_and_pruning.md).
``improved`` keeps the paper's training (N(0,1)/5 init, Adam 5e-4, batch 128, one epoch with the
early stop per phase, one Adam state for the sequence) and changes:

1. ``PruneConfig.min_output_inputs=1``: no output loses its last connection (at most 7 weights above
   the count).  Screened on the paper protocol's finished networks, continued from 0.93 on the same
   8M rows (``benchmarks/results/paper_study/continue_floor_from_0.93.json``): optimal sparsity
   0.96 / 0.95 / 0.96 / 0.95 against 0.93 x 4 under the paper's rule; one global ranking over all
   matrices instead, continued from 0.90, gave 0.94 / 0.93 / 0.94 / 0.95 and higher losses at every
   level (``continue_global_from_0.90.json``), so the ranking stays layer-wise.
2. Networks are independent: ``stop_rule="network"`` and no 1/P gradient scale, so a network's
   result does not depend on the networks it was batched with.
3. ``mask_rule="monotone"`` with the exact round-half-up count: pruned weights stay pruned (no ghost
   weights), so the stored mask is the network.
4. Optimality on the validation split (held-out rows; the training loss is evaluated on 200k rows
   and reported): at 8M rows the two differ by < 1 % (the screening above gives the same levels).
The full 16-network study under ``improved`` is the measurement; see ``IMPROVED_NOTES`` for the
recipes tried before (a LeCun-init, cosine-schedule recipe chosen on 300k rows broke down from 0.75).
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
v3 (the current improved, chosen at paper scale): the paper's training and layer-wise ranking, a
floor of one incoming weight per output (PruneConfig.min_output_inputs=1), independent networks,
monotone masks, validation split.  Screening on the paper protocol's first finished piece (4
networks, 8M training rows of moth-ocp generate --n 10000000 --seed 101; python -m
benchmarks.paper_study_continue), training loss x 1e-3 at 0.93 / 0.94 / 0.95 / 0.96 / 0.97:

rule, from the piece's 0.93 networks      net 0                     net 1                     optimal
paper (layer-wise, no floor; the piece)  0.31/4.54/9.01/15.7/-     0.73/5.04/8.99/14.5/-     0.93 x 4
layer-wise + a floor of 1 per output     0.31/0.46/0.74/0.88/1.54  0.73/0.88/0.96/1.15/1.54  .96/.95/.96/.95
global ranking (continued from 0.90)     0.80/0.93/1.19/1.47/2.04  0.99/1.13/1.16/1.21/1.60  .94/.93/.94/.95

(continue_floor_from_0.93.json, continue_global_from_0.90.json in benchmarks/results/paper_study/;
1618 s and 3757 s on the loaded machine.)  The second piece's networks continued from 0.92 with the
floor (continue_floor_from_0.92_piece1.json): 0.95 and 0.96 (were 0.93 and 0.91); the other two
never get under 1e-3 (one from a poor dense start, one already cut off at 0.92 before the floor).
The floor, not more capacity, is what the paper's networks need past 0.93; global ranking prunes
the 10 x 400 and 400 x 16 matrices harder and loses accuracy.

Earlier recipes, measured on a 300k-row dataset (moth-ocp generate --n 300000 --seed 7; 216k train /
54k val rows), 2 networks each, the paper's architecture and schedule, on the loaded 2-core CPU
(raw numbers in benchmarks/results/paper_study_small_compare.jsonl).  Val loss of net 0 / net 1:

recipe                                   dense           0.65            0.93            opt. sparsity
paper (Protocol.paper())                 1.0e-2/2.7e-2   7.8e-4/1.3e-3   1.6e-3/2.0e-3   0.75 / none
v1: N(0,1)/5 init, lr 1e-3 cosine, fresh 9.9e-4/1.1e-2   1.8e-3/5.1e-3   1.7e-3/9.0e-3   0.45 / none
    Adam per level, 8000 dense + 1500
    batches per level, 3 sub-steps
v2: LeCun init, lr 5e-4 cosine, Adam     5.2e-4/8.0e-4   5.7e-4/9.1e-4   1.7e-2/1.3e-2   0.65 / 0.65
    kept, same budgets

v2 had the best dense loss but broke down from 0.75 on, earlier than the paper's N(0,1)/5 networks;
at 8M rows the paper's own procedure already reaches 0.93 (4 of 4), so v3 keeps its training."""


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
        tc = TrainConfig(
            learning_rate=5e-4,
            batch_size=128,
            early_stopping=True,
            stop_rule="network",  # 2. each network stops on its own loss
            joint_grad_scale=False,  # 2. each network's own gradient
            max_epochs=1,  # the paper's dense phase: one epoch with the early stop
        )
        pc = PruneConfig(
            reset_optimizer=False,  # one Adam state for the sequence (as the paper)
            level_epochs=1,  # one epoch with the early stop per level (as the paper)
            count_rule="round",  # 3. exact round-half-up count
            mask_rule="monotone",  # 3. pruned weights stay pruned
            min_output_inputs=1,  # 1. no output is cut off (the paper's limit at 0.93)
        )
        kw.setdefault("split", "val")  # 4. held-out rows decide
        kw.setdefault("eval_train_rows", 200_000)  # reported only: the validation split decides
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
