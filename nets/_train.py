"""Training P networks at once: one jitted function runs a block of batches with ``lax.scan``.

Every network has its own parameters, masks and Adam state; all networks see the same batches (as
in the authors' code).  The early-stop rule is the paper's, counted in batches: once more than
``min_batches`` batches have run in the current phase, every ``check_every`` batches, compare
mean(loss over the ``window`` batches before the last ``window``) / mean(loss over the last
``window``) with ``min_ratio``.  Two ways to apply it (``TrainConfig.stop_rule``):

* ``"network"`` (this project's default, NOT the authors'): each network has its own windows and
  stops on its own; a stopped network freezes (parameters and optimiser state untouched) while the
  others continue.  Results of a network do not depend on which other networks share its batch.
* ``"joint"`` (the authors' JAX code): the tracked loss is the mean over the P networks of the
  batch losses, and when the rule fires all P networks stop at the same batch (one ``break`` in
  their loop).  Results then depend on how networks are grouped into batches.

A network (``"joint"``: any network) whose recent losses are not finite stops too.  The loss tracked
is the training batch loss before each update (the paper monitors the training data; the authors'
later script watched validation batches).

``joint_grad_scale`` reproduces the authors' joint loss (the mean over networks, so each network's
gradient is scaled by 1/P before Adam; Adam is scale invariant except for its epsilon, which then
acts like eps * P).  ``lr_schedule="cosine"`` decays the learning rate within each phase from
``learning_rate`` to ``lr_final * learning_rate`` over the phase's batch budget (``max_epochs``
epochs of the training split).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpy.typing import ArrayLike

from ._mlp import MLPConfig, MLPParams, apply, mse

__all__ = ["TrainConfig", "TrainState", "PhaseLog", "init_state", "train_phase", "evaluate", "check_xy"]

_STOP_RULES = ("network", "joint")
_LR_SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, batching and early stopping.  Batches and windows are counted in batches."""

    learning_rate: float = 5e-4  # Adam, authors' JAX code
    batch_size: int = 128  # authors' JAX code
    early_stopping: bool = True
    check_every: int = 100  # early-stop check period (batches)
    min_batches: int = 1000  # checks start once more than this many batches ran in a phase
    window: int = 500  # length of each of the two compared windows
    min_ratio: float = 1.01  # stop when mean(previous window) / mean(last window) < this
    max_epochs: int = 100  # cap on epochs of the dense phase (stops earlier by the early stop)
    dense_batches: int | None = None  # optional cap on batches of the dense phase (None: epochs only)
    block: int = 100  # batches per jitted call (dispatch amortisation; any value gives the same result)
    shuffle: bool = True  # reshuffle each epoch (authors: fixed order); the same order for every network
    data_seed: int = 0  # seeds the batch order, shared by all networks
    eval_rows: int = 4096  # max rows per evaluation chunk (also capped by a ~1 GiB activation budget)
    stop_rule: str = "network"  # "network" (per network) or "joint" (authors: mean over P, all stop)
    joint_grad_scale: bool = False  # authors: gradient of mean-over-P loss, i.e. scaled by 1/P
    lr_schedule: str = "constant"  # "constant" or "cosine" (decay within each phase's budget)
    lr_final: float = 0.0  # cosine: final learning rate as a fraction of learning_rate

    def __post_init__(self) -> None:
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"TrainConfig.learning_rate: must be > 0, got {self.learning_rate}")
        for f in ("batch_size", "check_every", "window", "max_epochs", "block", "eval_rows"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"TrainConfig.{f}: must be >= 1, got {getattr(self, f)}")
        if self.dense_batches is not None and int(self.dense_batches) < 1:
            raise ValueError(f"TrainConfig.dense_batches: must be >= 1 or None, got {self.dense_batches}")
        if int(self.min_batches) < 2 * int(self.window):
            raise ValueError(
                f"TrainConfig.min_batches: must be >= 2 * window = {2 * self.window}, got {self.min_batches}"
            )
        if not (np.isfinite(self.min_ratio) and self.min_ratio > 0):
            raise ValueError(f"TrainConfig.min_ratio: must be > 0, got {self.min_ratio}")
        if self.stop_rule not in _STOP_RULES:
            raise ValueError(f"TrainConfig.stop_rule: one of {_STOP_RULES}, got {self.stop_rule!r}")
        if self.lr_schedule not in _LR_SCHEDULES:
            raise ValueError(f"TrainConfig.lr_schedule: one of {_LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not (np.isfinite(self.lr_final) and 0.0 <= self.lr_final <= 1.0):
            raise ValueError(f"TrainConfig.lr_final: must be in [0, 1], got {self.lr_final}")


class TrainState(NamedTuple):
    """params/masks: stacked MLPParams; opt_state: per-network Adam state (leading P axis);
    hist (P, 2*window) ring buffer of batch losses; count () batches run in the phase;
    stopped (P,) bool; n_steps (P,) batches each network trained in the phase."""

    params: MLPParams
    masks: MLPParams
    opt_state: optax.OptState
    hist: jax.Array
    count: jax.Array  # type: ignore[assignment]  # the field shadows tuple.count on purpose (public name)
    stopped: jax.Array
    n_steps: jax.Array


class PhaseLog(NamedTuple):
    """losses (n_batches, P) float32 batch losses, NaN once a network stopped; n_steps (P,); stopped (P,)."""

    losses: np.ndarray
    n_steps: np.ndarray
    stopped: np.ndarray


def check_xy(X: ArrayLike, Y: ArrayLike, cfg: MLPConfig, name: str = "data") -> tuple[np.ndarray, np.ndarray]:
    """Validate scaled inputs (n, sizes[0]) and outputs (n, sizes[-1]); errors name the problem."""
    X = np.asarray(X)
    Y = np.asarray(Y)
    if X.ndim != 2 or X.shape[1] != cfg.sizes[0]:
        raise ValueError(f"{name}: inputs must have shape (n, {cfg.sizes[0]}), got {X.shape}")
    if Y.ndim != 2 or Y.shape[1] != cfg.sizes[-1]:
        raise ValueError(f"{name}: outputs must have shape (n, {cfg.sizes[-1]}), got {Y.shape}")
    if len(X) != len(Y):
        raise ValueError(f"{name}: inputs and outputs differ in rows: {len(X)} vs {len(Y)}")
    if len(X) == 0:
        raise ValueError(f"{name}: no rows")
    for arr, what in ((X, "inputs"), (Y, "outputs")):
        bad = ~np.isfinite(arr)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(
                f"{name}: non-finite {what} in {int(bad.any(axis=1).sum())} row(s), "
                f"first at row {r}, column {c}"
            )
    return X.astype(np.float32, copy=False), Y.astype(np.float32, copy=False)


def _optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    # cosine: unit-rate Adam (same state structure), the step then scaled by the phase's lr(t)
    return optax.adam(cfg.learning_rate if cfg.lr_schedule == "constant" else 1.0)


def lr_factor(cfg: TrainConfig, t, total):
    """Learning-rate multiplier at batch t (0-based) of a phase of ``total`` batches."""
    if cfg.lr_schedule == "constant":
        return 1.0
    frac = jnp.clip(t.astype(jnp.float32) / jnp.maximum(total, 1).astype(jnp.float32), 0.0, 1.0)
    return cfg.lr_final + (1.0 - cfg.lr_final) * 0.5 * (1.0 + jnp.cos(jnp.pi * frac))


def init_state(params: MLPParams, masks: MLPParams, cfg: TrainConfig, opt_state=None) -> TrainState:
    """Fresh phase state for stacked params/masks; a new Adam state unless opt_state is given."""
    P = params.weights[0].shape[0]
    if opt_state is None:
        opt_state = jax.vmap(_optimizer(cfg).init)(params)
    masks = jax.tree_util.tree_map(lambda m: jnp.asarray(m, jnp.float32), masks)
    return TrainState(
        params,
        masks,
        opt_state,
        jnp.zeros((P, 2 * cfg.window), jnp.float32),
        jnp.zeros((), jnp.int32),
        jnp.zeros((P,), bool),
        jnp.zeros((P,), jnp.int32),
    )


def _where_p(active, new, old):
    """Select per network: active (P,) broadcast over each leaf's trailing axes."""

    def sel(n, o):
        a = jnp.reshape(active, active.shape + (1,) * (n.ndim - 1))
        return jnp.where(a, n, o)

    return jax.tree_util.tree_map(sel, new, old)


@functools.lru_cache(maxsize=32)
def _block_fn(mlp: MLPConfig, cfg: TrainConfig) -> Callable:
    tx = _optimizer(cfg)
    W = cfg.window

    def step(state: TrainState, inp, X, Y, total):
        idx, valid = inp
        xb, yb = X[idx], Y[idx]

        def loss_one(p, m):
            return mse(apply(p, xb, mlp.activation, m), yb)

        losses, grads = jax.vmap(jax.value_and_grad(loss_one))(state.params, state.masks)
        P = losses.shape[0]
        if cfg.joint_grad_scale:  # d(mean over P of the losses)/d(params of one network)
            grads = jax.tree_util.tree_map(lambda g: g / P, grads)
        grads = jax.tree_util.tree_map(lambda g, m: g * m, grads, state.masks)
        updates, opt_new = jax.vmap(tx.update)(grads, state.opt_state, state.params)
        if cfg.lr_schedule != "constant":
            f = cfg.learning_rate * lr_factor(cfg, state.count, total)
            updates = jax.tree_util.tree_map(lambda u: u * f, updates)
        updates = jax.tree_util.tree_map(lambda u, m: u * m, updates, state.masks)
        params_new = optax.apply_updates(state.params, updates)
        active = jnp.logical_and(~state.stopped, valid)
        params = _where_p(active, params_new, state.params)
        opt_state = _where_p(active, opt_new, state.opt_state)
        count = state.count + valid.astype(jnp.int32)
        pos = (count - 1) % (2 * W)
        hist = state.hist.at[:, pos].set(jnp.where(active, losses, state.hist[:, pos]))
        stopped = state.stopped
        if cfg.early_stopping:
            age = (count - 1 - jnp.arange(2 * W)) % (2 * W)
            last = jnp.mean(jnp.where(age < W, hist, 0.0), axis=1) * 2.0
            prev = jnp.mean(jnp.where(age >= W, hist, 0.0), axis=1) * 2.0
            check = valid & (count > cfg.min_batches) & (count % cfg.check_every == 0)
            if cfg.stop_rule == "joint":  # windows of the mean-over-networks loss; all stop at once
                last, prev = jnp.mean(last), jnp.mean(prev)
                stop_now = (prev / last < cfg.min_ratio) | ~jnp.isfinite(last) | ~jnp.isfinite(prev)
                stopped = stopped | (check & stop_now)
            else:
                stop_now = (prev / last < cfg.min_ratio) | ~jnp.isfinite(last) | ~jnp.isfinite(prev)
                stopped = stopped | (check & stop_now & active)
        n_steps = state.n_steps + active.astype(jnp.int32)
        rec = jnp.where(active, losses, jnp.nan)
        return TrainState(params, state.masks, opt_state, hist, count, stopped, n_steps), rec

    @jax.jit
    def block(state: TrainState, X, Y, idx, valid, total):
        return jax.lax.scan(lambda s, i: step(s, i, X, Y, total), state, (idx, valid))

    return block


def train_phase(
    state: TrainState,
    X: np.ndarray | jax.Array,
    Y: np.ndarray | jax.Array,
    mlp: MLPConfig,
    cfg: TrainConfig,
    *,
    max_epochs: int,
    phase: int = 0,
    epoch_end: Callable[[TrainState], TrainState] | None = None,
    progress: Callable[[int], None] | None = None,
    max_batches: int | None = None,
    hooks: dict[int, Callable[[TrainState], TrainState]] | None = None,
) -> tuple[TrainState, PhaseLog]:
    """Train until every network stopped early, max_epochs epochs or max_batches batches ran.

    X (n, d_in), Y (n, d_out): scaled training rows (device or host arrays, float32).
    phase: mixes into the batch-order seed (rng(data_seed, phase, epoch)), so each phase of the
        protocol has its own but network-independent order.
    epoch_end: applied to the state after every epoch (manual pruning zeroes weights here).
    progress: called with the number of batches of each finished block.
    max_batches: budget in batches (None: max_epochs whole epochs); the lr schedule spans
        min(max_epochs * batches_per_epoch, max_batches) batches.
    hooks: {batch b: f(state) -> state}, each applied once before the first block that starts at
        or after b batches of the phase (gradual pruning sub-steps); b is best a multiple of
        cfg.block (otherwise the boundary depends on the block size).
    The early-stopping counters restart at each phase (pass a state from :func:`init_state` or
    :func:`restart`).
    """
    n = int(X.shape[0])
    B = cfg.batch_size
    nb = n // B
    if nb < 1:
        raise ValueError(f"training split has {n} rows, fewer than one batch of {B}")
    block = _block_fn(mlp, cfg)
    K = cfg.block
    budget = int(max_epochs) * nb if max_batches is None else min(int(max_epochs) * nb, int(max_batches))
    total = jnp.asarray(budget, jnp.int32)  # the phase's batch budget (lr schedule)
    pending = sorted((hooks or {}).items())
    X = jnp.asarray(X, jnp.float32)
    Y = jnp.asarray(Y, jnp.float32)
    out = []
    done = False
    ran = 0
    for epoch in range(int(max_epochs)):
        if cfg.shuffle:
            perm = np.random.default_rng([cfg.data_seed, phase, epoch]).permutation(n)
        else:
            perm = np.arange(n)
        idx = perm[: nb * B].reshape(nb, B).astype(np.int32)
        for start in range(0, nb, K):
            while pending and pending[0][0] <= ran:
                state = pending.pop(0)[1](state)
            blk = idx[start : start + min(K, budget - ran)]
            k = len(blk)
            if k < K:
                blk = np.concatenate([blk, np.zeros((K - k, B), np.int32)])
            valid = np.arange(K) < k
            state, rec = block(state, X, Y, jnp.asarray(blk), jnp.asarray(valid), total)
            out.append(np.asarray(rec)[:k])
            ran += k
            if progress is not None:
                progress(k)
            if cfg.early_stopping and bool(jnp.all(state.stopped)):
                done = True
                break
            if ran >= budget:
                done = True
                break
        if epoch_end is not None:
            state = epoch_end(state)
        if done:
            break
    for _, f in pending:  # budget or early stop ended the phase first: apply what is left
        state = f(state)
    losses = np.concatenate(out, axis=0) if out else np.zeros((0, state.stopped.shape[0]), np.float32)
    return state, PhaseLog(losses, np.asarray(state.n_steps), np.asarray(state.stopped))


def restart(state: TrainState, cfg: TrainConfig, *, reset_optimizer: bool) -> TrainState:
    """State for a new phase: early-stopping counters cleared; Adam state fresh or kept."""
    return init_state(state.params, state.masks, cfg, None if reset_optimizer else state.opt_state)


@functools.lru_cache(maxsize=32)
def _eval_fn(activation: str) -> Callable:
    @jax.jit
    def f(params, masks, x, y, w):
        pred = jax.vmap(lambda p, m: apply(p, x, activation, m))(params, masks)  # (P, c, d)
        return jnp.sum(jnp.sum((pred - y) ** 2, axis=2) * w, axis=1)  # (P,)

    return f


def evaluate(
    params: MLPParams, masks: MLPParams | None, X: ArrayLike, Y: ArrayLike, mlp: MLPConfig,
    max_rows: int = 4096
) -> np.ndarray:
    """Loss (P,) float64 of each network on the whole split X (n, d_in), Y (n, d_out), in chunks.

    Every row counts once (the authors' script averaged one repeated 1024-row slice).
    """
    X = np.asarray(X, np.float32)
    Y = np.asarray(Y, np.float32)
    n = len(X)
    if n == 0:
        raise ValueError("evaluate: empty split")
    P = params.weights[0].shape[0]
    if masks is None:
        masks = jax.tree_util.tree_map(jnp.ones_like, params)
    width = max(mlp.sizes)
    c = int(max(64, min(max_rows, (1 << 28) // max(1, P * width))))
    c = min(c, max(64, 1 << int(np.ceil(np.log2(n)))))
    f = _eval_fn(mlp.activation)
    total = np.zeros(P, np.float64)
    for s in range(0, n, c):
        xb, yb = X[s : s + c], Y[s : s + c]
        k = len(xb)
        w = np.ones(c, np.float32)
        if k < c:
            xb = np.concatenate([xb, np.zeros((c - k, X.shape[1]), np.float32)])
            yb = np.concatenate([yb, np.zeros((c - k, Y.shape[1]), np.float32)])
            w[k:] = 0.0
        total += np.asarray(f(params, masks, xb, yb, w), np.float64)
    return total / (n * Y.shape[1])
