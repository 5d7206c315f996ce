"""The report: a self-contained folder (index.md, index.html, PNG figures) built from results files.

Inputs found in RESULTS_DIR (each optional; a missing one leaves its section out, said so):
    montecarlo/batch_*.h5, montecarlo/analysis.json   `moth-ocp montecarlo`, `moth-ocp analyze`
    compare.json, predictions.npz                     :func:`moth_ocp.study.compare`
    closed_loop.json, closed_loop.npz                 :func:`moth_ocp.study.run_closed_loop_study`
    policy.json                                       `python -m benchmarks.policy` (issue 11)
    policy_compute.json                               the same, policy and MPC only (compute per stroke)
    paper_study.json, paper_study_improved.json       `python -m benchmarks.paper_study` (issue 10)
    one_stroke.json                                   `python -m benchmarks.one_stroke` (issue 11)
    commands.json                                     the command that produced each file
Every number in the report is read from these files; each section names its file and command.
"""

from __future__ import annotations

import html
import json
import os
import re
from pathlib import Path

import numpy as np

from nets import PAPER, RunData

__all__ = ["build_report", "PAPER_NUMBERS"]

# the paper's figures live once, in nets.PAPER; this is the report's formatting of them
PAPER_NUMBERS = {
    "median_dense_loss": PAPER["median_dense_loss"],
    "optimal_at_93": f"{PAPER['optimal_at_93']} / {PAPER['n_networks']}",
    "pruned_input": f"thetadot_i ({PAPER['pruned_inputs']['thetadot_i']})",
}
THRESHOLD = 1e-3


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not np.isfinite(v):
        return str(v)
    if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e5):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


class _Doc:
    """Blocks rendered both to markdown and HTML."""

    def __init__(self):
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def table(self, header, rows):
        self.blocks.append(("t", [str(h) for h in header], [[_fmt(c) for c in r] for r in rows]))

    def img(self, name: str, alt: str, caption: str = ""):
        self.blocks.append(("i", name, alt, caption))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "t":
                cell = (lambda c: c.replace("|", "\\|"))  # a literal | would end the cell
                out.append("| " + " | ".join(map(cell, b[1])) + " |")
                out.append("|" + "---|" * len(b[1]))
                out += ["| " + " | ".join(map(cell, r)) + " |" for r in b[2]]
            else:
                out.append(f"![{b[2]}]({b[1]})")
                if b[3]:
                    out.append("")
                    out.append(f"*{b[3]}*")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        def e(text) -> str:  # escape, then `code` spans (as in the Markdown) become <code>
            return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(str(text)))

        out = [
            f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
            "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:"
            "collapse;margin:8px 0}td,th{border:1px solid #bbb;padding:2px 6px;font-size:13px}"
            "img{max-width:100%}code{background:#eee}figure{margin:12px 0}"
            "figcaption{font-size:13px;color:#333}</style></head><body>",
        ]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{e(b[1])}</p>")
            elif b[0] == "t":
                out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b[1]) + "</tr>")
                out += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in b[2]]
                out.append("</table>")
            else:
                a = html.escape
                out.append(f"<figure><img src='{a(b[1])}' alt='{a(b[2])}'>"
                           + (f"<figcaption>{e(b[3])}</figcaption>" if b[3] else "") + "</figure>")
        out.append("</body></html>")
        return "\n".join(out)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _learning_axes(ax, r, row: int, opt_level: int | None, threshold: float = THRESHOLD):
    """Batch losses of network row through the levels, threshold line, level marks (paper Fig 2)."""
    off = 0
    for lv, bl in enumerate(r.batch_losses):
        y = np.asarray(bl)[:, row] if np.ndim(bl) == 2 and len(bl) else np.zeros(0)
        y = y[np.isfinite(y)]
        ax.plot(off + np.arange(len(y)), y, lw=0.6, color="C0")
        if lv:
            ls, c = ("-", "k") if opt_level == lv else (":", "0.6")
            ax.axvline(off, ls=ls, color=c, lw=1.2 if opt_level == lv else 0.6)
        ax.plot(off + max(len(y) - 1, 0), r.val_loss[row, lv], "o", ms=2.5, color="C1")
        off += len(y)
    ax.axhline(threshold, ls="--", color="r", lw=1)
    ax.set_yscale("log")


def _threshold_rule_text(a: dict) -> str:
    """Which threshold decided optimal sparsity, and why (analysis.json's threshold_rule/_reason)."""
    rule = a.get("threshold_rule", "absolute")
    ratio = PAPER["threshold"] / PAPER["median_dense_loss"]
    if rule == "absolute":
        text = (f"Threshold rule: absolute, {_fmt(a['threshold'])} on the {a['split']} loss (scaled MSE)"
                + (" (the paper's)." if a["threshold"] == PAPER["threshold"] else "."))
    else:
        text = (f"Threshold rule: relative, {a['relative_threshold']:g} x the median dense {a['split']} "
                f"loss {_fmt(a['median_dense_loss'])} = {_fmt(a['threshold'])} (scaled MSE); the paper's "
                f"absolute {PAPER['threshold']:g} is {ratio:.2f} x its median dense loss "
                f"{PAPER['median_dense_loss']:g}.")
    if a.get("threshold_reason"):
        text += f"  Why: {a['threshold_reason']}."
    return text


