"""Magnitude pruning with an absolute sparsity schedule.

For a target sparsity s and a group of N entries (one weight matrix when layer-wise, all weight
matrices of a network when global), exactly n entries are pruned: n = floor(s * N + 0.5)
(``count_rule="round"``, this project's default) or n = int(s * N) + 1 (``count_rule="paper"``,
the authors' code; hence the paper's Table 1 reads 11199 of 160000 and 447 of 6400 at 0.93).  The
n smallest |w| are pruned, ties broken by flat index (stable argsort); with ``keep_pruned``
already-pruned entries rank first so that a mask never regrows (``mask_rule="monotone"``), without
it the ranking is on |w| alone (``mask_rule="rebuild"``, the authors' code: see PruneConfig).
Biases, when pruned, use their own count and ranking (one bias vector per group, or all biases
pooled when global) - not the weight threshold, which was a bug in one version of the authors' code.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ._mlp import MLPParams

__all__ = ["DEFAULT_SCHEDULE", "PruneConfig", "prune_count", "magnitude_masks", "apply_masks", "mask_counts"]

DEFAULT_SCHEDULE: tuple[float, ...] = (
    0.15,
    0.25,
    0.35,
    0.45,
    0.55,
    0.65,
    0.75,
    0.85,
    0.90,
    0.91,
    0.92,
    0.93,
    0.94,
    0.95,
    0.96,
    0.97,
    0.98,
)
_MODES = ("masked", "manual")
_SCOPES = ("layer", "global")
_COUNT_RULES = ("round", "paper")
_MASK_RULES = ("monotone", "rebuild")


@dataclass(frozen=True)
class PruneConfig:
    """Sequential pruning protocol.

    schedule: absolute sparsity targets in (0, 1), strictly increasing (the paper's 0.15 ... 0.98).
    mode: "masked" (binary masks in the forward pass and on gradients/updates; pruned weights stay 0)
        or "manual" (zero the n smallest after every epoch; weights may regrow in between).
    prune_biases: prune bias vectors too, with their own ranking (Keras toolkit: never).
    scope: "layer" (each matrix to the target) or "global" (one ranking over all weight matrices).
    reset_optimizer: fresh Adam state at each level (this project's default); False keeps one Adam
        state (moments and step count) for the whole sequence, as the authors' code does.
    level_epochs: epochs of retraining per level, each with the early stop (paper: 1).
    level_batches: optional budget in batches per level (None: level_epochs whole epochs).
    count_rule: "round" (n = floor(sN + 0.5)) or "paper" (n = int(sN) + 1, the authors' code).
    mask_rule (masked mode): "monotone" (pruned weights are zeroed and stay pruned; masks only
        shrink) or "rebuild" (the authors' code: at every level the mask is recomputed from the
        magnitudes of the raw weights, which are not zeroed - the mask acts in the forward pass and
        on the gradient - so a weight pruned at one level can come back at a later one, a "ghost"
        weight; the stored/evaluated networks are always raw weights * mask).
    substeps: gradual pruning: reach each level's target in this many equal steps spread over the
        level's budget (step j at batch j * budget / substeps, rounded down to a multiple of the
        training block); 1 = prune once at the start of the level (paper).
    min_output_inputs: every network output keeps at least this many incoming weights of the last
        matrix (its largest |w| among the entries the rule may keep), on top of the count; 0 (paper)
        sets no floor.  Layer-wise pruning of the paper's 16 x 7 output matrix leaves 6 weights for
        7 outputs at 0.94, so one output is cut off and becomes a constant
        (docs/networks_and_pruning.md); a floor of 1 keeps every output connected at the cost of
        at most 7 weights more than the count.
    """

    schedule: tuple[float, ...] = DEFAULT_SCHEDULE  # the paper's absolute targets
    mode: str = "masked"  # TF Model Optimization Toolkit style
    prune_biases: bool = False  # the Keras toolkit never prunes biases
    scope: str = "layer"  # layer-wise magnitude (paper)
    reset_optimizer: bool = True
    level_epochs: int = 1  # paper: one epoch with the early stop
    level_batches: int | None = None  # optional per-level budget in batches
    count_rule: str = "round"  # authors: "paper" (int(s*N) + 1)
    mask_rule: str = "monotone"  # authors: "rebuild" (ghost weights can return)
    substeps: int = 1  # gradual pruning sub-steps per level (1: one-shot, paper)
    min_output_inputs: int = 0  # floor on each output's incoming weights (0: none, paper)

    def __post_init__(self) -> None:
        sched = tuple(float(s) for s in self.schedule)
        if not sched or any(not (0.0 < s < 1.0) for s in sched):
            raise ValueError(f"PruneConfig.schedule: needs values in (0, 1), got {self.schedule}")
        if any(b <= a for a, b in zip(sched, sched[1:], strict=False)):
            raise ValueError(f"PruneConfig.schedule: must be strictly increasing, got {sched}")
        object.__setattr__(self, "schedule", sched)
        if self.mode not in _MODES:
            raise ValueError(f"PruneConfig.mode: one of {_MODES}, got {self.mode!r}")
        if self.scope not in _SCOPES:
            raise ValueError(f"PruneConfig.scope: one of {_SCOPES}, got {self.scope!r}")
        if int(self.level_epochs) < 1:
            raise ValueError(f"PruneConfig.level_epochs: must be >= 1, got {self.level_epochs}")
        if self.level_batches is not None and int(self.level_batches) < 1:
            raise ValueError(f"PruneConfig.level_batches: must be >= 1 or None, got {self.level_batches}")
        if self.count_rule not in _COUNT_RULES:
            raise ValueError(f"PruneConfig.count_rule: one of {_COUNT_RULES}, got {self.count_rule!r}")
        if self.mask_rule not in _MASK_RULES:
            raise ValueError(f"PruneConfig.mask_rule: one of {_MASK_RULES}, got {self.mask_rule!r}")
        if int(self.substeps) < 1:
            raise ValueError(f"PruneConfig.substeps: must be >= 1, got {self.substeps}")
        if int(self.min_output_inputs) < 0:
            raise ValueError(f"PruneConfig.min_output_inputs: must be >= 0, got {self.min_output_inputs}")
        if self.mode == "manual" and (self.mask_rule != "monotone" or self.substeps != 1):
            raise ValueError("PruneConfig: mask_rule and substeps apply to mode='masked' only")


def prune_count(sparsity: float, n: int, rule: str = "round") -> int:
    """Entries to prune: floor(s * n + 0.5) (rule "round", half up) or, rule "paper", int(s * n) + 1
    (the authors' code; capped at n, and 0 at s = 0)."""
    if rule == "paper":
        return 0 if float(sparsity) <= 0 else min(int(n), int(float(sparsity) * int(n)) + 1)
    if rule != "round":
        raise ValueError(f"count rule: one of {_COUNT_RULES}, got {rule!r}")
    return int(np.floor(float(sparsity) * int(n) + 0.5))


@partial(jax.jit, static_argnames=("n",))
def _group_mask(values: jax.Array, mask: jax.Array, n: int) -> jax.Array:
    """values, mask (P, N) -> new mask (P, N) with exactly n zeros per row (previously pruned first)."""
    key = jnp.where(mask > 0, jnp.abs(values), -1.0)
    order = jnp.argsort(key, axis=1, stable=True)[:, :n]
    rows = jnp.arange(values.shape[0])[:, None]
    return jnp.ones_like(values).at[rows, order].set(0.0)


def _prune_groups(arrays, masks, sparsity: float, scope: str, keep_pruned: bool, rule: str = "round"):
    """arrays/masks: lists of (P, ...) -> new masks (float32 0/1)."""
    P = arrays[0].shape[0]
    flat = [jnp.reshape(a, (P, -1)).astype(jnp.float32) for a in arrays]
    fm = [
        jnp.reshape(m, (P, -1)).astype(jnp.float32) if keep_pruned else jnp.ones_like(f)
        for f, m in zip(flat, masks, strict=False)
    ]
    if scope == "layer":
        out = [
            _group_mask(f, m, prune_count(sparsity, f.shape[1], rule)) for f, m in zip(flat, fm, strict=False)
        ]
    else:
        cat = jnp.concatenate(flat, axis=1)
        cm = jnp.concatenate(fm, axis=1)
        nm = _group_mask(cat, cm, prune_count(sparsity, cat.shape[1], rule))
        splits = np.cumsum([f.shape[1] for f in flat])[:-1]
        out = jnp.split(nm, splits, axis=1)
    return tuple(jnp.reshape(o, a.shape) for o, a in zip(out, arrays, strict=False))


def _output_floor(w: jax.Array, new: jax.Array, old: jax.Array, k: int) -> jax.Array:
    """w, new mask, allowed mask (P, n_in, n_out) -> new mask with >= min(k, allowed) entries kept
    per output column: each column's k largest |w| among the allowed entries are added back."""
    key = jnp.where(old > 0, jnp.abs(w), -1.0)
    top = jnp.argsort(-key, axis=1, stable=True)[:, :k, :]  # (P, k, n_out) row indices
    keep = jnp.zeros_like(new)
    P, _, n_out = w.shape
    pi = jnp.arange(P)[:, None, None]
    ci = jnp.arange(n_out)[None, None, :]
    keep = keep.at[pi, top, ci].set(1.0) * (old > 0)
    return jnp.maximum(new, keep)


def magnitude_masks(
    params: MLPParams,
    masks: MLPParams | None,
    sparsity: float,
    *,
    prune_biases: bool = False,
    scope: str = "layer",
    keep_pruned: bool = True,
    count_rule: str = "round",
    min_output_inputs: int = 0,
) -> MLPParams:
    """Masks for P stacked networks at an absolute sparsity.

    params, masks: stacked, weights (P, n_in, n_out), biases (P, n_out); masks None = dense.
    keep_pruned: rank already-masked entries first so masks only shrink (masked paradigm); False ranks
        on |w| alone (manual paradigm and mask_rule "rebuild", where masks are recomputed from the
        current weights).
    count_rule: "round" or "paper" (see :func:`prune_count`).
    min_output_inputs: each column of the last weight matrix keeps at least this many entries (its
        largest |w|; with keep_pruned only among entries still unmasked), see PruneConfig.
    Returns float32 0/1 masks; bias masks are all ones unless prune_biases.
    """
    if scope not in _SCOPES:
        raise ValueError(f"scope: one of {_SCOPES}, got {scope!r}")
    if not (0.0 <= sparsity < 1.0):
        raise ValueError(f"sparsity must be in [0, 1), got {sparsity}")
    if masks is None:
        masks = jax.tree_util.tree_map(jnp.ones_like, params)
    wm = _prune_groups(list(params.weights), list(masks.weights), sparsity, scope, keep_pruned, count_rule)
    if min_output_inputs > 0:
        last = params.weights[-1]
        allowed = masks.weights[-1] if keep_pruned else jnp.ones_like(last)
        floor = _output_floor(jnp.asarray(last, jnp.float32), wm[-1], jnp.asarray(allowed, jnp.float32),
                              min(int(min_output_inputs), last.shape[1]))
        wm = (*wm[:-1], floor)
    if prune_biases:
        bm = _prune_groups(list(params.biases), list(masks.biases), sparsity, scope, keep_pruned, count_rule)
    else:
        bm = tuple(jnp.ones_like(b, dtype=jnp.float32) for b in params.biases)
    return MLPParams(wm, bm)


def apply_masks(params: MLPParams, masks: MLPParams) -> MLPParams:
    """params * masks (zeroes pruned entries exactly)."""
    return jax.tree_util.tree_map(lambda p, m: p * m.astype(p.dtype), params, masks)


def mask_counts(masks: MLPParams) -> dict[str, np.ndarray]:
    """Remaining (unmasked) entries per network and layer: {"weights": (P, L) int, "biases": (P, L) int}."""

    def cnt(ms):
        return np.stack([np.asarray(m).reshape(m.shape[0], -1).sum(axis=1) for m in ms], axis=1).astype(
            np.int64
        )

    return {"weights": cnt(masks.weights), "biases": cnt(masks.biases)}
