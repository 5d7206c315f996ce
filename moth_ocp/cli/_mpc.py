"""`moth-ocp mpc`: closed-loop control of the moth (Ipopt MPC, real-time-iteration MPC, the authors'
sampling controller or a stored policy network, ``--controller network --network FILE``).

Writes the closed-loop trajectory, controls, goal, tracking error and per-stroke solve times to
HDF5, and a PNG of target vs moth.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=("flower", "hover"), default="flower")
    parser.add_argument("--controller", choices=("mpc", "rti", "sampling", "network"), default="mpc",
                        help="mpc: converged Ipopt MPC; rti: real-time iteration (one SQP step per stroke); "
                             "sampling: the authors' sampling controller; network: a stored policy network")
    parser.add_argument("--qp-solver", default="daqp", help="CasADi conic plugin of the RTI QP (rti)")
    parser.add_argument("--network", default=None,
                        help="policy network file (.npz of 'moth-ocp policy build'; --controller network)")
    parser.add_argument("--phase-seed", type=int, default=None,
                        help="flower: draw the phases of its 11 sines uniformly in [0, 2 pi) with this seed "
                             "(default: zero phases); the moth starts at rest at the flower at t = 0")
    parser.add_argument("--summary-json", default=None,
                        help="write the run's summary (RMS errors, from 1 s on too, compute per stroke, "
                             "diverged) to this JSON file")
    parser.add_argument("--strokes", type=int, default=None, help="wing strokes (default: whole task)")
    parser.add_argument("--duration", type=float, default=10.0, help="task length, s (flower)")
    parser.add_argument("--horizon", type=int, default=4, help="MPC horizon, strokes")
    parser.add_argument("--samples", type=int, default=2500, help="samples per decision (sampling)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mass-factor", type=float, default=1.0,
                        help="plant densities times this factor (model mismatch: a heavier moth)")
    parser.add_argument("--noise", type=float, default=0.0,
                        help="state noise std per period, times (1e-3 cm, 1e-1 cm/s, 1e-3 rad, 1e-1 rad/s)")
    parser.add_argument("-o", "--output", default="mpc.h5", help="output HDF5 (the PNG goes next to it)")


def run(args: argparse.Namespace) -> int:
    import h5py
    import numpy as np

    from .. import control as mpc
    from ..model import MothParams
    from ..policy import NOISE_UNIT, PolicyController, fly, plant_params

    if args.phase_seed is not None and args.task != "flower":
        raise ValueError("--phase-seed applies to --task flower only")
    if args.controller == "network" and not args.network:
        raise ValueError("--controller network needs --network FILE (a policy of 'moth-ocp policy build')")
    if args.network and args.controller != "network":
        raise ValueError("--network is used with --controller network only")
    if args.task == "flower":
        task = mpc.flower_task(duration=args.duration, phase_seed=args.phase_seed)
    else:
        task = mpc.hover_task(point=(1.0, 1.0), duration=args.duration)
    model = mpc.PredictionModel()
    if args.controller == "mpc":
        ctrl = mpc.MPCController(model, mpc.MPCSettings(horizon=args.horizon))
    elif args.controller == "network":
        ctrl = PolicyController(args.network)
    elif args.controller == "rti":
        ctrl = mpc.RTIController(model, mpc.RTISettings(mpc=mpc.MPCSettings(horizon=args.horizon),
                                                        qp_solver=args.qp_solver))
    else:
        ctrl = mpc.SamplingController(model, mpc.SamplingSettings(n_samples=args.samples, seed=args.seed))
    if args.mass_factor <= 0:
        raise ValueError(f"--mass-factor must be > 0, got {args.mass_factor}")
    plant = plant_params(args.mass_factor) if args.mass_factor != 1.0 else MothParams()
    noise = tuple(args.noise * s for s in NOISE_UNIT)
    sim = mpc.PlantSimulator(mpc.SimulatorSettings(params=plant, noise_std=noise, seed=args.seed))
    res, summary = fly(task, ctrl, sim, strokes=args.strokes)
    summary.update(task=args.task, phase_seed=args.phase_seed, mass_factor=args.mass_factor, noise=args.noise,
                   seed=args.seed, duration_s=float(res.t[-1]), network=args.network)
    if args.summary_json:
        import json

        from .._util import atomic_write

        atomic_write(args.summary_json, lambda fh: fh.write((json.dumps(summary, indent=1) + "\n").encode()))
    with h5py.File(args.output, "w") as f:
        for name in ("t", "x", "u", "goal", "solve_time", "stroke_time"):
            f[name] = getattr(res, name)
        f["tracking_error"] = res.x - res.goal
        f["status"] = np.array([s.encode() for s in res.status], dtype="S40")
        for k, v in summary.items():
            if isinstance(v, (bool, int, float, str)):
                f.attrs[k] = v
        f.attrs["task"] = args.task
    png = args.output.rsplit(".", 1)[0] + ".png"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for a, (i, name, unit) in zip(ax, ((2, "y", "cm"), (0, "x", "cm"), (4, "theta", "rad")), strict=True):
        a.plot(res.t, res.goal[:, i], "k--", label="target")
        a.plot(res.t, res.x[:, i], label="moth")
        a.set_ylabel(f"{name} [{unit}]")
    ax[0].legend()
    ax[-1].set_xlabel("t [s]")
    ax[0].set_title(f"{args.task}: {res.controller}")
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    s = summary
    print(f"{res.controller} on {args.task}: RMS y {s['rms_y_cm']:.4f} cm, x {s['rms_x_cm']:.4f} cm, "
          f"theta {s['rms_theta_rad']:.4f} rad; compute per stroke median "
          f"{s['stroke_time_median_s'] * 1e3:.1f} ms"
          f"{'; DIVERGED at ' + format(s['diverged_at_s'], '.2f') + ' s' if s['diverged'] else ''}"
          f" -> {args.output}, {png}")
    return 0