def _paper_table(doc: _Doc, a: dict, r0: RunData, sp, counts, lvl: int, per, conns, names) -> None:
    """Our Monte Carlo beside the paper's (numbers from nets.PAPER), and why they differ."""
    n = int(a["n_networks"])
    k = int(counts.sum())
    best = int(np.argmax(counts)) if k else None
    t1 = PAPER["table1_mean_remaining"]
    ours_layers = [p.reshape(len(p), -1).sum(1).mean() for p in per]
    shapes = [tuple(p.shape[1:]) for p in per]
    arch = "-".join([str(shapes[0][0])] + [str(s[1]) for s in shapes])
    pa = "-".join(["10", *map(str, PAPER["hidden"]), "7"])
    at = f"at {sp[lvl]:.2f}, " if lvl is not None and lvl >= 0 else ""
    disc = [names[j] for j in range(conns.shape[1]) if np.all(conns[:, j] == 0)]
    some = {names[j]: int((conns[:, j] == 0).sum()) for j in range(conns.shape[1])}
    th = names.index("thetadot_i") if "thetadot_i" in names else None
    rel = PAPER["threshold"] / PAPER["median_dense_loss"]
    rows = [
        ["median dense loss", f"{_fmt(a['median_dense_loss'])} ({a['split']})",
         _fmt(PAPER["median_dense_loss"])],
        ["threshold", f"{_fmt(a['threshold'])} ("
         + (f"{a['relative_threshold']:g} x median dense loss)" if a.get("relative_threshold")
            else "absolute)"),
         f"{_fmt(PAPER['threshold'])} (absolute; {rel:.2f} x median dense loss)"],
        ["optimally sparse", f"{k} / {n}" + (f"; most at {sp[best]:.2f} ({int(counts[best])})" if k else ""),
         f"{PAPER['optimal_at_93']} / {PAPER['n_networks']} at {PAPER['optimal_sparsity']:.2f} "
         f"({PAPER['optimal_at_95']} at 0.95)"],
        [f"mean remaining weights per layer ({at}{arch})",
         ", ".join(f"{v:.0f}" for v in ours_layers) + " of "
         + ", ".join(str(int(np.prod(s))) for s in shapes),
         f"{', '.join(str(v) for v in t1)} ({pa}, Table 1)"],
        ["inputs disconnected in every analysed network", ", ".join(disc) or "none",
         f"thetadot_i ({PAPER['pruned_inputs']['thetadot_i']})"],
        ["networks with thetadot_i disconnected",
         f"{some['thetadot_i']} / {conns.shape[0]}" if th is not None else "-",
         f"{PAPER['optimal_at_93']} / {PAPER['optimal_at_93']}"],
    ]
    doc.p("Our Monte Carlo beside the paper's (Zahn et al. 2022; the paper's figures from nets.PAPER):")
    doc.table(["Monte Carlo", "ours", "paper"], rows)
    data = r0.meta.get("data", {})
    n_rows = sum(int(data.get(f"n_{s}", 0)) for s in ("train", "val", "test"))
    size = f"{n_rows} rows" if n_rows else "a small dataset"
    ratio = a["median_dense_loss"] / PAPER["median_dense_loss"]
    tol = (f"the most common optimal sparsity is {sp[best]:.2f}, not 0.93" if k
           else "no network is optimally sparse")
    doc.p(f"Where ours differ, it is the demo size: {n} networks of {arch} trained on {size} (the paper: "
          f"{PAPER['n_networks']} networks of {pa}), so the dense loss is {ratio:.1f} x the paper's, {tol}, "
          f"and the layer counts and the inputs cut ({', '.join(disc) or 'none'}) differ.")


