"""`moth-ocp demo`: the whole pipeline on a small embedded default, then the report.

Stages (each writes under --out and records its command in OUT/commands.json):
  1. generate    OUT/dataset.h5                      (`moth-ocp generate`)
  2. montecarlo  OUT/montecarlo/batch_*.h5           (`moth-ocp montecarlo`: train and prune)
  3. analyze     OUT/montecarlo/analysis.json        (`moth-ocp analyze`: the paper's absolute 1e-3; when
                 no network is optimally sparse at it, as at demo size, `--relative-threshold 1.27`,
                 the paper's ratio of threshold to median dense loss, 1e-3 / 7.9e-4)
  4. compare     OUT/compare.json                    (network vs optimizer: accuracy, latency, warm start)
  5. closed loop OUT/closed_loop.json, .npz          (network vs MPC vs sampler, flower and hover)
  6. report      OUT/report/index.md, index.html     (`moth-ocp report OUT`)
OUT/stages.json records the settings behind each stage's outputs.  A rerun reuses a stage only when
its outputs exist and its settings (and those of the stages it reads) are unchanged; otherwise it
says what differs and reruns the stage (with --no-rerun: stops instead).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_output", help="output folder (default demo_output)")
    p.add_argument("--n", type=int, default=40000, help="trajectories to generate (default 40000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the dataset and of the networks")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--networks", type=int, default=9, help="Monte Carlo networks (default 9, the grid)")
    p.add_argument("--hidden", default="64,64,64,16",
                   help="hidden widths (default 64,64,64,16; the paper's 400,400,400,16 needs hours here)")
    p.add_argument("--max-epochs", type=int, default=40, help="cap on dense epochs (default 40)")
    p.add_argument("--max-batch", type=int, default=100_000, help="largest latency batch (default 100000)")
    p.add_argument("--n-physical", type=int, default=200, help="test rows re-simulated per network")
    p.add_argument("--n-optimizer", type=int, default=20, help="test rows solved by the optimizer")
    p.add_argument("--flower-duration", type=float, default=1.0, help="closed-loop flower run, s")
    p.add_argument("--hover-duration", type=float, default=0.4, help="closed-loop hover run, s")
    p.add_argument("--sampler-samples", type=int, default=1000, help="sampler draws per decision")
    p.add_argument("--no-rerun", action="store_true",
                   help="stop, instead of rerunning, when a stage's outputs come from other settings")
    p.add_argument("--quiet", action="store_true", help="no progress bars or periodic progress lines")


def _record(out: Path, key: str, argv: list[str]) -> None:
    from .._util import write_text_atomic  # (imports numpy: not at the parser's load)

    path = out / "commands.json"
    doc = json.loads(path.read_text()) if path.exists() else {}
    doc[key] = " ".join(argv)
    write_text_atomic(path, json.dumps(doc, indent=1))


def _write_json(path: Path, doc: dict) -> None:
    from .._util import write_text_atomic

    write_text_atomic(path, json.dumps(doc, indent=1, default=float))


ABSOLUTE_THRESHOLD = 1e-3  # the paper's (nets.PAPER["threshold"]; nets is not imported by the parser)
PAPER_RELATIVE_THRESHOLD = 1.27  # nets.PAPER_RELATIVE_THRESHOLD: 1e-3 / 7.9e-4 (checked in the tests)
RELATIVE_REASON = ("at demo size (40k rows, small networks) the absolute 1e-3 of the paper is out of "
                   "reach: no network is under it at any pruned level; the paper's ratio of threshold "
                   "to median dense loss, 1e-3 / 7.9e-4 = 1.27, is used instead")


def headline(a: dict) -> str:
    """One line: how many networks are optimally sparse, their median optimal sparsity, the threshold."""
    import statistics

    sp = a["sparsity"]
    lv = [v for v in a["optimal_level"].values() if v >= 0]
    rule = (f"{a['relative_threshold']:g} x median dense loss {a['median_dense_loss']:.3g}"
            if a.get("threshold_rule", "absolute") != "absolute" else "absolute, the paper's")
    where = f"threshold {a['threshold']:.3g} ({rule}) on the {a['split']} loss"
    if not lv:
        return f"0 of {a['n_networks']} networks optimally sparse at {where}"
    med = statistics.median(sp[v] for v in lv)
    return (f"{len(lv)} of {a['n_networks']} networks optimally sparse; median optimal sparsity "
            f"{med:.2f} at {where}")


def stage_settings(args: argparse.Namespace) -> dict[str, dict]:
    """The settings each stage's outputs depend on (--workers and --out do not change results)."""
    from .._version import __version__

    return {
        "generate": {"n": args.n, "seed": args.seed, "version": __version__},
        "montecarlo": {"hidden": args.hidden, "networks": args.networks, "max_epochs": args.max_epochs,
                       "seed": args.seed},
        "analyze": {"threshold": ABSOLUTE_THRESHOLD, "relative_fallback": PAPER_RELATIVE_THRESHOLD},
        "compare": {"n_physical": args.n_physical, "n_optimizer": args.n_optimizer,
                    "max_batch": args.max_batch},
        "closed_loop": {"flower_duration": args.flower_duration, "hover_duration": args.hover_duration,
                        "sampler_samples": args.sampler_samples},
    }


