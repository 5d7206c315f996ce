"""`moth-ocp policy build`: the policy network end to end - MPC rollouts on flower tasks (phase
seeds 0..99), training and magnitude pruning through nets, DAgger rounds (the learner's rollouts
relabelled by the MPC; the start-up rounds on fresh phase seeds 3000..), the closed-loop selection -
with progress and resume (rerun the same command after an interruption).
"""

from __future__ import annotations

import argparse
import shlex
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="policy_command", metavar="ACTION")
    b = sub.add_parser("build", help="data, training, pruning and DAgger rounds into --out DIR",
                       description="Build a pruned policy network that imitates the Ipopt MPC; every "
                       "finished step (dataset rollouts, trained rounds) is kept, so a rerun resumes.")
    b.add_argument("--out", required=True, help="output folder (data/, policy_round*.npz, flower_policy.npz)")
    b.add_argument("--rollouts", type=int, default=100, help="MPC rollouts (one flower phase seed each)")
    b.add_argument("--duration", type=float, default=1.5, help="s per rollout")
    b.add_argument("--dagger-rounds", type=int, default=4)
    b.add_argument("--dagger-rollouts", type=int, default=60)
    b.add_argument("--dagger-duration", type=float, default=1.5)
    b.add_argument("--dagger-nominal-fraction", type=float, default=0.5,
                   help="share of the DAgger rollouts with the nominal moth and no noise")
    b.add_argument("--prev-control-input", action="store_true",
                   help="give the network the previous control as an input (the first policies did; "
                   "the MPC's label hardly depends on it)")
    b.add_argument("--features", choices=("raw", "drift"), default="raw",
                   help="network inputs: raw (the stored columns) or drift (goal relative to where the "
                   "moth would coast, and velocity errors: the small differences the MPC acts on)")
    b.add_argument("--input-scaling", choices=("spread", "minmax", "asinh"), default="spread",
                   help="input scaling: spread (mean -/+ 2 std onto [-0.5, 0.5]), minmax, or asinh (each "
                   "input compressed to asinh((z - median) / robust std) first: resolution where most rows "
                   "are)")
    b.add_argument("--label-scaling", choices=("minmax", "asinh"), default="minmax",
                   help="label scaling: minmax, or asinh (asinh((w - median) / robust std) first: the loss "
                   "weighs errors near hover as much as at the bounds)")
    b.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                   help="constant (with the early stop) or cosine (decay to 1%% in each phase; dense "
                   "phase of --max-epochs)")
    b.add_argument("--beta", type=float, default=0.5,
                   help="DAgger: round r applies the MPC's control with probability beta**r per stroke")
    b.add_argument("--hidden", default="128,128", help="hidden widths, comma-separated")
    b.add_argument("--final-hidden", default="256,256",
                   help="also train a policy of these hidden widths on all data after the last round")
    b.add_argument("--final-max-epochs", type=int, default=300,
                   help="dense epochs of the final policies (cosine learning rate)")
    b.add_argument("--final-level-epochs", type=int, default=20,
                   help="retraining epochs per pruning level of the final policies")
    b.add_argument("--steady-rollouts", type=int, default=100,
                   help="nominal MPC rollouts from rest for the final policies' data (0: none)")
    b.add_argument("--steady-duration", type=float, default=3.0,
                   help="s per steady rollout and per final DAgger rollout")
    b.add_argument("--final-rounds", type=int, default=3,
                   help="DAgger rounds with the final policy itself as the learner, each retraining it")
    b.add_argument("--final-candidates", type=int, default=4,
                   help="networks the last final round trains at once, each a candidate for the selection")
    b.add_argument("--startup-rounds", type=int, default=3,
                   help="DAgger rounds for the start-up after the final rounds: every candidate flies "
                   "--startup-rollouts short rollouts on fresh flower phase seeds (3000..), the MPC labels "
                   "them, --final-candidates networks are retrained (0: none)")
    b.add_argument("--startup-rollouts", type=int, default=100,
                   help="rollouts per learner and start-up round")
    b.add_argument("--startup-duration", type=float, default=1.5, help="s per start-up rollout")
    b.add_argument("--no-merge", dest="merge", action="store_false",
                   help="choose the result among all rounds' candidates by the selection flights, instead "
                   "of merging the last round's --final-candidates networks into one (their exact average "
                   "as a single sparse network, block-diagonal in its hidden layers: the networks lose the "
                   "moth on different flights, their average on far fewer)")
    b.add_argument("--merge-sparsity", type=float, default=0.0,
                   help="prune the last round's networks on to this sparsity (levels of about 2%%, "
                   "retrained) before they are merged (0: as trained, at --sparsity)")
    b.add_argument("--sparsity", type=float, default=0.9, help="final sparsity (fraction of weights pruned)")
    b.add_argument("--networks", type=int, default=2,
                   help="networks trained at once; the best on validation kept")
    b.add_argument("--level-epochs", type=int, default=10, help="retraining epochs per pruning level")
    b.add_argument("--batch-size", type=int, default=256, help="training batch size (rows)")
    b.add_argument("--max-epochs", type=int, default=100, help="epochs of the dense training (at most)")
    b.add_argument("--select-seeds", default="500-599",
                   help="phase seeds of the closed-loop flights that choose among the candidate policies "
                   "(neither data, 0..99 and 3000.., nor the benchmark's 1000..), e.g. 500-599; empty: "
                   "the last one")
    b.add_argument("--select-duration", type=float, default=4.0, help="s per selection flight")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--workers", type=int, default=2, help="processes for the rollouts")
    b.add_argument("--copy-to", default=None, help="also copy the final policy to this path")