def _montecarlo_section(doc: _Doc, res: Path, fig: Path, cmds: dict) -> dict:
    from nets import read_level, read_run

    mc = res / "montecarlo"
    files = sorted(mc.glob("batch_*.h5"))
    apath = mc / "analysis.json"
    if not files or not apath.exists():
        doc.p(f"No Monte Carlo results in {mc} (batch_*.h5 and analysis.json): section left out.")
        return {}
    a = json.loads(apath.read_text())
    runs = [read_run(f) for f in files]
    r0 = runs[0]
    sp = np.asarray(r0.sparsity)
    val = np.concatenate([r.val_loss for r in runs])
    ids = np.concatenate([r.network_id for r in runs])
    opt = np.array([a["optimal_level"].get(str(int(i)), -1) for i in ids])
    plt = _plt()
    doc.h(2, "Training and pruning (paper Figs 2-5)")
    thr = float(a["threshold"])
    doc.p(
        f"Source: {mc}/batch_*.h5 and analysis.json, from `{cmds.get('montecarlo', 'moth-ocp montecarlo')}` "
        f"and `{cmds.get('analyze', a.get('command', 'moth-ocp analyze'))}`.  {a['n_networks']} networks."
    )
    doc.p(_threshold_rule_text(a))
    f, ax = plt.subplots(figsize=(9, 3.5))
    _learning_axes(ax, r0, 0, opt[0] if opt[0] > 0 else None, thr)
    ax.set_xlabel("training batches (dense, then one retraining phase per sparsity level)")
    ax.set_ylabel("batch loss (scaled MSE)")
    ax.set_title(f"network {int(ids[0])}: learning curve through pruning; dots: validation loss")
    f.tight_layout()
    f.savefig(fig / "fig2_learning_curve.png", dpi=110)
    plt.close(f)
    doc.img("figures/fig2_learning_curve.png", "learning curve",
            "Fig 2. Batch loss (scaled MSE, log scale) of one network through dense training and the "
            "retraining after each pruning step; dotted lines: a new sparsity level, solid black: the "
            "optimally sparse level; red dashed: the threshold; orange dots: validation loss per level.")
    k = min(9, len(r0.network_id))
    f, axs = plt.subplots(3, 3, figsize=(11, 7.5), sharey=True)
    for j, ax in enumerate(np.ravel(axs)):
        if j < k:
            _learning_axes(ax, r0, j, opt[j] if opt[j] > 0 else None, thr)
            ax.set_title(
                f"net {int(ids[j])}: optimal {sp[opt[j]]:.2f}"
                if opt[j] >= 0
                else f"net {int(ids[j])}: never under threshold",
                fontsize=9,
            )
        else:
            ax.axis("off")
    f.suptitle(f"{k} networks (red: threshold; black: optimally sparse level)")
    f.supxlabel("training batches (dense, then one retraining phase per sparsity level)")
    f.supylabel("batch loss (scaled MSE)")
    f.tight_layout()
    f.savefig(fig / "fig3_grid.png", dpi=100)
    plt.close(f)
    doc.img("figures/fig3_grid.png", f"{k}-network grid",
            f"Fig 3. Learning curves of the first {k} networks, as in Fig 2; the title gives each "
            "network's optimally sparse level (the last level under the threshold).")
    counts = np.bincount(opt[opt >= 0], minlength=len(sp))[: len(sp)]
    f, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    a1.boxplot([val[:, i][np.isfinite(val[:, i])] for i in range(len(sp))], positions=np.arange(len(sp)))
    a1.axhline(thr, ls="--", color="r")
    a1.set_yscale("log")
    a1.set_ylabel(f"{a['split']} loss (scaled MSE)")
    a1.set_title(f"{a['split']} loss per sparsity level ({a['n_networks']} networks) and where each "
                 "network is optimally sparse")
    a2.bar(np.arange(len(sp)), counts)
    a2.set_ylabel("networks")
    if counts.sum() == 0:
        a2.set_ylim(0, 1)
        a2.text(0.5, 0.5, f"no network is under the threshold {thr:.3g} at any pruned level",
                transform=a2.transAxes, ha="center", va="center", fontsize=9)
    a2.set_xticks(np.arange(len(sp)), [f"{s:.2f}" for s in sp], rotation=60)
    a2.set_xlabel("sparsity")
    f.tight_layout()
    f.savefig(fig / "fig4_loss_per_sparsity.png", dpi=100)
    plt.close(f)
    doc.img("figures/fig4_loss_per_sparsity.png", "loss per sparsity",
            f"Fig 4. Top: {a['split']} loss (scaled MSE, log scale) of every network at each sparsity "
            "(boxes: quartiles; red dashed: the threshold).  Bottom: the number of networks whose "
            "optimally sparse level is that sparsity.")
    doc.table(
        ["sparsity", "median loss", "q25", "q75", "optimally sparse"],
        [
            [s, d.get("median"), d.get("q25"), d.get("q75"), int(c)]
            for s, d, c in zip(sp, a["loss_by_level"], counts, strict=True)
        ],
    )
    doc.p(f"Never under threshold: {a['never_under_threshold']} of {a['n_networks']} networks.")
    # Fig 5: input-layer connections at the analysed level (else at 0.93, all networks)
    lvl = a.get("analysed_level", -1)
    if lvl is None or lvl < 0:
        lvl = int(np.argmin(np.abs(sp - 0.93)))
        rows_note = f"all networks at sparsity {sp[lvl]:.2f} (no network was optimally sparse)"
        sel: list[np.ndarray | None] = [None] * len(files)
    else:
        rows_note = f"the networks optimally sparse at {sp[lvl]:.2f}"
        sel, off = [], 0
        for r in runs:
            n = len(r.network_id)
            sel.append(np.flatnonzero(opt[off : off + n] == lvl))
            off += n
    conns, layer_masks = [], []
    for fpath, rows in zip(files, sel, strict=True):
        if rows is not None and len(rows) == 0:
            continue
        _, m = read_level(fpath, lvl, rows)
        conns.append(np.asarray(m.weights[0]).sum(axis=2))
        layer_masks.append([np.asarray(w) for w in m.weights])
    names = (
        a.get("input_connections")
        and [d["input"] for d in a["input_connections"]]
        or r0.meta.get("data", {}).get("input_names")
        or [f"x{j}" for j in range(conns[0].shape[1])]
    )
    c = np.concatenate(conns)
    f, ax = plt.subplots(figsize=(9, 3.5))
    ax.boxplot([c[:, j] for j in range(c.shape[1])])
    ax.set_xticks(np.arange(1, c.shape[1] + 1), names, rotation=30)
    ax.set_ylabel("connections to hidden layer 1")
    ax.set_title(f"input-layer connections, {rows_note}")
    f.tight_layout()
    f.savefig(fig / "fig5_input_connections.png", dpi=110)
    plt.close(f)
    doc.img("figures/fig5_input_connections.png", "input connections",
            f"Fig 5. Connections that remain from each network input to the first hidden layer, over "
            f"{rows_note}; an input at zero is pruned away completely.")
    nl = len(layer_masks[0])
    per = [np.concatenate([lm[i] for lm in layer_masks]) for i in range(nl)]
    table = [
        [
            i,
            int(np.prod(p.shape[1:])),
            p.reshape(len(p), -1).sum(1).mean(),
            p.reshape(len(p), -1).sum(1).var(),
            p.reshape(len(p), -1).sum(1).mean() / np.prod(p.shape[1:]),
        ]
        for i, p in enumerate(per)
    ]
    doc.p(f"Remaining weights per layer ({rows_note}; paper Table 1: 280, 11199, 11199, 447, 8 = 7%):")
    doc.table(["layer", "weights", "mean remaining", "variance", "fraction"], table)
    fully = [names[j] for j in range(c.shape[1]) if np.all(c[:, j] == 0)]
    _paper_table(doc, a, r0, sp, counts, lvl, per, c, names)
    return {
        "median_dense_loss": a["median_dense_loss"],
        "counts": counts,
        "sparsity": sp,
        "n_networks": a["n_networks"],
        "layer_fraction": [t[4] for t in table],
        "fully_pruned": fully,
        "structure_level": float(sp[lvl]),
        "rows_note": rows_note,
        "median_conn": {names[j]: float(np.median(c[:, j])) for j in range(c.shape[1])},
    }


