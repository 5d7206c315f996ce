"""Training P networks at once: one jitted function runs a block of batches with ``lax.scan``.

Every network has its own parameters, masks, Adam state and early-stopping state; all networks see
the same batches (as in the authors' code).  Early stopping follows the paper, per network and per
batch: once more than ``min_batches`` batches have run in the current phase, every ``check_every``
batches, a network stops when mean(loss over the ``window`` batches before the last ``window``) /
mean(loss over the last ``window``) < ``min_ratio``; a stopped network freezes (parameters and
optimiser state untouched) while the others continue.  A network whose recent losses are not finite
stops too.  The loss tracked is the training batch loss before each update (the paper monitors the
training data; the authors' later script watched validation batches).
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

from ._mlp import MLPConfig, MLPParams, apply, mse

__all__ = ["TrainConfig", "TrainState", "PhaseLog", "init_state", "train_phase", "evaluate", "check_xy"]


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
    block: int = 100  # batches per jitted call (dispatch amortisation; any value gives the same result)
    shuffle: bool = True  # reshuffle each epoch (authors: fixed order); the same order for every network
    data_seed: int = 0  # seeds the batch order, shared by all networks
    eval_rows: int = 4096  # max rows per evaluation chunk (also capped by a ~1 GiB activation budget)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"TrainConfig.learning_rate: must be > 0, got {self.learning_rate}")
        for f in ("batch_size", "check_every", "window", "max_epochs", "block", "eval_rows"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"TrainConfig.{f}: must be >= 1, got {getattr(self, f)}")
        if int(self.min_batches) < 2 * int(self.window):
            raise ValueError(
                f"TrainConfig.min_batches: must be >= 2 * window = {2 * self.window}, got {self.min_batches}"
            )
        if not (np.isfinite(self.min_ratio) and self.min_ratio > 0):
            raise ValueError(f"TrainConfig.min_ratio: must be > 0, got {self.min_ratio}")


class TrainState(NamedTuple):
    """params/masks: stacked MLPParams; opt_state: per-network Adam state (leading P axis);
    hist (P, 2*window) ring buffer of batch losses; count () batches run in the phase;
    stopped (P,) bool; n_steps (P,) batches each network trained in the phase."""

    params: MLPParams
    masks: MLPParams
    opt_state: optax.OptState
    hist: jax.Array
    count: jax.Array
    stopped: jax.Array
    n_steps: jax.Array


class PhaseLog(NamedTuple):
    """losses (n_batches, P) float32 batch losses, NaN once a network stopped; n_steps (P,); stopped (P,)."""

    losses: np.ndarray
    n_steps: np.ndarray
    stopped: np.ndarray


def check_xy(X, Y, cfg: MLPConfig, name: str = "data") -> tuple[np.ndarray, np.ndarray]:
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
    return optax.adam(cfg.learning_rate)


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

    def step(state: TrainState, inp, X, Y):
        idx, valid = inp
        xb, yb = X[idx], Y[idx]

        def loss_one(p, m):
            return mse(apply(p, xb, mlp.activation, m), yb)

        losses, grads = jax.vmap(jax.value_and_grad(loss_one))(state.params, state.masks)
        grads = jax.tree_util.tree_map(lambda g, m: g * m, grads, state.masks)
        updates, opt_new = jax.vmap(tx.update)(grads, state.opt_state, state.params)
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
            stop_now = (prev / last < cfg.min_ratio) | ~jnp.isfinite(last) | ~jnp.isfinite(prev)
            stopped = stopped | (check & stop_now & active)
        n_steps = state.n_steps + active.astype(jnp.int32)
        rec = jnp.where(active, losses, jnp.nan)
        return TrainState(params, state.masks, opt_state, hist, count, stopped, n_steps), rec

    @jax.jit
    def block(state: TrainState, X, Y, idx, valid):
        return jax.lax.scan(lambda s, i: step(s, i, X, Y), state, (idx, valid))

    return block


def train_phase(
    state: TrainState,
    X,
    Y,
    mlp: MLPConfig,
    cfg: TrainConfig,
    *,
    max_epochs: int,
    phase: int = 0,
    epoch_end: Callable[[TrainState], TrainState] | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[TrainState, PhaseLog]:
    """Train until every network stopped early or max_epochs epochs ran.

    X (n, d_in), Y (n, d_out): scaled training rows (device or host arrays, float32).
    phase: mixes into the batch-order seed (rng(data_seed, phase, epoch)), so each phase of the
        protocol has its own but network-independent order.
    epoch_end: applied to the state after every epoch (manual pruning zeroes weights here).
    progress: called with the number of batches of each finished block.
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
    X = jnp.asarray(X, jnp.float32)
    Y = jnp.asarray(Y, jnp.float32)
    out = []
    done = False
    for epoch in range(int(max_epochs)):
        if cfg.shuffle:
            perm = np.random.default_rng([cfg.data_seed, phase, epoch]).permutation(n)
        else:
            perm = np.arange(n)
        idx = perm[: nb * B].reshape(nb, B).astype(np.int32)
        for start in range(0, nb, K):
            blk = idx[start : start + K]
            k = len(blk)
            if k < K:
                blk = np.concatenate([blk, np.zeros((K - k, B), np.int32)])
            valid = np.arange(K) < k
            state, rec = block(state, X, Y, jnp.asarray(blk), jnp.asarray(valid))
            out.append(np.asarray(rec)[:k])
            if progress is not None:
                progress(k)
            if cfg.early_stopping and bool(jnp.all(state.stopped)):
                done = True
                break
        if epoch_end is not None:
            state = epoch_end(state)
        if done:
            break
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
    params: MLPParams, masks: MLPParams | None, X, Y, mlp: MLPConfig, max_rows: int = 4096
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