UPSTREAM = {"generate": (), "montecarlo": ("generate",), "analyze": ("montecarlo",),
            "compare": ("generate", "montecarlo", "analyze"), "closed_loop": ("compare",)}


def run(args: argparse.Namespace) -> int:
    from . import main as cli
    from ._stages import StageLedger, StaleStageError

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    times: dict[str, float] = {}
    ds = out / "dataset.h5"
    mc = out / "montecarlo"
    cpath = out / "compare.json"
    lpath = out / "closed_loop.json"
    workers = str(args.workers or os.cpu_count() or 1)
    ledger = StageLedger(out, rerun=not args.no_rerun)
    settings = stage_settings(args)
    outputs = {"generate": [ds], "montecarlo": [mc], "analyze": [mc / "analysis.json"],
               "compare": [cpath, out / "predictions.npz"],
               "closed_loop": [lpath, out / "closed_loop.npz"]}
    quiet = ["--quiet"] if args.quiet else []
    demo_cmd = "moth-ocp demo " + " ".join(sys.argv[2:]) if len(sys.argv) > 1 and sys.argv[1] == "demo" \
        else f"moth-ocp demo --out {args.out}"

    def stage(name, what, runner):
        t0 = time.perf_counter()
        try:
            reuse = ledger.check(name, settings[name], outputs[name], UPSTREAM[name])
        except StaleStageError as e:
            raise SystemExit(f"moth-ocp demo: {e}") from None
        if reuse:
            print(f"[{name}] reused: outputs exist from the same settings")
        else:
            print(f"[{name}] {what}", flush=True)
            runner()
        ledger.record(name, settings[name], UPSTREAM[name], ran=not reuse, command=what)
        _record(out, name, [what] if what.startswith("moth-ocp") else [f"{demo_cmd}  (stage {name}: {what})"])
        times[name] = time.perf_counter() - t0

    def cli_stage(name, argv):
        def go():
            extra = ["--overwrite"] if name == "generate" and name in ledger.stale else []
            rc = cli([*argv, *extra])
            if rc:
                raise RuntimeError(f"stage {name} failed (exit {rc})")

        stage(name, "moth-ocp " + " ".join(argv), go)

    cli_stage("generate", ["generate", "--out", str(ds), "--n", str(args.n), "--seed", str(args.seed),
                           "--workers", workers, *quiet])
    cli_stage("montecarlo", ["montecarlo", "--data", str(ds), "--hidden", args.hidden, "--networks",
                             str(args.networks), "--parallel", str(args.networks), "--max-epochs",
                             str(args.max_epochs), "--seed", str(args.seed), "--out", str(mc), *quiet])
    apath = mc / "analysis.json"

    def do_analyze():
        base = ["analyze", str(mc), "--threshold", f"{ABSOLUTE_THRESHOLD:g}", "--out", str(apath)]
        if cli(base):
            raise RuntimeError("stage analyze failed")
        a = json.loads(apath.read_text())
        if a["never_under_threshold"] < a["n_networks"]:
            a["threshold_reason"] = "the paper's absolute threshold"
        else:
            print(f"[analyze] no network is under the absolute {ABSOLUTE_THRESHOLD:g}: using "
                  f"--relative-threshold {PAPER_RELATIVE_THRESHOLD:g} (the paper's ratio)", flush=True)
            argv = [*base, "--relative-threshold", f"{PAPER_RELATIVE_THRESHOLD:g}"]
            if cli(argv):
                raise RuntimeError("stage analyze failed")
            a = json.loads(apath.read_text())
            a["threshold_reason"] = RELATIVE_REASON
            a["absolute_threshold_result"] = {"threshold": ABSOLUTE_THRESHOLD, "optimally_sparse": 0}
            base = argv
        a["command"] = "moth-ocp " + " ".join(base)
        _write_json(apath, a)

    stage("analyze", f"moth-ocp analyze {mc} --threshold {ABSOLUTE_THRESHOLD:g}  (then "
          f"--relative-threshold {PAPER_RELATIVE_THRESHOLD:g} if no network is under it)", do_analyze)
    a_doc = json.loads(apath.read_text())
    _record(out, "analyze", [a_doc.get("command", f"moth-ocp analyze {mc}")])

    def do_compare():
        import importlib.util

        from ..study import CompareConfig, compare

        if importlib.util.find_spec("torch") is None:
            print("[compare] torch is not installed: the torch latency columns are skipped "
                  "(pip install 'moth-ocp[torch]' adds them)", flush=True)

        cfg = CompareConfig(n_physical=args.n_physical, n_optimizer=args.n_optimizer,
                            batch_sizes=tuple(sorted({1, 128, 10_000, args.max_batch})),
                            montecarlo=str(mc), min_time=0.2,
                            threshold=json.loads(apath.read_text())["threshold"])
        res = compare(ds, mc / "batch_00000.h5", cfg, command=f"{demo_cmd}  (stage compare)",
                      predictions_path=out / "predictions.npz", log=print)
        _write_json(cpath, res)

    stage("compare", "network vs optimizer: moth_ocp.study.compare", do_compare)

    def do_closed_loop():
        import numpy as np

        from ..study import ClosedLoopConfig, run_closed_loop_study, sparse_predictor

        res = json.loads(cpath.read_text())
        level = res["chosen_level"]["level"]
        predict, x_range, label = sparse_predictor(mc / "batch_00000.h5", level, 0)
        print(f"[closed_loop] {label} vs MPC vs sampler", flush=True)
        cl = ClosedLoopConfig(flower_duration=args.flower_duration, hover_duration=args.hover_duration,
                              sampler_samples=args.sampler_samples)
        summary, arrays = run_closed_loop_study(predict, cl, x_range=x_range, label=label, log=print)
        summary["command"] = f"{demo_cmd}  (stage closed loop: moth_ocp.study.run_closed_loop_study)"
        np.savez_compressed(out / "closed_loop.npz", **arrays)
        _write_json(lpath, summary)

    stage("closed_loop", "network vs MPC vs sampler: moth_ocp.study.run_closed_loop_study", do_closed_loop)

    t0 = time.perf_counter()
    rep = out / "report"
    rc = cli(["report", str(out), "--out", str(rep), *quiet])
    times["report"] = time.perf_counter() - t0
    _record(out, "report", ["moth-ocp", "report", str(out), "--out", str(rep)])
    times["total"] = time.perf_counter() - t_all
    _write_json(out / "timings.json", times)
    ran = [k for k, v in ledger.ran.items() if v]
    reused = [k for k, v in ledger.ran.items() if not v]
    print("stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in times.items()))
    print(f"ran: {', '.join(ran) or 'none'}; reused (same settings): {', '.join(reused) or 'none'}")
    print(f"report: {rep / 'index.html'} (and index.md)")
    print(headline(json.loads(apath.read_text())))
    return rc
