"""Why the paper's one-stroke inverse map is not a controller (issue 11, point 5): the one-stroke
scheme - each stroke, the controls that bring the moth from its state to the flower's position one
stroke ahead - flown with the exact optimizer (:func:`moth_ocp.ocp.solve_inverse`) and with the
inverse network, next to the Ipopt MPC and the pruned policy network, on the same flower task.

    python -m benchmarks.one_stroke [--duration 2.0] [--demo DIR] [--policy FILE]
        [--out benchmarks/results/one_stroke.json]

``--demo DIR``: a ``moth-ocp demo --out DIR`` folder; its inverse network (the chosen sparsity level
of montecarlo/batch_00000.h5, as the demo's closed-loop stage uses it) flies the one-stroke scheme
with state feedback.  Without it that row is left out.  The flower task has zero phases (the report's
task); every run stops where the moth leaves the divergence limits
(:data:`moth_ocp.policy.DIVERGENCE_LIMITS`),
so the RMS figures of a diverged run cover its flight up to there.  The report reads the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


class OneStrokeInverse:
    """The exact optimizer in the one-stroke scheme: each stroke, ``solve_inverse(x, goal position
    one stroke ahead)`` -> constant controls (F, alpha, tau) for that stroke.  The Controller
    protocol (``H`` = 1 with ``horizon_time`` = one stroke)."""

    def __init__(self) -> None:
        from moth_ocp.control import PredictionModel

        self.model = PredictionModel()
        self.period = self.model.params.dt
        self.H = 1
        self.horizon_time = self.period
        self.label = "exact optimizer, one stroke"
        self.reset()

    def reset(self) -> None:
        self.last_solve_time = 0.0
        self.last_status = ""
        self.outcomes: list[str] = []

    def step(self, x, t, goal) -> np.ndarray:
        from moth_ocp.ocp import solve_inverse

        t0 = time.perf_counter()
        x = np.asarray(x, np.float64)
        g = np.asarray(goal, np.float64).reshape(-1, 8)[-1]
        # absolute goal angles nearest to the current ones (the inverse takes absolute angles)
        th = x[4] + math.remainder(g[4] - x[4], 2 * math.pi)
        ph = x[6] + math.remainder(g[6] - x[6], 2 * math.pi)
        r = solve_inverse(x, np.array([g[0], g[2], th, ph]), workers=1)
        self.outcomes.append(str(r.outcome[0]))
        self.last_status = str(r.outcome[0])
        self.last_solve_time = time.perf_counter() - t0
        return np.asarray(r.controls[0], np.float64)


def _run(name: str, ctl, duration: float) -> dict:
    from moth_ocp import control, policy

    task = control.flower_task(duration=duration)
    t0 = time.perf_counter()
    _, s = policy.fly(task, ctl, control.PlantSimulator())
    s.update(row=name, wall_s=time.perf_counter() - t0)
    if isinstance(ctl, OneStrokeInverse):
        s["inverse_outcomes"] = {o: ctl.outcomes.count(o) for o in sorted(set(ctl.outcomes))}
    print(f"{name}: rms y {s['rms_y_cm']:.4g} cm, diverged {s['diverged']} at {s['diverged_at_s']}, "
          f"{s['stroke_time_median_s']:.3g} s/stroke", file=sys.stderr, flush=True)
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="s of flower task (zero phases)")
    ap.add_argument("--demo", default=None, help="a `moth-ocp demo --out DIR` folder (its inverse network)")
    ap.add_argument("--policy", default="benchmarks/results/policy/flower_policy.npz")
    ap.add_argument("--out", default="benchmarks/results/one_stroke.json")
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from moth_ocp import control, policy

    t0 = time.perf_counter()
    rows = [_run("exact optimizer, one stroke", OneStrokeInverse(), a.duration)]
    network = None
    if a.demo:
        from moth_ocp.study import NetworkController, sparse_predictor

        demo = Path(a.demo)
        level = json.loads((demo / "compare.json").read_text())["chosen_level"]["level"]
        predict, x_range, label = sparse_predictor(demo / "montecarlo" / "batch_00000.h5", level, 0)
        cmds = demo / "commands.json"
        network = {"demo": str(demo), "label": label, "level": level,
                   "commands": json.loads(cmds.read_text()) if cmds.exists() else None}
        ctl = NetworkController(predict, x_range=x_range, label=label)
        rows.append(_run("inverse network, one stroke", ctl, a.duration))
    rows.append(_run("Ipopt MPC (horizon 4)", control.MPCController(), a.duration))
    rows.append(_run("pruned policy network", policy.PolicyController(a.policy), a.duration))
    out = {"issue": 11, "what": "the one-stroke scheme (exact optimizer, inverse network) vs the MPC and the "
                               "pruned policy, flower task with zero phases, nominal plant",
           "duration_s": a.duration, "policy": a.policy, "network": network,
           "divergence_limits": policy.DIVERGENCE_LIMITS,
           "command": "python -m benchmarks.one_stroke " + " ".join(sys.argv[1:] if argv is None else argv),
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                       "note": "2 cores shared with other jobs: timings are upper bounds"},
           "made_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "wall_s": time.perf_counter() - t0, "runs": rows}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1, default=float) + "\n")
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
