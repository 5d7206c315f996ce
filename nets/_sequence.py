"""The sequential pruning protocol: dense training to the early stop, then prune-and-retrain per level.

Level 0 is the dense network (sparsity 0); level l >= 1 is ``schedule[l-1]``.  After each level the
networks are evaluated on the whole validation and test splits and (optional) the training split -
all of it, or with ``eval_train_rows`` a fixed random subset of that many training rows (the same
rows at every level and for every network, drawn from rng(data_seed, 0x7E57); with 1M rows the
standard error of the MSE is negligible against the differences between levels).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import numpy as np

from ._mlp import MLPConfig, MLPParams, ones_masks
from ._prune import PruneConfig, apply_masks, magnitude_masks
from ._train import PhaseLog, TrainConfig, TrainState, evaluate, init_state, restart, train_phase

__all__ = ["Splits", "SequenceResult", "run_sequence", "train_dense"]


@dataclass(frozen=True)
class Splits:
    """Scaled arrays: X_* (n, d_in), Y_* (n, d_out) float32.  Test may be empty (n = 0)."""

    X_train: np.ndarray
    Y_train: np.ndarray
    X_val: np.ndarray
    Y_val: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray

    @classmethod
    def from_data(cls, data) -> Splits:
        """From a ``load_network_data`` result (anything with X_train ... Y_test)."""
        return cls(
            *(
                np.asarray(getattr(data, k), np.float32)
                for k in ("X_train", "Y_train", "X_val", "Y_val", "X_test", "Y_test")
            )
        )


@dataclass
class SequenceResult:
    """Per network (P) and level (L = 1 + len(schedule)); level 0 is dense.

    sparsity (L,); train_loss, val_loss, test_loss (P, L) float64 on the whole splits (NaN if the
    split is empty / not evaluated); n_batches (P, L) batches trained; stopped (P, L) early-stopped;
    batch_losses: list of L arrays (n_l, P) float32; params/masks: stacked, after the last level.
    """

    sparsity: np.ndarray
    train_loss: np.ndarray
    val_loss: np.ndarray
    test_loss: np.ndarray
    n_batches: np.ndarray
    stopped: np.ndarray
    batch_losses: list = field(default_factory=list)
    params: MLPParams | None = None
    masks: MLPParams | None = None


def train_eval_rows(n_train: int, eval_train_rows: int | None, data_seed: int) -> np.ndarray | None:
    """Sorted row indices of the training-split evaluation subset (None: every row)."""
    if eval_train_rows is None or int(eval_train_rows) >= n_train:
        return None
    if int(eval_train_rows) < 1:
        raise ValueError(f"eval_train_rows: must be >= 1 or None, got {eval_train_rows}")
    rng = np.random.default_rng([int(data_seed), 0x7E57])
    return np.sort(rng.choice(n_train, int(eval_train_rows), replace=False))


def _eval_all(params, masks, splits: Splits, mlp: MLPConfig, tc: TrainConfig, eval_train: bool,
              train_rows: np.ndarray | None = None):
    P = params.weights[0].shape[0]
    nan = np.full(P, np.nan)
    if eval_train:
        Xt, Yt = (splits.X_train, splits.Y_train) if train_rows is None else (
            splits.X_train[train_rows], splits.Y_train[train_rows])
    tr = evaluate(params, masks, Xt, Yt, mlp, tc.eval_rows) if eval_train else nan
    va = evaluate(params, masks, splits.X_val, splits.Y_val, mlp, tc.eval_rows) if len(splits.X_val) else nan
    te = (
        evaluate(params, masks, splits.X_test, splits.Y_test, mlp, tc.eval_rows)
        if len(splits.X_test)
        else nan
    )
    return tr, va, te


def train_dense(
    params: MLPParams,
    splits: Splits,
    mlp: MLPConfig,
    tc: TrainConfig,
    *,
    progress: Callable[[int], None] | None = None,
) -> tuple[TrainState, PhaseLog]:
    """Dense phase: up to tc.max_epochs epochs (and tc.dense_batches batches), with the early stop."""
    state = init_state(params, ones_masks(params), tc)
    return train_phase(
        state, splits.X_train, splits.Y_train, mlp, tc, max_epochs=tc.max_epochs, phase=0, progress=progress,
        max_batches=tc.dense_batches,
    )


def run_sequence(
    params: MLPParams,
    splits: Splits,
    mlp: MLPConfig,
    tc: TrainConfig,
    pc: PruneConfig,
    *,
    dense_trained: bool = False,
    eval_train: bool = True,
    eval_train_rows: int | None = None,
    on_level: Callable[[int, MLPParams, MLPParams], None] | None = None,
    progress: Callable[[int], None] | None = None,
) -> SequenceResult:
    """Run the whole protocol on P stacked networks.

    params: stacked initial (or, with dense_trained, already trained dense) parameters.
    on_level(level, params, masks): called after each level with the stacked state (e.g. to write it);
        params are always the effective weights (raw * mask).
    eval_train_rows: evaluate the training split on this many fixed random rows (None: all).
    Masked mode, mask_rule "monotone": masks shrink monotonically; "rebuild": masks are recomputed
    from the raw weights at every level (pruned weights can return); manual mode: weights are zeroed
    after each epoch of a level (masks stay ones in training, so zeroed weights may regrow before the
    next zeroing); the stored mask is the last zeroing's.
    """
    P = params.weights[0].shape[0]
    L = 1 + len(pc.schedule)
    sparsity = np.array((0.0,) + pc.schedule)
    res = SequenceResult(
        sparsity,
        np.full((P, L), np.nan),
        np.full((P, L), np.nan),
        np.full((P, L), np.nan),
        np.zeros((P, L), np.int64),
        np.zeros((P, L), bool),
    )
    if dense_trained:
        state = init_state(params, ones_masks(params), tc)
        log = PhaseLog(np.zeros((0, P), np.float32), np.zeros(P, np.int64), np.zeros(P, bool))
    else:
        state, log = train_dense(params, splits, mlp, tc, progress=progress)

    train_rows = train_eval_rows(len(splits.X_train), eval_train_rows, tc.data_seed) if eval_train else None

    def record(level, st, lg):
        res.batch_losses.append(lg.losses)
        res.n_batches[:, level] = lg.n_steps
        res.stopped[:, level] = lg.stopped
        eff = apply_masks(st.params, st.masks)
        tr, va, te = _eval_all(eff, st.masks, splits, mlp, tc, eval_train, train_rows)
        res.train_loss[:, level], res.val_loss[:, level], res.test_loss[:, level] = tr, va, te
        if on_level is not None:
            on_level(level, eff, st.masks)

    def masked_prune(st: TrainState, s: float) -> TrainState:
        if pc.mask_rule == "rebuild":  # authors: from the raw |w| each time; raw weights kept
            m = magnitude_masks(st.params, None, s, prune_biases=pc.prune_biases, scope=pc.scope,
                                keep_pruned=False, count_rule=pc.count_rule,
                                min_output_inputs=pc.min_output_inputs)
            return st._replace(masks=m)
        m = magnitude_masks(st.params, st.masks, s, prune_biases=pc.prune_biases, scope=pc.scope,
                            keep_pruned=True, count_rule=pc.count_rule,
                            min_output_inputs=pc.min_output_inputs)
        return st._replace(params=apply_masks(st.params, m), masks=m)

    nb = len(splits.X_train) // tc.batch_size
    budget = pc.level_epochs * nb if pc.level_batches is None else min(pc.level_epochs * nb, pc.level_batches)
    record(0, state, log)
    prev_s = 0.0
    for level, s in enumerate(pc.schedule, start=1):
        hooks: dict[int, Callable[[TrainState], TrainState]] | None = None
        if pc.mode == "masked":
            k = int(pc.substeps)
            targets = [prev_s + (s - prev_s) * (j + 1) / k for j in range(k)]
            targets[-1] = s
            state = masked_prune(state, targets[0])
            if k > 1:
                K = tc.block
                hooks = {}
                for j in range(1, k):
                    b = max(K, (j * budget // k) // K * K)

                    def hook(st: TrainState, t: float = targets[j]) -> TrainState:
                        return masked_prune(st, t)  # a later step subsumes

                    hooks[b] = hook
            epoch_end = None
        else:

            def zero(st: TrainState, s=s) -> TrainState:
                m = magnitude_masks(
                    st.params, None, s, prune_biases=pc.prune_biases, scope=pc.scope, keep_pruned=False,
                    count_rule=pc.count_rule, min_output_inputs=pc.min_output_inputs,
                )
                return st._replace(params=apply_masks(st.params, m))

            state = zero(state)
            epoch_end = zero
        state = restart(state, tc, reset_optimizer=pc.reset_optimizer)
        state, log = train_phase(
            state,
            splits.X_train,
            splits.Y_train,
            mlp,
            tc,
            max_epochs=pc.level_epochs,
            phase=level,
            epoch_end=epoch_end,
            progress=progress,
            max_batches=pc.level_batches,
            hooks=hooks,
        )
        if pc.mode == "manual":
            m = magnitude_masks(
                state.params, None, s, prune_biases=pc.prune_biases, scope=pc.scope, keep_pruned=False,
                count_rule=pc.count_rule,
            )
            rec_state = state._replace(params=apply_masks(state.params, m), masks=m)
            record(level, rec_state, log)
            state = state._replace(params=rec_state.params)
        else:
            record(level, state, log)
        prev_s = s
    final = apply_masks(state.params, state.masks) if pc.mode == "masked" else state.params
    res.params = jax.device_get(final)
    res.masks = jax.device_get(state.masks) if pc.mode == "masked" else None
    return res
