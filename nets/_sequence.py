"""The sequential pruning protocol: dense training to the early stop, then prune-and-retrain per level.

Level 0 is the dense network (sparsity 0); level l >= 1 is ``schedule[l-1]``.  After each level the
networks are evaluated on the whole train (optional), validation and test splits.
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


def _eval_all(params, masks, splits: Splits, mlp: MLPConfig, tc: TrainConfig, eval_train: bool):
    P = params.weights[0].shape[0]
    nan = np.full(P, np.nan)
    tr = evaluate(params, masks, splits.X_train, splits.Y_train, mlp, tc.eval_rows) if eval_train else nan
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
    """Dense phase: up to tc.max_epochs epochs, stopping each network by the early stop."""
    state = init_state(params, ones_masks(params), tc)
    return train_phase(
        state, splits.X_train, splits.Y_train, mlp, tc, max_epochs=tc.max_epochs, phase=0, progress=progress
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
    on_level: Callable[[int, MLPParams, MLPParams], None] | None = None,
    progress: Callable[[int], None] | None = None,
) -> SequenceResult:
    """Run the whole protocol on P stacked networks.

    params: stacked initial (or, with dense_trained, already trained dense) parameters.
    on_level(level, params, masks): called after each level with the stacked state (e.g. to write it).
    Masked mode: masks shrink monotonically; manual mode: weights are zeroed after each epoch of a
    level (masks stay ones in training, so zeroed weights may regrow before the next zeroing); the
    stored mask is the last zeroing's.
    """
    P = params.weights[0].shape[0]
    L = 1 + len(pc.schedule)
    sparsity = np.array((0.0,) + pc.schedule)
    res = SequenceResult(
        sparsity,
        *(np.full((P, L), np.nan) for _ in range(3)),
        np.zeros((P, L), np.int64),
        np.zeros((P, L), bool),
    )
    if dense_trained:
        state = init_state(params, ones_masks(params), tc)
        log = PhaseLog(np.zeros((0, P), np.float32), np.zeros(P, np.int64), np.zeros(P, bool))
    else:
        state, log = train_dense(params, splits, mlp, tc, progress=progress)

    def record(level, st, lg):
        res.batch_losses.append(lg.losses)
        res.n_batches[:, level] = lg.n_steps
        res.stopped[:, level] = lg.stopped
        tr, va, te = _eval_all(st.params, st.masks, splits, mlp, tc, eval_train)
        res.train_loss[:, level], res.val_loss[:, level], res.test_loss[:, level] = tr, va, te
        if on_level is not None:
            on_level(level, st.params, st.masks)

    record(0, state, log)
    for level, s in enumerate(pc.schedule, start=1):
        if pc.mode == "masked":
            masks = magnitude_masks(
                state.params, state.masks, s, prune_biases=pc.prune_biases, scope=pc.scope, keep_pruned=True
            )
            state = state._replace(params=apply_masks(state.params, masks), masks=masks)
            epoch_end = None
        else:

            def zero(st: TrainState, s=s) -> TrainState:
                m = magnitude_masks(
                    st.params, None, s, prune_biases=pc.prune_biases, scope=pc.scope, keep_pruned=False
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
        )
        if pc.mode == "manual":
            m = magnitude_masks(
                state.params, None, s, prune_biases=pc.prune_biases, scope=pc.scope, keep_pruned=False
            )
            rec_state = state._replace(params=apply_masks(state.params, m), masks=m)
            record(level, rec_state, log)
            state = state._replace(params=rec_state.params)
        else:
            record(level, state, log)
    res.params = jax.device_get(state.params)
    res.masks = jax.device_get(state.masks) if pc.mode == "masked" else None
    return res