def _compare_section(doc: _Doc, res: Path, fig: Path, cmds: dict) -> dict:
    cpath = res / "compare.json"
    if not cpath.exists():
        doc.p(f"No {cpath}: the network-vs-optimizer section is left out.")
        return {}
    c = json.loads(cpath.read_text())
    cmd = c.get("command") or cmds.get("compare", "?")
    doc.h(2, "Network versus optimizer")
    doc.p(
        f"Source: {cpath}, from `{cmd}`.  Test split: {c['n_test']} rows of {c['dataset']}; network row "
        f"{c['config']['network']} of {c['run']}."
    )
    doc.h(3, "Accuracy on the test split (1: controls; 2: physical, reference integrator)")
    rows = []
    for lv in c["levels"]:
        ce = lv["control_errors"]
        ph = lv.get("physical", {})
        fp = ph.get("final_position_error", {})
        ve = ph.get("velocity_error", {})
        rows.append(
            [
                lv["sparsity"],
                lv["scaled_mse"]["loss"],
                lv["output_errors"]["Fx"]["rms"],
                lv["output_errors"]["Fy"]["rms"],
                ce["F"]["rms"],
                ce["alpha"]["rms"],
                ce["tau"]["rms"],
                fp.get("x", {}).get("median_abs"),
                fp.get("y", {}).get("median_abs"),
                fp.get("theta", {}).get("median_abs"),
                fp.get("phi", {}).get("median_abs"),
                ve.get("xdot_f", {}).get("median_abs"),
                ve.get("thetadot_f", {}).get("median_abs"),
            ]
        )
    doc.table(
        [
            "sparsity",
            "scaled MSE",
            "Fx rms",
            "Fy rms",
            "F rms",
            "alpha rms [rad]",
            "tau rms",
            "x err med [cm]",
            "y err med [cm]",
            "theta err med [rad]",
            "phi err med [rad]",
            "xdot_f pred-sim med",
            "thetadot_f pred-sim med",
        ],
        rows,
    )
    doc.p(
        "Units: F, Fx, Fy in g cm/s^2, tau in g cm^2/s^2; position errors are the network's controls "
        "simulated with CVODES (rtol 1e-12) minus the target; velocity errors are predicted minus "
        "simulated final velocities (cm/s, rad/s)."
    )
    g = c.get("generating_controls_physical")
    if g:
        doc.p(
            f"Check: the generating controls re-simulated reach their targets to a median "
            f"{_fmt(g['row_max']['median_abs'])} (max {_fmt(g['row_max']['max_abs'])}) cm/rad."
        )
    if c.get("montecarlo", {}).get("networks"):
        doc.h(3, "Monte Carlo optimally sparse networks")
        doc.table(
            ["network", "sparsity", "scaled MSE", "F rms", "alpha rms", "tau rms", "pos err med (row max)"],
            [
                [
                    n["label"],
                    n["sparsity"],
                    n["scaled_mse"]["loss"],
                    n["control_errors"]["F"]["rms"],
                    n["control_errors"]["alpha"]["rms"],
                    n["control_errors"]["tau"]["rms"],
                    n.get("physical", {})
                    .get("final_position_error", {})
                    .get("row_max", {})
                    .get("median_abs"),
                ]
                for n in c["montecarlo"]["networks"]
            ],
        )
    else:
        doc.p("Monte Carlo optimally sparse networks: none reached the threshold, so none evaluated.")
    o = c.get("optimizer")
    ch = c["chosen_level"]
    if o:
        doc.h(3, f"The optimizer on the first {o['n']} of those problems")
        ws = o["warm_start"]
        doc.table(
            ["", "success rate", "iterations (mean)", "solve time mean [s]", "median residual"],
            [
                [
                    "optimizer, default start",
                    ws["cold"]["success_rate"],
                    ws["cold"]["iterations_mean"],
                    ws["cold"]["solve_time_mean_s"],
                    ws["cold"]["residual_median"],
                ],
                [
                    f"optimizer, warm start from the network at {ch['sparsity']:.2f}",
                    ws["warm"]["success_rate"],
                    ws["warm"]["iterations_mean"],
                    ws["warm"]["solve_time_mean_s"],
                    ws["warm"]["residual_median"],
                ],
                [
                    f"network at {ch['sparsity']:.2f} alone (row max |pos err|)",
                    "-",
                    "-",
                    "-",
                    o["network_residual_same_problems"]["median_abs"],
                ],
            ],
        )
        doc.p(
            f"Residual: max |final position - target| over x, y (cm), theta, phi (rad); success means "
            f"residual <= {o['residual_tol']}.  Outcomes (default start): {o['outcomes']}."
        )
    lat = c.get("latency")
    if lat:
        s = lat["summary"]
        w = lat["weights"]
        doc.h(3, f"Latency and throughput (network at sparsity {lat['sparsity']:.2f})")
        doc.p(
            f"Weights: dense {w['dense']}, pruned nonzero {w['pruned_nonzero']}, after exact compaction "
            f"{w['after_compaction']} (hidden widths {w['hidden_widths_after_compaction']}); SX graph "
            f"{w['sx_instructions']} instructions.  Agreement with the JAX network (max abs, scaled "
            f"outputs): {', '.join(f'{k} {_fmt(v)}' for k, v in lat['agreement_max_abs_scaled'].items())}."
        )
        methods = list(lat["rows"][str(lat["batch_sizes"][0])].keys())
        doc.table(
            ["batch"] + [f"{m} [q/s]" for m in methods],
            [
                [n] + [lat["rows"][str(n)].get(m, {}).get("queries_per_s") for m in methods]
                for n in lat["batch_sizes"]
            ],
        )
        sq = lat["single_query"]
        doc.table(
            ["single query", "seconds per query"],
            [[k, v.get("per_query_s", v.get("best_s"))] for k, v in sq.items()],
        )
        t = s["targets"]
        rows = [
            [
                "pruned net single query [s]",
                s["sparse_single_query_s"],
                t["single_query_s"],
                s["sparse_single_query_s"] <= t["single_query_s"],
            ],
            [
                "pruned net batched [queries/s]",
                s["sparse_batched_queries_per_s"],
                t["batched_queries_per_s"],
                s["sparse_batched_queries_per_s"] >= t["batched_queries_per_s"],
            ],
        ]
        # the speed-ups over the optimizer (target: t["speedup_vs_optimizer"]), those measured
        speedups = [
            ("speed-up over the optimizer solving one problem alone, single query",
             "speedup_single_query_vs_optimizer_alone"),
            ("speed-up over the optimizer's time per problem in its batch, single query",
             "speedup_single_query_vs_optimizer"),
            ("speed-up over the optimizer's time per problem in its batch, batched",
             "speedup_batched_vs_optimizer"),
        ]
        rows += [[label, s[key], t["speedup_vs_optimizer"], s[key] >= t["speedup_vs_optimizer"]]
                 for label, key in speedups if key in s]
        rows.append(
            [
                "sparse over dense, same C kernel, batched",
                s["sparse_over_dense_same_kernel_batched"],
                f"~ weight reduction {s['weight_reduction']:.3g}",
                "-",
            ]
        )
        rows.append(
            [
                "sparse over dense, same C kernel, single",
                s["sparse_over_dense_same_kernel_single"],
                f"~ weight reduction {s['weight_reduction']:.3g}",
                "-",
            ]
        )
        doc.table(["figure", "reached", "target", "met"], rows)
    pred = res / "predictions.npz"
    if pred.exists():
        _prediction_figures(doc, pred, fig)
    return c


