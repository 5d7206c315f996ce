"""The same network in PyTorch, pruned with ``torch.nn.utils.prune`` (custom masks, absolute schedule).

Needs the optional dependency ``torch`` (``pip install moth-ocp[torch]``).  A torch ``nn.Linear``
holds weight (n_out, n_in); JAX weights are (n_in, n_out); conversions transpose.  Pruned layers
carry ``weight_orig`` and the buffer ``weight_mask`` (and the same for bias when biases are pruned),
as ``torch.nn.utils.prune`` does.  Export/import use the networks file of ``nets._io`` (npz or HDF5,
P = 1), never pickle.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import cast

import numpy as np
import torch
import torch.nn.utils.prune as tprune
from numpy.typing import ArrayLike
from torch import nn

from ._io import load_networks, mlp_from_meta, save_networks
from ._mlp import MLPConfig, MLPParams
from ._prune import prune_count
from ._train import TrainConfig, check_xy

__all__ = [
    "TorchMLP",
    "from_jax",
    "to_jax",
    "set_masks",
    "magnitude_prune",
    "masks_of",
    "train_torch",
    "prune_sequence_torch",
    "export_network",
    "load_network",
]

_ACTS = {"tanh": torch.tanh, "arctan": torch.atan}


class TorchMLP(nn.Module):
    """Fully connected net: x (n, sizes[0]) -> (n, sizes[-1]); hidden activation tanh or arctan."""

    def __init__(self, cfg: MLPConfig | None = None, dtype: torch.dtype = torch.float32,
                 seed: int | None = None):
        super().__init__()
        cfg = MLPConfig() if cfg is None else cfg
        self.cfg = cfg
        # A ModuleList (so torch registers the layers), typed as what it holds.
        self.layers = cast(Sequence[nn.Linear],
                           nn.ModuleList(nn.Linear(a, b, dtype=dtype) for a, b in cfg.weight_shapes()))
        if seed is not None:
            g = torch.Generator().manual_seed(int(seed))
            with torch.no_grad():
                for lin, (a, b) in zip(self.layers, cfg.weight_shapes(), strict=True):
                    std = {"normal": cfg.init_scale, "lecun": 1 / np.sqrt(a), "glorot": np.sqrt(2 / (a + b))}[
                        cfg.init
                    ]
                    lin.weight.copy_(torch.randn(b, a, generator=g, dtype=dtype) * std)
                    lin.bias.fill_(cfg.bias_init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        act = _ACTS[self.cfg.activation]
        for i, lin in enumerate(self.layers):
            x = lin(x)
            if i < len(self.layers) - 1:
                x = act(x)
        return x


def _orig(lin: nn.Linear, name: str) -> torch.Tensor:
    return getattr(lin, name + "_orig") if hasattr(lin, name + "_orig") else getattr(lin, name)


def masks_of(model: TorchMLP) -> MLPParams:
    """Current masks in JAX orientation: weights (n_in, n_out), biases (n_out,) float32 0/1."""
    ws, bs = [], []
    for lin in model.layers:
        wm = getattr(lin, "weight_mask", torch.ones_like(lin.weight))
        bm = getattr(lin, "bias_mask", torch.ones_like(lin.bias))
        ws.append(wm.detach().cpu().numpy().T.astype(np.float32))
        bs.append(bm.detach().cpu().numpy().astype(np.float32))
    return MLPParams(tuple(ws), tuple(bs))


def set_masks(model: TorchMLP, masks: MLPParams) -> TorchMLP:
    """Apply masks (JAX orientation, 0/1) with prune.custom_from_mask; combines with earlier masks."""
    for lin, wm, bm in zip(model.layers, masks.weights, masks.biases, strict=True):
        wm = torch.as_tensor(np.asarray(wm).T > 0)
        tprune.custom_from_mask(lin, "weight", wm)
        bm = torch.as_tensor(np.asarray(bm) > 0)
        if not bool(bm.all()) or hasattr(lin, "bias_mask"):
            tprune.custom_from_mask(lin, "bias", bm)
    return model


def from_jax(
    params: MLPParams, masks: MLPParams | None, cfg: MLPConfig, index: int | None = 0,
    dtype: torch.dtype = torch.float32,
) -> TorchMLP:
    """A TorchMLP from JAX parameters: stacked (P, ...) with index, or one network (index None)."""

    def pick(a):
        a = np.asarray(a)
        return a if index is None else a[index]

    model = TorchMLP(cfg, dtype=dtype)
    with torch.no_grad():
        for lin, w, b in zip(model.layers, params.weights, params.biases, strict=True):
            lin.weight.copy_(torch.as_tensor(pick(w).T.copy(), dtype=dtype))
            lin.bias.copy_(torch.as_tensor(pick(b).copy(), dtype=dtype))
    if masks is not None:
        set_masks(
            model, MLPParams(tuple(pick(m) for m in masks.weights), tuple(pick(m) for m in masks.biases))
        )
    return model


def to_jax(model: TorchMLP) -> tuple[MLPParams, MLPParams]:
    """Effective (masked) parameters and masks of one network, JAX orientation, stacked with P = 1."""
    ws, bs = [], []
    for lin in model.layers:
        ws.append(lin.weight.detach().cpu().numpy().T[None].astype(np.float32))
        bs.append(lin.bias.detach().cpu().numpy()[None].astype(np.float32))
    m = masks_of(model)
    return MLPParams(tuple(ws), tuple(bs)), MLPParams(
        tuple(x[None] for x in m.weights), tuple(x[None] for x in m.biases)
    )


def _abs_mask(values: torch.Tensor, mask: torch.Tensor, sparsity: float) -> torch.Tensor:
    """Exactly n = floor(s*N + 0.5) zeros: smallest |value|, pruned first, ties by flat index (stable)."""
    v = values.detach().reshape(-1).abs().to(torch.float64)
    key = torch.where(mask.reshape(-1) > 0, v, torch.full_like(v, -1.0))
    n = prune_count(sparsity, v.numel())
    order = torch.sort(key, stable=True).indices[:n]
    new = torch.ones_like(v, dtype=torch.bool)
    new[order] = False
    return new.reshape(values.shape)


def magnitude_prune(model: TorchMLP, sparsity: float, *, prune_biases: bool = False) -> TorchMLP:
    """Layer-wise magnitude pruning to an absolute sparsity (masks only shrink), via custom_from_mask."""
    for lin in model.layers:
        wm = getattr(lin, "weight_mask", torch.ones_like(lin.weight))
        tprune.custom_from_mask(lin, "weight", _abs_mask(_orig(lin, "weight") * wm, wm, sparsity))
        if prune_biases:
            bm = getattr(lin, "bias_mask", torch.ones_like(lin.bias))
            tprune.custom_from_mask(lin, "bias", _abs_mask(_orig(lin, "bias") * bm, bm, sparsity))
    return model


def train_torch(
    model: TorchMLP, X: ArrayLike, Y: ArrayLike, cfg: TrainConfig | None = None, *,
    max_epochs: int | None = None, phase: int = 0
) -> np.ndarray:
    """Train one network with Adam and the paper's batch-level early stop; returns batch losses (n,).

    Batch order is the JAX trainer's (rng(data_seed, phase, epoch)), so both see the same batches.
    """
    cfg = TrainConfig() if cfg is None else cfg
    X, Y = check_xy(X, Y, model.cfg, "training data")
    dt = model.layers[0].weight.dtype
    Xt, Yt = torch.as_tensor(X, dtype=dt), torch.as_tensor(Y, dtype=dt)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    n, B = len(X), cfg.batch_size
    nb = n // B
    if nb < 1:
        raise ValueError(f"training data has {n} rows, fewer than one batch of {B}")
    losses: list[float] = []
    W = cfg.window
    for epoch in range(cfg.max_epochs if max_epochs is None else int(max_epochs)):
        rng = np.random.default_rng([cfg.data_seed, phase, epoch])
        perm = rng.permutation(n) if cfg.shuffle else np.arange(n)
        for i in range(nb):
            idx = torch.as_tensor(perm[i * B : (i + 1) * B])
            opt.zero_grad()
            loss = torch.mean((model(Xt[idx]) - Yt[idx]) ** 2)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            c = len(losses)
            if cfg.early_stopping and c > cfg.min_batches and c % cfg.check_every == 0:
                last = np.mean(losses[-W:])
                prev = np.mean(losses[-2 * W : -W])
                if not (np.isfinite(last) and np.isfinite(prev)) or prev / last < cfg.min_ratio:
                    return np.asarray(losses)
    return np.asarray(losses)


def prune_sequence_torch(
    model: TorchMLP, X: ArrayLike, Y: ArrayLike, cfg: TrainConfig, schedule, *, prune_biases: bool = False,
    level_epochs: int = 1
) -> list[np.ndarray]:
    """Masked sequential pruning of an already trained dense model; batch losses per level."""
    out = []
    for level, s in enumerate(schedule, start=1):
        magnitude_prune(model, s, prune_biases=prune_biases)
        out.append(train_torch(model, X, Y, cfg, max_epochs=level_epochs, phase=level))
    return out


def export_network(model: TorchMLP, path: str | os.PathLike[str], meta: dict | None = None) -> Path:
    """Write the pruned network (effective weights + masks) as a networks file (.npz or .h5, P = 1)."""
    import dataclasses

    params, masks = to_jax(model)
    return save_networks(
        path, params, masks, dict(meta or {}, mlp=dataclasses.asdict(model.cfg), backend="torch")
    )


def load_network(path: str | os.PathLike[str], index: int = 0,
                 dtype: torch.dtype = torch.float32) -> TorchMLP:
    """A TorchMLP (with its masks) from a networks file written by JAX or by :func:`export_network`."""
    params, masks, meta = load_networks(path)
    return from_jax(params, masks, mlp_from_meta(meta), index=index, dtype=dtype)
