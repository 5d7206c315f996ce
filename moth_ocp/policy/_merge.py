"""Several policy networks as one: the exact average of K networks of the same inputs, scalers and
activation is a single wider network, block-diagonal in its hidden layers.

Why: independently trained and pruned policies lose the moth on *different* flights (measured on
200 validation flower tasks: networks of one training round lost 2 to 5 nominal flights each, the
lost seeds barely overlapping), so their imitation errors are largely independent, and their
average flies where each alone sometimes tips over (the merge of four lost none of the 200:
benchmarks/results/policy_validation_merged_l90.json).

Construction, for networks k = 1..K with layers (W_l^k, b_l^k), l = 0..L-1:

* first layer: the members' first layers side by side, ``W_0 = [W_0^1 ... W_0^K]`` (n_in, sum h),
  ``b_0 = [b_0^1 ... b_0^K]``: every member sees the same scaled input;
* hidden layers: ``W_l = blockdiag(W_l^1, ..., W_l^K)``, ``b_l`` stacked: member k's neurons only
  feed member k's;
* last layer: the members' last layers stacked and divided by K, ``W_{L-1} = [W^1; ...; W^K] / K``,
  ``b_{L-1} = mean_k b^k``: the mean of the members' outputs.

The average is taken in the network's output space, before the min-max label scaler's inverse
(affine, so the same as after it) and before the asinh label decompression of policies trained with
``label_scaling="asinh"`` (``w = o_center + o_scale sinh(output)``): the merged policy's control is
that decompression of the members' mean output - a single network, unlike the mean of the members'
decompressed controls (equal where the members agree).

Sparsity: the zeros off the diagonal blocks count as pruned weights, so a merge of K networks at
sparsity s has the K members' nonzeros among K^2 times their hidden-layer weights: sparsity above
s.  The merged network runs through the same sparse inference path as any policy (compaction and
the single-query kernel see only its nonzeros).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._controller import Policy

__all__ = ["merge_policies"]


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b, strict=True))


def merge_policies(policies: Sequence[Policy], meta: dict | None = None) -> Policy:
    """The average of ``policies`` (K >= 1 :class:`Policy` of the same horizon, input features,
    previous-control input, activation, depth, input/label scalers and compressions) as one
    :class:`Policy`: hidden widths sum over the members, hidden layers block-diagonal (module
    docstring).  ``meta``: the merged file's meta (default: the first member's, with
    ``merged_members`` = K and each member's sizes and nonzero count).

    Raises ValueError naming the first property in which a member differs from the first.
    """
    pols = list(policies)
    if not pols:
        raise ValueError("merge_policies: no policies given")
    p0 = pols[0]
    L = len(p0.weights)
    for k, p in enumerate(pols[1:], start=1):
        checks = (("horizon", p.horizon == p0.horizon),
                  ("input features", p.features == p0.features),
                  ("previous-control input", p.prev_control_input == p0.prev_control_input),
                  ("activation", p.activation == p0.activation),
                  ("depth", len(p.weights) == L),
                  ("input width", np.shape(p.weights[0])[0] == np.shape(p0.weights[0])[0]),
                  ("output width", np.shape(p.weights[-1])[1] == np.shape(p0.weights[-1])[1]),
                  ("input scaler", _same((p.x_scaler.lo, p.x_scaler.hi), (p0.x_scaler.lo, p0.x_scaler.hi))),
                  ("label scaler", _same((p.y_scaler.lo, p.y_scaler.hi), (p0.y_scaler.lo, p0.y_scaler.hi))),
                  ("input compression", _same(p.compress, p0.compress)),
                  ("label compression", _same(p.out_compress, p0.out_compress)))
        for what, ok in checks:
            if not ok:
                raise ValueError(f"merge_policies: policy {k} differs from policy 0 in its {what}; only "
                                 "networks trained on the same data with the same settings can be merged")
    K = len(pols)
    Ws = [[np.asarray(p.weights[li], np.float64) for p in pols] for li in range(L)]
    bs = [[np.asarray(p.biases[li], np.float64) for p in pols] for li in range(L)]
    weights: list[np.ndarray] = []
    biases: list[np.ndarray] = []
    for li in range(L):
        if L == 1:  # no hidden layer: the mean of the members' affine maps
            W, b = sum(Ws[0]) / K, sum(bs[0]) / K
        elif li == 0:
            W, b = np.hstack(Ws[0]), np.concatenate(bs[0])
        elif li == L - 1:
            W, b = np.vstack(Ws[li]) / K, sum(bs[li]) / K
        else:
            rows = sum(w.shape[0] for w in Ws[li])
            cols = sum(w.shape[1] for w in Ws[li])
            W = np.zeros((rows, cols))
            r = c = 0
            for w in Ws[li]:
                W[r:r + w.shape[0], c:c + w.shape[1]] = w
                r, c = r + w.shape[0], c + w.shape[1]
            b = np.concatenate(bs[li])
        weights.append(np.asarray(W, np.float64))
        biases.append(np.asarray(b, np.float64))
    m = dict(p0.meta) if meta is None else dict(meta)
    m["merged_members"] = K
    m["merged_member_sizes"] = [[int(np.shape(p.weights[0])[0])] + [int(np.shape(w)[1]) for w in p.weights]
                                for p in pols]
    m["merged_member_nonzero"] = [p.n_nonzero for p in pols]
    return Policy(weights, biases, p0.activation, p0.x_scaler, p0.y_scaler, m, p0.compress, p0.out_compress)