def _prediction_figures(doc: _Doc, pred: Path, fig: Path) -> None:
    from ..data import OUTPUT_NAMES, OUTPUT_UNITS

    plt = _plt()
    z = np.load(pred, allow_pickle=False)
    yt = z["y_true"]
    for key, name, title in (
        ("y_dense", "figS1_pred_dense.png", f"dense (sparsity {float(z['dense_sparsity']):.2f})"),
        ("y_chosen", "figS2_pred_pruned.png", f"pruned (sparsity {float(z['chosen_sparsity']):.2f})"),
    ):
        yp = z[key]
        f, axs = plt.subplots(2, 7, figsize=(17, 5))
        for j in range(7):
            axs[0, j].plot(yt[:, j], yp[:, j], ".", ms=2, alpha=0.3)
            lo, hi = yt[:, j].min(), yt[:, j].max()
            axs[0, j].plot([lo, hi], [lo, hi], "k-", lw=0.6)
            axs[0, j].set_title(f"{OUTPUT_NAMES[j]} [{OUTPUT_UNITS[j]}]", fontsize=9)
            axs[1, j].plot(yt[:, j], yt[:, j] - yp[:, j], ".", ms=2, alpha=0.3)
            axs[1, j].axhline(0, color="k", lw=0.6)
            axs[1, j].set_xlabel(f"actual [{OUTPUT_UNITS[j]}]", fontsize=8)
        axs[0, 0].set_ylabel("predicted")
        axs[1, 0].set_ylabel("actual - predicted")
        f.suptitle(f"predicted vs actual, {title}, test split (physical units)")
        f.tight_layout()
        f.savefig(fig / name, dpi=90)
        plt.close(f)
        doc.img(f"figures/{name}", f"predicted vs actual {title}",
                f"Fig {name[3:5]}. The {title} network's outputs on the test split against the actual "
                "values (top; black: equality) and the error against the actual value (bottom), in the "
                "units of each output.")
    f, axs = plt.subplots(1, len(z["traj_true"]), figsize=(3 * len(z["traj_true"]), 3.2))
    for k, ax in enumerate(np.atleast_1d(axs)):
        a, b = z["traj_true"][k], z["traj_net"][k]
        ax.plot(a[:, 0], a[:, 2], "k-", label="generating controls")
        ax.plot(b[:, 0], b[:, 2], "C3--", label="network controls")
        ax.plot(a[-1, 0], a[-1, 2], "ko", ms=4)
        ax.set_xlabel("x [cm]")
        ax.set_title(f"test row {k}", fontsize=9)
    np.atleast_1d(axs)[0].set_ylabel("y [cm]")
    np.atleast_1d(axs)[0].legend(fontsize=7)
    f.suptitle("example 20 ms trajectories (reference integrator)")
    f.tight_layout()
    f.savefig(fig / "fig_example_trajectories.png", dpi=100)
    plt.close(f)
    doc.img("figures/fig_example_trajectories.png", "example trajectories",
            "Example test rows: the 20 ms trajectory (y against x, cm) under the generating controls "
            "(black) and under the network's controls (red dashed), both by the reference integrator.")


