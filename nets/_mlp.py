"""The fully connected network of Zahn et al. 2022 in JAX, for one network or P stacked networks.

Parameters are an :class:`MLPParams` of per-layer weight matrices ``W_i`` (n_in, n_out) and bias
vectors ``b_i`` (n_out,); P networks are the same structure with a leading axis: (P, n_in, n_out)
and (P, n_out).  Masks have the same structure and shapes (float 0/1 in the forward pass, bool on
disk).  All inputs and outputs are in scaled units ([-0.5, 0.5] on the training range).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "MLPConfig",
    "MLPParams",
    "init_params",
    "init_stacked",
    "ones_masks",
    "apply",
    "apply_stacked",
    "mse",
    "network_keys",
]

_ACTIVATIONS = {"tanh": jnp.tanh, "arctan": jnp.arctan}
_INITS = ("normal", "lecun", "glorot")


class MLPParams(NamedTuple):
    """weights: tuple of (n_in, n_out) [or (P, n_in, n_out)]; biases: tuple of (n_out,) [or (P, n_out)]."""

    weights: tuple
    biases: tuple


@dataclass(frozen=True)
class MLPConfig:
    """Architecture and initialisation.

    sizes: layer widths, input first and output last; the paper's 10-400-400-400-16-7.
    activation: "tanh" (authors' JAX code) or "arctan" (the paper's text); the output is linear.
    init: "normal" = N(0, 1) * init_scale (authors' JAX code, init_scale 1/5), "lecun" = N(0, 1/n_in),
        "glorot" = N(0, 2/(n_in + n_out)).  Biases start at bias_init (authors: 0).
    """

    sizes: tuple[int, ...] = (10, 400, 400, 400, 16, 7)  # paper / authors' code
    activation: str = "tanh"  # authors' JAX code; the paper says arctan
    init: str = "normal"  # authors' JAX code: N(0,1)/5
    init_scale: float = 0.2  # std of the "normal" init (authors: 1/5)
    bias_init: float = 0.0  # authors: zero biases

    def __post_init__(self) -> None:
        sizes = tuple(int(s) for s in self.sizes)
        if len(sizes) < 2 or any(s < 1 for s in sizes):
            raise ValueError(f"MLPConfig.sizes: need >= 2 positive widths, got {self.sizes}")
        object.__setattr__(self, "sizes", sizes)
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"MLPConfig.activation: one of {sorted(_ACTIVATIONS)}, got {self.activation!r}")
        if self.init not in _INITS:
            raise ValueError(f"MLPConfig.init: one of {_INITS}, got {self.init!r}")
        if not (np.isfinite(self.init_scale) and self.init_scale > 0):
            raise ValueError(f"MLPConfig.init_scale: must be finite and > 0, got {self.init_scale}")
        if not np.isfinite(self.bias_init):
            raise ValueError(f"MLPConfig.bias_init: must be finite, got {self.bias_init}")

    @property
    def n_layers(self) -> int:
        return len(self.sizes) - 1

    def weight_shapes(self) -> list[tuple[int, int]]:
        return [(self.sizes[i], self.sizes[i + 1]) for i in range(self.n_layers)]


def network_keys(seed: int, ids: ArrayLike) -> jax.Array:
    """(P,) PRNG keys for network ids: fold_in(PRNGKey(seed), id); independent of how networks are batched."""
    base = jax.random.PRNGKey(int(seed))
    ids = jnp.asarray(np.asarray(ids, dtype=np.uint32))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(ids)


def init_params(key: jax.Array, cfg: MLPConfig, dtype: jnp.dtype = jnp.float32) -> MLPParams:
    """One network's parameters from one PRNG key."""
    keys = jax.random.split(key, cfg.n_layers)
    ws, bs = [], []
    for k, (n_in, n_out) in zip(keys, cfg.weight_shapes(), strict=False):
        if cfg.init == "normal":
            std = cfg.init_scale
        elif cfg.init == "lecun":
            std = 1.0 / np.sqrt(n_in)
        else:
            std = np.sqrt(2.0 / (n_in + n_out))
        ws.append((jax.random.normal(k, (n_in, n_out), jnp.float32) * std).astype(dtype))
        bs.append(jnp.full((n_out,), cfg.bias_init, dtype))
    return MLPParams(tuple(ws), tuple(bs))


def init_stacked(keys: jax.Array, cfg: MLPConfig, dtype: jnp.dtype = jnp.float32) -> MLPParams:
    """P networks from P keys (P,): weights (P, n_in, n_out), biases (P, n_out)."""
    return jax.vmap(lambda k: init_params(k, cfg, dtype))(keys)


def ones_masks(params: MLPParams) -> MLPParams:
    """All-ones (dense) masks of the same structure and shapes as params."""
    return jax.tree_util.tree_map(jnp.ones_like, params)


def apply(
    params: MLPParams, x: jax.Array, activation: str = "tanh", masks: MLPParams | None = None
) -> jax.Array:
    """One network: x (n, sizes[0]) -> (n, sizes[-1]).  With masks, uses W*M and b*m."""
    act = _ACTIVATIONS[activation]
    ws: Sequence[jax.Array]
    bs: Sequence[jax.Array]
    ws, bs = params
    if masks is not None:
        ws = [w * m for w, m in zip(ws, masks.weights, strict=False)]
        bs = [b * m for b, m in zip(bs, masks.biases, strict=False)]
    h = x
    for i, (w, b) in enumerate(zip(ws, bs, strict=False)):
        h = h @ w + b
        if i < len(ws) - 1:
            h = act(h)
    return h


def apply_stacked(
    params: MLPParams, x: jax.Array, activation: str = "tanh", masks: MLPParams | None = None
) -> jax.Array:
    """P networks on shared inputs: x (n, d_in) -> (P, n, d_out)."""
    if masks is None:
        return jax.vmap(lambda p: apply(p, x, activation))(params)
    return jax.vmap(lambda p, m: apply(p, x, activation, m))(params, masks)


def mse(pred: jax.Array, y: jax.Array) -> jax.Array:
    """The paper's loss: mean over outputs of the MSE (scaled units); reduces the last 2 axes."""
    return jnp.mean((pred - y) ** 2, axis=(-2, -1))
