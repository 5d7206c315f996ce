"""Analysis of a Monte Carlo (or single) pruning run: optimal sparsity, losses and structure per level.

"Optimally sparse": a network's most pruned level whose loss is at or below the threshold (paper:
1e-3 on the scaled loss; or, with ``relative_threshold=R``, R x the median dense (level 0) loss on
the chosen split: the paper's ratio is 1e-3 / 7.9e-4 = 1.27, see
``PAPER_RELATIVE_THRESHOLD``); a network that never reaches the threshold has no optimal level (-1)
and is excluded from the counts.  The layer table and input connections (paper Table 1, Fig 5) are
computed over the networks whose optimal level is the analysed level (by default the most common).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._io import read_level, read_run

__all__ = [
    "optimal_levels",
    "optimal_counts",
    "loss_summary",
    "layer_table",
    "input_connections",
    "analyze",
    "PAPER",
    "PAPER_RELATIVE_THRESHOLD",
]

PAPER: dict[str, Any] = {
    "median_dense_loss": 7.9e-4,
    "n_networks": 1320,
    "optimal_at_93": 858,
    "optimal_at_95": 5,
    "table1_mean_remaining": [280, 11199, 11199, 447, 8],
    "table1_variance": [23, 0, 0, 0.04, 6],
    "pruned_inputs": {"thetadot_i": "0 connections in all 858", "phidot_i": "0-2 connections"},
    "threshold": 1e-3,
    "optimal_sparsity": 0.93,
    "hidden": [400, 400, 400, 16],
}

# the paper's threshold relative to its median dense loss: 1e-3 / 7.9e-4 = 1.27
PAPER_RELATIVE_THRESHOLD = round(PAPER["threshold"] / PAPER["median_dense_loss"], 2)


def optimal_levels(loss: np.ndarray, threshold: float = 1e-3) -> np.ndarray:
    """loss (N, L) per network and level (level order = increasing sparsity) -> (N,) int: the highest
    level index with loss <= threshold, -1 where no level is (NaN never counts)."""
    loss = np.asarray(loss, np.float64)
    if loss.ndim != 2:
        raise ValueError(f"loss table must be (N, L), got {loss.shape}")
    ok = loss <= threshold  # NaN -> False
    L = loss.shape[1]
    last = L - 1 - np.argmax(ok[:, ::-1], axis=1)
    return np.where(ok.any(axis=1), last, -1)


def optimal_counts(levels: np.ndarray, n_levels: int) -> np.ndarray:
    """(L,) number of networks optimally sparse at each level (excluded networks not counted)."""
    lv = np.asarray(levels)
    return np.bincount(lv[lv >= 0], minlength=n_levels)[:n_levels]


def loss_summary(loss: np.ndarray) -> list[dict]:
    """Per level: n, min, q25, median, q75, max, mean of the finite losses (box-plot numbers)."""
    out: list[dict] = []
    for col in np.asarray(loss, np.float64).T:
        c = col[np.isfinite(col)]
        if len(c) == 0:
            out.append({"n": 0})
            continue
        q = np.quantile(c, [0.0, 0.25, 0.5, 0.75, 1.0])
        out.append(
            {
                "n": int(len(c)),
                "min": q[0],
                "q25": q[1],
                "median": q[2],
                "q75": q[3],
                "max": q[4],
                "mean": float(c.mean()),
            }
        )
    return out


def layer_table(weight_masks: list[np.ndarray]) -> list[dict]:
    """weight_masks: per layer (n, n_in, n_out) 0/1 -> per layer: total, mean/variance of remaining
    weights over the n networks, fraction remaining (paper Table 1)."""
    out = []
    for i, m in enumerate(weight_masks):
        m = np.asarray(m)
        cnt = m.reshape(len(m), -1).sum(axis=1).astype(np.float64)
        tot = int(np.prod(m.shape[1:]))
        out.append(
            {
                "layer": i,
                "shape": list(m.shape[1:]),
                "total": tot,
                "mean_remaining": float(cnt.mean()),
                "variance": float(cnt.var()),
                "fraction": float(cnt.mean() / tot),
            }
        )
    return out


def input_connections(w0_masks: np.ndarray, input_names: Sequence[str]) -> list[dict]:
    """w0_masks (n, n_inputs, n_hidden) -> per input: remaining connections to the first hidden layer
    over the n networks (min, q25, median, q75, max, fraction of networks with none) (paper Fig 5)."""
    c = np.asarray(w0_masks).sum(axis=2)  # (n, n_inputs)
    out = []
    for j, name in enumerate(input_names):
        q = np.quantile(c[:, j], [0.0, 0.25, 0.5, 0.75, 1.0])
        out.append(
            {
                "input": name,
                "min": float(q[0]),
                "q25": float(q[1]),
                "median": float(q[2]),
                "q75": float(q[3]),
                "max": float(q[4]),
                "mean": float(c[:, j].mean()),
                "fraction_of_hidden": float(c[:, j].mean() / w0_masks.shape[2]),
                "networks_fully_pruned": int((c[:, j] == 0).sum()),
            }
        )
    return out


def _run_files(source) -> list[Path]:
    p = Path(source)
    if p.is_dir():
        files = sorted(p.glob("batch_*.h5"))
        if not files:
            raise FileNotFoundError(f"{p}: no batch_*.h5 run files")
        return files
    if not p.exists():
        raise FileNotFoundError(f"no such run file or directory: {p}")
    return [p]


def analyze(
    source, *, threshold: float = 1e-3, split: str = "val", level: int | None = None,
    input_names: Sequence[str] | None = None, relative_threshold: float | None = None,
) -> dict:
    """Analysis of a run directory (batch_*.h5) or one run file; returns a JSON-ready dict.

    split: which loss decides optimality ("val", "test" or "train").  level: index into the levels
    for the structure analysis (default: the level with most optimally sparse networks).
    relative_threshold: if given, the threshold is relative_threshold x the median dense (level 0)
    loss on ``split`` and ``threshold`` is ignored (the paper's ratio: PAPER_RELATIVE_THRESHOLD).
    The dict records ``threshold`` (the value used), ``threshold_rule`` ("absolute" or
    "relative x median dense loss"), ``relative_threshold`` and ``median_dense_loss``.
    """
    if split not in ("train", "val", "test"):
        raise ValueError(f"split: one of train, val, test; got {split!r}")
    if relative_threshold is None:
        if not (np.isfinite(threshold) and threshold > 0):
            raise ValueError(f"threshold must be > 0, got {threshold}")
    elif not (np.isfinite(relative_threshold) and relative_threshold > 0):
        raise ValueError(f"relative_threshold must be > 0, got {relative_threshold}")
    files = _run_files(source)
    runs = [read_run(f) for f in files]
    sparsity = runs[0].sparsity
    for f, r in zip(files, runs, strict=False):
        if not np.array_equal(r.sparsity, sparsity):
            raise ValueError(f"{f}: its sparsity levels differ from {files[0]}")
    loss = np.concatenate([r.loss(split) for r in runs])
    ids = np.concatenate([r.network_id for r in runs])
    L = len(sparsity)
    median_dense = float(np.nanmedian(loss[:, 0])) if np.isfinite(loss[:, 0]).any() else float("nan")
    if relative_threshold is not None:
        if not (np.isfinite(median_dense) and median_dense > 0):
            raise ValueError(f"relative threshold: no finite positive dense {split} loss to scale")
        threshold = float(relative_threshold) * median_dense
        rule = "relative x median dense loss"
    else:
        threshold = float(threshold)
        rule = "absolute"
    lv = optimal_levels(loss, threshold)
    counts = optimal_counts(lv, L)
    out = {
        "source": str(source),
        "files": len(files),
        "n_networks": int(len(ids)),
        "threshold": threshold,
        "threshold_rule": rule,
        "relative_threshold": None if relative_threshold is None else float(relative_threshold),
        "split": split,
        "sparsity": sparsity.tolist(),
        "median_dense_loss": median_dense,
        "median_dense_loss_by_split": {
            s: float(np.nanmedian(np.concatenate([r.loss(s)[:, 0] for r in runs])))
            for s in ("train", "val", "test")
        },
        "optimal_count": {f"{s:.2f}": int(c) for s, c in zip(sparsity, counts, strict=False)},
        "never_under_threshold": int((lv < 0).sum()),
        "optimal_level": {int(i): int(v) for i, v in zip(ids, lv, strict=False)},
        "loss_by_level": [
            dict(sparsity=float(s), **d) for s, d in zip(sparsity, loss_summary(loss), strict=False)
        ],
        "paper": PAPER,
    }
    if level is None:
        level = int(np.argmax(counts)) if counts.sum() else -1
    elif not (0 <= level < L):
        raise ValueError(f"level must be in 0 .. {L - 1}, got {level}")
    out["analysed_level"] = level
    out["analysed_sparsity"] = float(sparsity[level]) if level >= 0 else None
    if level >= 0 and all(r.has_weights for r in runs):
        n_layers, wm = 0, []
        off = 0
        for f, r in zip(files, runs, strict=False):
            rows = np.flatnonzero(lv[off : off + len(r.network_id)] == level)
            off += len(r.network_id)
            if len(rows) == 0:
                continue
            _, masks = read_level(f, level, rows)
            wm.append(masks.weights)
            n_layers = len(masks.weights)
        if wm:
            per_layer = [np.concatenate([w[i] for w in wm]) for i in range(n_layers)]
            names = (
                input_names
                or runs[0].meta.get("data", {}).get("input_names")
                or [f"x{j}" for j in range(per_layer[0].shape[1])]
            )
            out["n_analysed"] = int(len(per_layer[0]))
            out["layer_table"] = layer_table(per_layer)
            out["input_connections"] = input_connections(per_layer[0], names)
    return out


def format_report(a: dict) -> str:
    """Human-readable summary of :func:`analyze` output."""
    rule = a.get("threshold_rule", "absolute")
    how = f" ({a['relative_threshold']:g} x median dense loss)" if rule != "absolute" else " (absolute)"
    lines = [
        f"{a['n_networks']} networks from {a['files']} file(s); "
        f"threshold {a['threshold']:.3g}{how} on {a['split']} loss",
        f"median dense {a['split']} loss: {a['median_dense_loss']:.3g}  "
        f"(paper: {PAPER['median_dense_loss']:g})",
        f"never under threshold: {a['never_under_threshold']}",
        "",
        "sparsity  optimal  median_loss    q25        q75",
    ]
    for d in a["loss_by_level"]:
        s = d["sparsity"]
        c = a["optimal_count"][f"{s:.2f}"]
        if d.get("n"):
            lines.append(f"  {s:5.2f}   {c:6d}   {d['median']:.3e}  {d['q25']:.3e}  {d['q75']:.3e}")
        else:
            lines.append(f"  {s:5.2f}   {c:6d}   -")
    lines.append(
        f"(paper: {PAPER['optimal_at_93']} of {PAPER['n_networks']} optimally sparse at 0.93, "
        f"{PAPER['optimal_at_95']} at 0.95)"
    )
    if "layer_table" in a:
        lines += [
            "",
            f"layer table over the {a['n_analysed']} networks optimal at sparsity "
            f"{a['analysed_sparsity']:.2f} (paper Table 1: 280, 11199, 11199, 447, 8):",
            "layer  shape        mean_remaining  variance   fraction",
        ]
        for t in a["layer_table"]:
            lines.append(
                f"  {t['layer']}    {str(tuple(t['shape'])):12s} {t['mean_remaining']:12.1f}  "
                f"{t['variance']:9.3g}  {t['fraction']:.4f}"
            )
        lines += ["", "input connections to the first hidden layer (median [min, max]; networks with none):"]
        for c in a["input_connections"]:
            lines.append(
                f"  {c['input']:12s} {c['median']:6.1f} [{c['min']:.0f}, {c['max']:.0f}]  "
                f"{c['networks_fully_pruned']}"
            )
    return "\n".join(lines)