def _closed_loop_section(doc: _Doc, res: Path, fig: Path, cmds: dict) -> None:
    jp, zp = res / "closed_loop.json", res / "closed_loop.npz"
    if not jp.exists():
        doc.p(f"No {jp}: the closed-loop section is left out.")
        return
    s = json.loads(jp.read_text())
    doc.h(2, "Closed loop: network vs MPC vs sampler")
    doc.p(
        f"Source: {jp} and {zp.name}, from `{s.get('command') or cmds.get('closed_loop', '?')}`.  "
        f"Network: {s['network']}.  network_state: the simulated state is the next input; "
        "network_predicted: the network's own predicted state (goal position and predicted velocities) "
        "is the next input.  Plant: CVODES reference integrator."
    )
    rows = []
    for key, r in s["runs"].items():
        if "error" in r:
            rows.append([key, "failed: " + r["error"][:60], "-", "-", "-", "-", "-"])
            continue
        oor = r.get("inputs_out_of_training_range")
        rows.append(
            [
                key,
                r["rms_y_cm"],
                r["rms_x_cm"],
                r["rms_theta_rad"],
                r["stroke_time_mean_s"],
                r["strokes"],
                f"{oor['rows']}/{oor['n']}" if oor else "-",
            ]
        )
    doc.table(
        [
            "task/controller",
            "rms y [cm]",
            "rms x [cm]",
            "rms theta [rad]",
            "compute per stroke [s]",
            "strokes",
            "inputs outside training box",
        ],
        rows,
    )
    if zp.exists():
        plt = _plt()
        z = np.load(zp, allow_pickle=False)
        tasks = sorted({k.split("/")[0] for k in z.files})
        f, axs = plt.subplots(len(tasks), 2, figsize=(12, 3.4 * len(tasks)), squeeze=False)
        clipped: set[str] = set()
        for i, t in enumerate(tasks):
            ctls = sorted({k.split("/")[1] for k in z.files if k.startswith(t + "/")})
            for c in ctls:
                x, tt = z[f"{t}/{c}/x"], z[f"{t}/{c}/t"]
                axs[i, 0].plot(tt, x[:, 2], label=c)
                axs[i, 1].plot(tt, x[:, 4], label=c)
            g = z[f"{t}/{ctls[0]}/goal"]
            axs[i, 0].plot(z[f"{t}/{ctls[0]}/t"], g[:, 2], "k--", label="goal")
            axs[i, 1].plot(z[f"{t}/{ctls[0]}/t"], g[:, 4], "k--", label="goal")
            axs[i, 0].set_ylabel(f"{t}: y [cm]")
            axs[i, 1].set_ylabel("theta [rad]")
            for ax, col in ((axs[i, 0], 2), (axs[i, 1], 4)):
                lo, hi = np.min(g[:, col]) - 3, np.max(g[:, col]) + 3
                ax.set_ylim(lo, hi)
                for c in ctls:
                    xc = z[f"{t}/{c}/x"][:, col]
                    out = ~((xc >= lo) & (xc <= hi))
                    if out.any():
                        clipped.add(f"{t}/{c}")
                        t_out = z[f"{t}/{c}/t"][np.argmax(out)]
                        ax.annotate(f"{c} leaves the plot at t = {t_out:.2f} s", (0.01, 0.03),
                                    xycoords="axes fraction", fontsize=7, color="C3")
            axs[i, 0].legend(fontsize=7)
        axs[-1, 0].set_xlabel("t [s]")
        axs[-1, 1].set_xlabel("t [s]")
        f.tight_layout()
        f.savefig(fig / "closed_loop.png", dpi=100)
        plt.close(f)
        note = (f"  The axes are clipped to the goal +- 3 units: {', '.join(sorted(clipped))} diverge(s) "
                "beyond them (see the table for the RMS errors)." if clipped else "")
        doc.img("figures/closed_loop.png", "closed loop",
                "Closed loop: the moth's height y (cm, left) and head-thorax angle theta (rad, right) "
                "under each controller, against the goal (black dashed)." + note)
    bad = [k for k, r in s["runs"].items() if "network" in k and ("error" in r or r["rms_y_cm"] > 1.0)]
    if bad:
        doc.p(
            "Where the network fails: " + ", ".join(bad) + " track with RMS error above 1 cm (or broke). "
            "A one-stroke inverse model has no notion of stability: its errors are not corrected by "
            "the predicted-state chaining and, with state feedback, the inputs soon leave the training "
            "box (column above), where the network extrapolates."
        )


def _policy_section(doc: _Doc, res: Path) -> None:
    """The pruned policy network (issue 11) next to the MPC and the sampler, from policy.json
    (``python -m benchmarks.policy``)."""
    jp = res / "policy.json"
    if not jp.exists():
        return
    s = json.loads(jp.read_text())
    doc.h(2, "Closed loop: the pruned policy network vs MPC vs sampler")
    doc.p(
        f"Source: {jp}, from `{s.get('command', '?')}`; policy `{s.get('policy')}` made by "
        f"`{s.get('policy_command', '?')}`: {s.get('sizes')}, sparsity {_fmt(s.get('sparsity'))} "
        f"({s.get('nonzero_weights')} of {s.get('dense_weights')} weights).  Flower tasks of "
        f"{s.get('duration_s')} s with held-out phase seeds (data: {s['seeds'].get('data_phase_seeds')}).  "
        "Unlike the one-stroke inverse map above, the policy imitates what the MPC does over its horizon."
        + (f"  The network is the exact average of {s['merged_members']} pruned networks trained alike "
           f"(hidden layers block-diagonal; members {s.get('member_sizes')}, "
           f"{s.get('member_nonzero')} nonzeros each): the members lose the moth on different flights."
           if s.get("merged_members") else "")
    )
    rows = []
    for cond, R in s["results"].items():
        for ctl, r in R.items():
            if not r:
                continue
            rows.append([cond, ctl, f"{r['diverged']} / {r['runs']}", r.get("rms_y_cm_after_1s_median"),
                         r.get("rms_x_cm_after_1s_median"), r.get("rms_theta_rad_after_1s_median"),
                         r["stroke_time_median_s"]])
    doc.table(["condition", "controller", "diverged / runs", "rms y from 1 s [cm] (median)",
               "rms x from 1 s [cm]", "rms theta from 1 s [rad]", "compute per stroke [s]"], rows)
    cp = res / "policy_compute.json"
    if cp.exists():  # a later run of the same benchmark with the policy and the MPC only
        c = json.loads(cp.read_text())
        doc.p(f"Compute per stroke, policy and MPC in one run ({cp}, from `{c.get('command', '?')}`, "
              f"policy `{c.get('policy')}`):")
        doc.table(["condition", "policy [s]", "MPC [s]", "MPC / policy", "policy rms y from 1 s [cm]",
                   "MPC rms y from 1 s [cm]"],
                  [[cond, R["policy"].get("stroke_time_median_s"), R["mpc"].get("stroke_time_median_s"),
                    c["targets"][cond].get("compute_ratio_mpc_over_policy"),
                    R["policy"].get("rms_y_cm_after_1s_median"), R["mpc"].get("rms_y_cm_after_1s_median")]
                   for cond, R in c["results"].items() if R.get("policy") and R.get("mpc")])


_STUDY_FILES = (("paper", "paper_study.json"), ("improved", "paper_study_improved.json"))