def run(args: argparse.Namespace) -> int:
    if args.policy_command != "build":
        print("moth-ocp policy: choose an action (build); see moth-ocp policy --help", file=sys.stderr)
        return 2
    import shutil

    from ..policy import BuildConfig, PolicyTrainConfig, build_policy

    hidden = tuple(int(h) for h in args.hidden.split(",") if h.strip())
    select: list[int] = []
    for part in args.select_seeds.split(","):
        if "-" in part.strip()[1:]:
            lo, hi = part.split("-", 1)
            select += list(range(int(lo), int(hi) + 1))
        elif part.strip():
            select.append(int(part))
    if not 0.0 < args.sparsity < 1.0:
        raise ValueError(f"--sparsity must be in (0, 1), got {args.sparsity}")
    base = (0.5, 0.7, 0.8, 0.86)
    schedule = tuple(s for s in base if s < args.sparsity) + (args.sparsity,)
    cfg = BuildConfig(rollouts=args.rollouts, duration=args.duration, dagger_rounds=args.dagger_rounds,
                      dagger_rollouts=args.dagger_rollouts, dagger_duration=args.dagger_duration,
                      dagger_nominal_fraction=args.dagger_nominal_fraction, beta=args.beta,
                      seed=args.seed, workers=args.workers, select_seeds=tuple(select),
                      select_duration=args.select_duration,
                      final_hidden=tuple(int(h) for h in args.final_hidden.split(",") if h.strip()),
                      final_max_epochs=args.final_max_epochs, final_level_epochs=args.final_level_epochs,
                      steady_rollouts=args.steady_rollouts, steady_duration=args.steady_duration,
                      final_rounds=args.final_rounds, final_candidates=args.final_candidates,
                      startup_rounds=args.startup_rounds, startup_rollouts=args.startup_rollouts,
                      startup_duration=args.startup_duration, merge_candidates=args.merge,
                      merge_sparsity=args.merge_sparsity,
                      train=PolicyTrainConfig(hidden=hidden, n_networks=args.networks, seed=args.seed,
                                              schedule=schedule, level_epochs=args.level_epochs,
                                              max_epochs=args.max_epochs, batch_size=args.batch_size,
                                              prev_control_input=args.prev_control_input,
                                              input_features=args.features,
                                              input_scaling=args.input_scaling,
                                              label_scaling=args.label_scaling,
                                              lr_schedule=args.lr_schedule))
    command = "moth-ocp " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["policy"] \
        else "moth-ocp policy build " + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()
                                                 if k in ("out", "rollouts", "duration", "dagger_rounds",
                                                          "dagger_rollouts", "dagger_duration", "beta",
                                                          "dagger_nominal_fraction", "hidden", "final_hidden",
                                                          "sparsity", "networks", "level_epochs", "seed",
                                                          "final_max_epochs", "final_level_epochs",
                                                          "steady_rollouts", "steady_duration",
                                                          "final_rounds", "final_candidates",
                                                          "startup_rounds", "startup_rollouts",
                                                          "startup_duration",
                                                          "features", "input_scaling",
                                                          "label_scaling", "lr_schedule",
                                                          "merge_sparsity")) \
        + ("" if args.merge else " --no-merge")
    final = build_policy(args.out, cfg, command=command)
    if args.copy_to:
        shutil.copyfile(final, args.copy_to)
        print(f"copied to {args.copy_to}")
    print(final)
    return 0
