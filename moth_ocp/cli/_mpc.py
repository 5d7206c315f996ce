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
                        help="policy network file (.npz of 'moth-ocp policy build'; --controller network; "
                             "default: none)")
    parser.add_argument("--phase-seed", type=int, default=None,
                        help="flower: draw the phases of its 11 sines uniformly in [0, 2 pi) with this seed "
                             "(default: zero phases); the moth starts at rest at the flower at t = 0")
    parser.add_argument("--summary-json", default=None,
                        help="write the run's summary (RMS errors, from 1 s on too, compute per stroke, "
                             "diverged) to this JSON file (default: none)")
    parser.add_argument("--strokes", type=int, default=None, help="wing strokes (default: whole task)")
    parser.add_argument("--duration", type=float, default=None,
                        help="task length, s (default: the task's, flower 10 s, hover 0.5 s)")
    parser.add_argument("--point", default="0,0", metavar="X,Y",
                        help="hover target, cm (the demo's closed-loop study uses the same)")
    parser.add_argument("--horizon", type=int, default=4, help="MPC horizon, strokes")
    parser.add_argument("--samples", type=int, default=2500, help="samples per decision (sampling)")
    parser.add_argument("--seed", type=int, default=0, help="sampler and plant-noise seed")
    parser.add_argument("--mass-factor", type=float, default=1.0,
                        help="plant densities times this factor (model mismatch: a heavier moth)")
    parser.add_argument("--noise", type=float, default=0.0,
                        help="state noise std per period, times (1e-3 cm, 1e-1 cm/s, 1e-3 rad, 1e-1 rad/s)")
    parser.add_argument("-o", "--out", "--output", dest="output", default="mpc.h5",
                        help="output HDF5 (the PNG goes next to it)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress (a bar on a terminal, a line every 10 s or 10%% otherwise)")


def run(args: argparse.Namespace) -> int:
    import os

    from .. import control as mpc
    from .._util import progress_bar
    from ..model import MothParams
    from ..policy import NOISE_UNIT, PolicyController, fly, plant_params
    from ._closed_loop_file import write_closed_loop

    if args.phase_seed is not None and args.task != "flower":
        raise ValueError("--phase-seed applies to --task flower only")
    if args.controller == "network" and not args.network:
        raise ValueError("--controller network needs --network FILE (a policy of 'moth-ocp policy build')")
    if args.network and args.controller != "network":
        raise ValueError("--network is used with --controller network only")
    if os.path.exists(args.output) and not args.overwrite:  # before the run, not after it
        raise FileExistsError(f"output {args.output} already exists; pass --overwrite to replace it")
    try:
        point = tuple(float(v) for v in args.point.split(","))
    except ValueError:
        raise ValueError(f"--point: expected X,Y in cm, got {args.point!r}") from None
    if len(point) != 2:
        raise ValueError(f"--point: expected X,Y in cm, got {args.point!r}")
    dur = {} if args.duration is None else {"duration": args.duration}
    if args.task == "flower":
        task = mpc.flower_task(phase_seed=args.phase_seed, **dur)
    else:
        task = mpc.hover_task(point=point, **dur)
    model = mpc.PredictionModel()
    ctrl: mpc.Controller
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
    bar = None

    def progress(k, K):
        nonlocal bar
        if bar is None:
            bar = progress_bar(K, f"{args.controller} on {args.task}", "decision", quiet=args.quiet)
        bar.update(1)

    try:
        res, summary = fly(task, ctrl, sim, strokes=args.strokes, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    summary.update(task=args.task, phase_seed=args.phase_seed, mass_factor=args.mass_factor, noise=args.noise,
                   seed=args.seed, duration_s=float(res.t[-1]), network=args.network)
    if args.summary_json:
        import json

        from .._util import atomic_write

        atomic_write(args.summary_json, lambda fh: fh.write((json.dumps(summary, indent=1) + "\n").encode()))
    settings = {"task": args.task, "controller": args.controller, "strokes": args.strokes,
                "duration_s": task.duration, "point_cm": list(point) if args.task == "hover" else None,
                "phase_seed": args.phase_seed, "network": args.network, "qp_solver": args.qp_solver,
                "horizon_strokes": args.horizon, "samples": args.samples, "seed": args.seed,
                "mass_factor": args.mass_factor, "noise": args.noise, "noise_std": list(noise),
                "diverged": bool(summary.get("diverged", False))}
    write_closed_loop(args.output, res, params=plant, settings=settings, overwrite=args.overwrite)
    png = args.output.rsplit(".", 1)[0] + ".png"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..model import CONTROL_NAMES, CONTROL_UNITS

    fig, ax = plt.subplots(6, 1, figsize=(8, 11), sharex=True)
    for a, (i, name, unit) in zip(ax, ((2, "y", "cm"), (0, "x", "cm"), (4, "theta", "rad")), strict=False):
        a.plot(res.t, res.goal[:, i], "k--", label="target")
        a.plot(res.t, res.x[:, i], label="moth")
        a.set_ylabel(f"{name} [{unit}]")
    for j, a in enumerate(ax[3:]):
        a.step(res.t[:-1], res.u[:, j], where="post", color="C2")
        a.set_ylabel(f"{CONTROL_NAMES[j]} [{CONTROL_UNITS[j]}]")
    ax[0].legend()
    ax[-1].set_xlabel("t [s]")
    ax[0].set_title(f"{args.task}: {res.controller}")
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    s = summary
    print(f"{res.controller} on {args.task}: RMS y {s['rms_y_cm']:.4f} cm, x {s['rms_x_cm']:.4f} cm, "
          f"theta {s['rms_theta_rad']:.4f} rad; compute per stroke median "
          f"{_duration(s['stroke_time_median_s'])}"
          f"{'; DIVERGED at ' + format(s['diverged_at_s'], '.2f') + ' s' if s['diverged'] else ''}"
          f" -> {args.output}, {png}")
    return 0


def _duration(t: float) -> str:
    """Seconds as ms, or as us below 1 ms (a policy's stroke takes microseconds)."""
    return f"{t * 1e3:.1f} ms" if not t < 1e-3 else f"{t * 1e6:.1f} us"