def _study_column(s: dict) -> dict:
    """The figures of one paper-scale study JSON (benchmarks/paper_study.py) for the comparison."""
    lv = [v for v in s["optimal_level"] if v >= 0]
    lr = np.array([v for v in s["layer_remaining"] if v is not None], float)
    ic = np.array([v for v in s["input_connections"] if v is not None], float)
    names = s["input_names"]
    col = {
        "networks": f"{s['networks_done']} of {s['networks']}"
        + ("" if s.get("complete") else " (in progress)"),
        "rows": f"{s['rows_train']:,} train ({s['split']} split decides)",
        "dense": s["summary"]["median_dense_loss"],
        "share93": f"{s['summary']['share_optimal_ge_0.93']:.2f}",
        "share95": f"{s['summary']['share_optimal_ge_0.95']:.2f}",
        "median_opt": s["summary"]["median_optimal_sparsity"],
        "levels": ", ".join(f"{k}: {c}" for k, c in s["summary"]["optimal_count_by_level"].items() if c)
        or "-",
        "never": s["summary"]["never_under_threshold"],
        "table1": " / ".join(f"{v:.0f}" for v in lr.mean(axis=0)) if len(lr) else "-",
        "table1_var": " / ".join(f"{v:.2g}" for v in lr.var(axis=0)) if len(lr) else "-",
        "ghosts": int(np.median(s["ghost_returns"])) if s.get("ghost_returns") else "-",
        "wall": f"{np.nanmedian(s['batch_wall_s']):.0f} s per batch of {s['parallel']}",
        "parallel": str(s["parallel"]),
    }
    for key in ("test", "fresh"):  # the committed optimal networks on rows never trained on
        ev = s.get(key)
        col[key] = (f"median {ev['median_loss']:.3g}, max {ev['max_loss']:.3g} ({ev['rows']:,} rows of "
                    f"{ev['file']})") if ev else "-"
    if len(ic):
        cut = {n: int((ic[:, j] == 0).sum()) for j, n in enumerate(names)}
        col["inputs"] = ", ".join(f"{n} in {c}" for n, c in cut.items() if c) or "none"
    else:
        col["inputs"] = "-"
    col["opt_n"] = len(lv)
    return col


def _paper_study_section(doc: _Doc, res: Path) -> None:
    """The paper-scale study (issue 10): each protocol's JSON beside the paper's numbers."""
    found = [(name, res / f) for name, f in _STUDY_FILES if (res / f).exists()]
    if not found:
        return
    cols = {name: _study_column(json.loads(p.read_text())) for name, p in found}
    doc.h(2, "The paper-scale pruning study beside the paper")
    doc.p("Sources: " + "; ".join(f"{p} (protocol `{n}`)" for n, p in found) + ", written by "
          "`python -m benchmarks.paper_study` (the exact commands are in each file).  The paper: "
          "Zahn et al. 2022, 1320 networks, about 8 M training rows, optimality judged on the training loss.")
    t1 = " / ".join(str(v) for v in PAPER["table1_mean_remaining"])
    t1v = " / ".join(str(v) for v in PAPER["table1_variance"])
    n_p = PAPER["n_networks"]
    spec = [
        ("networks", "networks", str(PAPER["n_networks"])),
        ("training rows", "rows", "~8 M (train split)"),
        ("median dense loss", "dense", PAPER["median_dense_loss"]),
        ("share optimally sparse at >= 0.93", "share93", f"{PAPER['optimal_at_93'] / n_p:.2f}"),
        ("share optimally sparse at >= 0.95", "share95", f"{PAPER['optimal_at_95'] / n_p:.4f}"),
        ("median optimal sparsity", "median_opt", PAPER["optimal_sparsity"]),
        ("optimally sparse, by level", "levels",
         f"0.93: {PAPER['optimal_at_93']}, 0.95: {PAPER['optimal_at_95']}"),
        ("never under 1e-3", "never", "not stated (about 30 % broke down before 0.93)"),
        ("weights left per matrix at the optimum (mean)", "table1", t1),
        ("variance of those counts", "table1_var", t1v),
        ("inputs with no connection left", "inputs", f"thetadot_i ({PAPER['pruned_inputs']['thetadot_i']})"),
        ("ghost returns per network (median)", "ghosts", "not reported (their masks allow them)"),
        ("networks trained together (P; the joint stop watches their mean loss)", "parallel", "400"),
        ("optimal networks on held-out test rows", "test", "not reported"),
        ("optimal networks on fresh rows (a seed never used)", "fresh", "not reported"),
        ("wall time", "wall", "not reported"),
    ]
    names = [n for n, _ in found]
    doc.table(["figure", *[f"ours, `{n}`" for n in names], "paper"],
              [[label, *[cols[n][key] for n in names], paper] for label, key, paper in spec])
    doc.p("Why the numbers differ.  The dense loss: the paper's early stop (windows of 500 batches, ratio "
          "1.01) ends the dense phase after about 12,000 batches (1.5 M samples, a fifth of an epoch) "
          "while the loss is still falling, so our paper-protocol networks start pruning from a dense "
          "loss above the paper's median; pruning and retraining then lower it.  The sharp limit at 0.93: "
          "the 16 x 7 output matrix has 112 weights, and layer-wise pruning keeps 7 of them at 0.93 and 6 "
          "at 0.94 (the authors' count int(cN)+1), so at 0.94 one of the 7 outputs loses its last "
          "connection and its loss jumps.  This, not the capacity of the big layers, sets the paper's "
          "optimum (docs/networks_and_pruning.md).  Under `paper` the networks trained together stop "
          "together, on their mean loss, and share the 1/P gradient scale: the authors trained P = 400 at a "
          "time on a GPU, our CPU study 4, so the dense phase can end at another batch than theirs.")


def _one_stroke_section(doc: _Doc, res: Path) -> None:
    """The one-stroke diagnosis (issue 11): the one-stroke scheme with the exact optimizer and with
    the inverse network, next to the MPC and the policy, from one_stroke.json
    (``python -m benchmarks.one_stroke``)."""
    jp = res / "one_stroke.json"
    if not jp.exists():
        return
    s = json.loads(jp.read_text())
    doc.h(2, "Why the one-stroke inverse map is not a controller")
    net = s.get("network") or {}
    doc.p(
        f"Source: {jp}, from `{s.get('command', '?')}`.  Flower task of {s.get('duration_s')} s "
        "(zero phases), "
        "nominal plant.  The one-stroke scheme asks, every stroke, for the constant controls that bring the "
        "moth from its state to the flower's position one stroke ahead (four target coordinates, three "
        "controls): with the exact optimizer (`solve_inverse`) as with the inverse network"
        + (f" ({net.get('label')}, from {net.get('demo')})" if net else "")
        + ".  A run stops where the moth leaves the divergence limits "
        f"({s.get('divergence_limits')}); its RMS figures cover the flight up to there.  Even the exact "
        "optimizer diverges: the scheme, not the network, is the problem; what flies is a policy over a "
        "horizon (the MPC, and the pruned network that imitates it)."
    )
    rows = []
    for r in s["runs"]:
        oc = r.get("inverse_outcomes")
        rows.append([r["row"], f"yes, at {r['diverged_at_s']:.2f} s" if r["diverged"] else "no",
                     r["strokes_flown"], r["rms_y_cm"], r["rms_theta_rad"], r["stroke_time_median_s"],
                     ", ".join(f"{k} {v}" for k, v in oc.items()) if oc else "-"])
    doc.table(["controller", "diverged", "strokes flown", "rms y [cm]", "rms theta [rad]",
               "compute per stroke [s]", "inverse outcomes"], rows)


def _stages_section(doc: _Doc, res: Path) -> None:
    """What was actually run: the settings recorded with each stage's outputs (demo's stages.json)."""
    sp = res / "stages.json"
    if not sp.exists():
        return
    st = json.loads(sp.read_text())
    doc.h(2, "How these results were made")
    doc.p(f"From {sp}: the settings each stage's outputs were made with, and when it last ran "
          "(a stage is reused only while its settings and those of the stages it reads are unchanged).")
    doc.table(["stage", "settings", "last run (UTC)"],
              [[k, ", ".join(f"{a}={b}" for a, b in v.get("settings", {}).items()) or "-",
                v.get("run_at", "-")] for k, v in st.items()])


def build_report(results_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None, *,
                 progress: bool = False) -> Path:
    """Write OUT/index.md, OUT/index.html and OUT/figures/*.png from RESULTS_DIR; returns index.html.

    progress: show progress on stderr (a bar on a terminal, plain lines otherwise), one unit per
    section."""
    res = Path(results_dir)
    if not res.is_dir():
        raise FileNotFoundError(f"no such results folder: {res}")
    expected = ("montecarlo/analysis.json", "compare.json", "closed_loop.json", "policy.json",
                "one_stroke.json", *(f for _, f in _STUDY_FILES))
    usable = [p for p in expected if (res / p).exists()]
    if not usable:
        hint = ""
        if list(res.glob("batch_*.h5")):
            hint = (f"  {res} looks like a `moth-ocp montecarlo --out` folder: run `moth-ocp analyze {res}` "
                    "for its summary, or pass the folder that holds it as montecarlo/.")
        raise FileNotFoundError(
            f"{res} is not a results folder: expected montecarlo/analysis.json (with montecarlo/batch_*.h5), "
            f"compare.json, closed_loop.json (as `moth-ocp demo --out DIR` writes them) policy.json "
            f"(`python -m benchmarks.policy`) or one_stroke.json (`python -m benchmarks.one_stroke`); "
            f"found none.{hint}")
    out = Path(out_dir) if out_dir else res / "report"
    fig = out / "figures"
    fig.mkdir(parents=True, exist_ok=True)
    cp = res / "commands.json"
    cmds = json.loads(cp.read_text()) if cp.exists() else {}
    doc = _Doc()
    doc.h(1, "moth_ocp: sparse networks versus the optimizer")
    doc.p(f"Built by `moth-ocp report {res}` from the results files in {res}.")
    from .._util import progress_bar

    _stages_section(doc, res)
    with progress_bar(5, "report", "section", quiet=not progress) as bar:
        m = _montecarlo_section(doc, res, fig, cmds)
        bar.update(1)
        c = _compare_section(doc, res, fig, cmds)
        bar.update(1)
        _closed_loop_section(doc, res, fig, cmds)
        bar.update(1)
        _one_stroke_section(doc, res)
        bar.update(1)
        _policy_section(doc, res)
        _paper_study_section(doc, res)
        bar.update(1)
    doc.h(2, "Our numbers beside the paper's")
    rows = [["median dense loss", m.get("median_dense_loss"), PAPER_NUMBERS["median_dense_loss"]]]
    if m:
        sp, counts = m["sparsity"], m["counts"]
        i93 = int(np.argmin(np.abs(sp - 0.93)))
        best = int(np.argmax(counts)) if counts.sum() else None
        rows.append(
            [
                f"optimally sparse at {sp[i93]:.2f}",
                f"{int(counts[i93])} / {m['n_networks']}",
                PAPER_NUMBERS["optimal_at_93"],
            ]
        )
        rows.append(
            [
                "most common optimal sparsity",
                f"{sp[best]:.2f} ({int(counts[best])})" if best is not None else "none under threshold",
                "0.93 (858)",
            ]
        )
        rows.append(
            [
                f"fraction kept per layer ({m['rows_note']})",
                ", ".join(f"{v:.3f}" for v in m["layer_fraction"]),
                "0.07 each",
            ]
        )
        rows.append(
            [
                "inputs pruned away completely",
                ", ".join(m["fully_pruned"]) or "none",
                PAPER_NUMBERS["pruned_input"],
            ]
        )
        rows.append(
            [
                "median connections of thetadot_i / phidot_i",
                f"{m['median_conn'].get('thetadot_i', '-')} / {m['median_conn'].get('phidot_i', '-')}",
                "0 / 0-2",
            ]
        )
    if c.get("latency"):
        s = c["latency"]["summary"]
        rows.append(["pruned single query [s]", s["sparse_single_query_s"], "target 2e-6 (not in the paper)"])
        rows.append(
            ["pruned batched [queries/s]", s["sparse_batched_queries_per_s"], "target 1e7 (not in the paper)"]
        )
    doc.table(["quantity", "ours", "paper (Zahn et al. 2022)"], rows)
    (out / "index.md").write_text(doc.markdown())
    (out / "index.html").write_text(doc.html("moth_ocp report"))
    return out / "index.html"
