"""Training and pruning the policy network with :mod:`nets` (dense training with the early stop,
then sequential magnitude pruning with retraining), and the end-to-end build:
MPC data -> train + prune -> DAgger rounds (learner rollouts relabelled by the MPC) -> policy file.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..data import MinMaxScaler
from ._controller import Policy, load_policy, order_for_kernel, save_policy
from ._data import PolicyDataSpec, _sha256, generate_policy_data, read_policy_data
from ._features import FEATURE_SETS, input_columns, policy_input_names, transform_inputs
from ._merge import merge_policies

__all__ = ["PolicyTrainConfig", "train_policy", "BuildConfig", "build_policy", "data_phase_seeds"]


@dataclass(frozen=True)
class PolicyTrainConfig:
    """hidden: hidden widths; activation; n_networks: networks trained at once (different seeds; the
    one with the lowest validation loss at the final sparsity is kept); seed; schedule: pruning
    levels (absolute sparsity, the last is the result's); level_epochs: retraining epochs per
    level; learning_rate, batch_size, max_epochs (dense phase); val_fraction: rollouts held out for
    validation (the choice of network); input_scaling: "spread" maps mean -/+ 2 std of each input
    onto [-0.5, 0.5] (the closed loop lives in a small part of the data's range: the min-max scaling
    of the inverse networks leaves it little resolution), "minmax" the training range, "asinh"
    first compresses each input to asinh((z - median) / s), s the robust standard deviation
    (interquartile range / 1.349) of the training rows, then "spread": linear within a few s of the
    median, where most rows (and the closed loop near the flower's path) are, logarithmic beyond,
    so the start-up's and the diverging learners' far-off states no longer set the resolution.
    prev_control_input: give the network the previous control (see :mod:`._features`: the MPC's
    label hardly depends on it, and a network given it learns a spurious feedback).
    input_features: "raw" (the stored columns) or "drift" (goal relative to the coasting moth and
    velocity errors, :func:`moth_ocp.policy._features.transform_inputs`).
    label_scaling: "minmax" (the labels' range onto [-0.5, 0.5]) or "asinh" (first
    asinh((w - median) / s), s the labels' robust standard deviation: the squared error then
    weighs a deviation near hover, where the labels vary by a few hundredths and most rows are,
    about as much as a deviation of the same relative size at the bounds; with "minmax" the
    start-up's saturated labels dominate the loss and the fit near the flower's path is left with
    a bias of about 0.01, measured).
    lr_schedule: "constant" (Adam at learning_rate throughout, the dense phase ended by the early
    stop) or "cosine" (within each phase - the dense one of max_epochs, no early stop, and each
    pruning level - the rate decays from learning_rate to lr_final * learning_rate: the last steps
    are small, so the weights settle instead of jittering at the constant rate's noise floor)."""

    hidden: tuple[int, ...] = (128, 128)
    activation: str = "tanh"
    n_networks: int = 2
    seed: int = 0
    schedule: tuple[float, ...] = (0.5, 0.7, 0.8, 0.86, 0.9)
    level_epochs: int = 10
    learning_rate: float = 3e-3
    batch_size: int = 256
    max_epochs: int = 100
    val_fraction: float = 0.1
    input_scaling: str = "spread"
    prev_control_input: bool = False
    input_features: str = "raw"
    label_scaling: str = "minmax"
    lr_schedule: str = "constant"
    lr_final: float = 0.01

    def __post_init__(self) -> None:
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"PolicyTrainConfig.hidden must be positive widths, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "schedule", tuple(float(s) for s in self.schedule))
        if self.input_scaling not in ("spread", "minmax", "asinh"):
            raise ValueError("PolicyTrainConfig.input_scaling must be 'spread', 'minmax' or 'asinh', "
                             f"got {self.input_scaling!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError("PolicyTrainConfig.lr_schedule must be 'constant' or 'cosine', "
                             f"got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_final <= 1.0:
            raise ValueError(f"PolicyTrainConfig.lr_final must be in [0, 1], got {self.lr_final!r}")
        if self.label_scaling not in ("minmax", "asinh"):
            raise ValueError("PolicyTrainConfig.label_scaling must be 'minmax' or 'asinh', "
                             f"got {self.label_scaling!r}")
        if self.input_features not in FEATURE_SETS:
            raise ValueError(f"PolicyTrainConfig.input_features must be one of {FEATURE_SETS}, "
                             f"got {self.input_features!r}")
        if not 0.0 < self.val_fraction < 0.5:
            raise ValueError(f"PolicyTrainConfig.val_fraction must be in (0, 0.5), got {self.val_fraction!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"], d["schedule"] = list(self.hidden), list(self.schedule)
        return d


def _load_rows(data_paths, prev_control: bool = True,
               features: str = "raw") -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    Xs, Ys, groups = [], [], []
    horizon = None
    for j, p in enumerate(data_paths):
        d = read_policy_data(p)
        h = int(d["attrs"]["horizon"])
        if horizon is not None and h != horizon:
            raise ValueError(f"{p}: horizon {h} differs from the other datasets' {horizon}")
        horizon = h
        ok = d["mpc_ok"].astype(bool) & np.all(np.isfinite(d["inputs"]), axis=1)
        Xs.append(transform_inputs(d["inputs"][ok][:, input_columns(h, prev_control)], h, prev_control,
                                   features))
        Ys.append(d["labels"][ok])
        groups.append(d["rollout"][ok].astype(np.int64) + 100000 * j)
    X, Y, g = np.concatenate(Xs), np.concatenate(Ys), np.concatenate(groups)
    assert horizon is not None  # no datasets: np.concatenate raised just above
    return X, Y, g, int(horizon)


def _robust_center_scale(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column median and robust spread (IQR / 1.349, the standard deviation of a normal; 1 where
    the spread is 0) of rows A (n, d): the centre and scale of the asinh compression."""
    q25, med, q75 = np.percentile(A, [25, 50, 75], axis=0)
    sc = (q75 - q25) / 1.349
    return med, np.where(sc > 0, sc, 1.0)


def train_policy(data_paths: Iterable[str | os.PathLike[str]], out_path: str | os.PathLike[str],
                 cfg: PolicyTrainConfig | None = None, *, command: str = "",
                 log: Callable[[str], None] = print, extra_meta: dict | None = None,
                 dense_path: str | os.PathLike[str] | None = None,
                 every_network: str | os.PathLike[str] | None = None,
                 every_level: str | os.PathLike[str] | None = None) -> Policy:
    """Train ``cfg.n_networks`` policies on the datasets, prune them to ``cfg.schedule[-1]``, keep
    the best on the validation rollouts and write it to ``out_path``.  Deterministic for a seed.
    dense_path: also write the same network as it was before pruning (the dense phase's result),
    to compare the two in closed loop.  every_network: also write each of the ``n_networks`` pruned
    networks to ``every_network.format(i)`` (candidates for a closed-loop choice: the validation
    loss does not rank the networks' robustness in flight).  every_level: also write each network
    after each pruning level to ``every_level.format(level=round(100 * sparsity), i=i)`` (to compare
    the levels in closed loop)."""
    import jax

    import nets

    cfg = PolicyTrainConfig() if cfg is None else cfg
    data_paths = list(data_paths)
    X, Y, groups, H = _load_rows(data_paths, cfg.prev_control_input, cfg.input_features)
    rng = np.random.default_rng(cfg.seed)
    ug = np.unique(groups)
    val_g = rng.choice(ug, max(1, int(round(cfg.val_fraction * len(ug)))), replace=False)
    is_val = np.isin(groups, val_g)
    compress = None
    if cfg.input_scaling == "asinh":
        compress = _robust_center_scale(X[~is_val])
        X = np.arcsinh((X - compress[0]) / compress[1])
    if cfg.input_scaling == "minmax":
        xs = MinMaxScaler.fit(X[~is_val])
    else:
        mu, sd = X[~is_val].mean(axis=0), X[~is_val].std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        xs = MinMaxScaler(mu - 2 * sd, mu + 2 * sd)
    out_compress = None
    if cfg.label_scaling == "asinh":
        out_compress = _robust_center_scale(Y[~is_val])
        Y = np.arcsinh((Y - out_compress[0]) / out_compress[1])
    ys = MinMaxScaler.fit(Y[~is_val])
    Xs, Ys = xs.transform(X).astype(np.float32), ys.transform(Y).astype(np.float32)
    splits = nets.Splits(Xs[~is_val], Ys[~is_val], Xs[is_val], Ys[is_val],
                         np.zeros((0, Xs.shape[1]), np.float32), np.zeros((0, 3), np.float32))
    mlp = nets.MLPConfig(sizes=(Xs.shape[1], *cfg.hidden, 3), activation=cfg.activation, init="glorot")
    n_train = len(splits.X_train)
    nb = max(1, n_train // cfg.batch_size)
    win = max(20, min(200, 2 * nb))
    tc = nets.TrainConfig(learning_rate=cfg.learning_rate, batch_size=cfg.batch_size,
                          max_epochs=cfg.max_epochs,
                          window=win, min_batches=max(2 * win, 5 * nb), check_every=max(10, win // 2),
                          min_ratio=1.001, data_seed=cfg.seed, lr_schedule=cfg.lr_schedule,
                          lr_final=cfg.lr_final, early_stopping=cfg.lr_schedule == "constant")
    pc = nets.PruneConfig(schedule=cfg.schedule, level_epochs=cfg.level_epochs)
    params = nets.init_stacked(nets.network_keys(cfg.seed, range(cfg.n_networks)), mlp)
    log(f"training {cfg.n_networks} x {mlp.sizes} on {n_train} rows ({len(splits.X_val)} validation), "
        f"pruning to {cfg.schedule[-1]:.0%}")
    t0 = time.perf_counter()
    dense: list = []
    levels: list = []

    def keep_dense(level, eff, masks) -> None:
        if level == 0:
            dense.append(jax.device_get(eff))
        elif every_level is not None:
            levels.append((level, jax.device_get(eff)))

    res = nets.run_sequence(params, splits, mlp, tc, pc, eval_train=False, on_level=keep_dense)
    for lvl, s in enumerate(res.sparsity):
        log(f"  sparsity {s:.2f}: validation loss {np.array2string(res.val_loss[:, lvl], precision=5)}")
    best = int(np.nanargmin(res.val_loss[:, -1]))
    p = jax.device_get(res.params)
    m = jax.device_get(res.masks)
    ws = [np.asarray(w[best], np.float64) * (np.asarray(mk[best]) > 0) for w, mk in zip(p.weights, m.weights,
                                                                                      strict=True)]
    bs = [np.asarray(b[best], np.float64) for b in p.biases]
    meta = {"horizon": H,
            "input_names": list(policy_input_names(H, cfg.prev_control_input, cfg.input_features)),
            "prev_control_input": bool(cfg.prev_control_input), "input_features": cfg.input_features,
            "label_names": ["Fx_over_Fmax", "Fy_over_Fmax", "tau_over_taumax"], "command": command,
            "train_config": cfg.to_dict(), "chosen_network": best,
            "val_loss_per_level": res.val_loss[best].tolist(), "levels": res.sparsity.tolist(),
            "data": [os.path.basename(os.fspath(q)) for q in data_paths], "n_train_rows": int(n_train),
            "train_seconds": time.perf_counter() - t0, "validation": "10% of the rollouts (by rollout)"}
    meta.update(extra_meta or {})
    pol = Policy(ws, bs, cfg.activation, xs, ys, meta, compress, out_compress)
    if dense_path is not None:
        d0 = dense[0]
        save_policy(dense_path, Policy([np.asarray(w[best], np.float64) for w in d0.weights],
                                       [np.asarray(b[best], np.float64) for b in d0.biases], cfg.activation,
                                       xs, ys, dict(meta, pruned=False,
                                                    note="the kept network before pruning (dense phase)"),
                                       compress, out_compress))
    for level, eff in levels:  # every_level: the masked (pruned) weights after each level
        pct = int(round(100 * float(res.sparsity[level])))
        for i in range(cfg.n_networks):
            save_policy(os.fspath(every_level or "").format(level=pct, i=i),
                        Policy([np.asarray(w[i], np.float64) for w in eff.weights],
                               [np.asarray(b[i], np.float64) for b in eff.biases], cfg.activation, xs, ys,
                               dict(meta, chosen_network=i, pruning_level=level,
                                    val_loss=float(res.val_loss[i, level])), compress, out_compress))
    if every_network is not None:
        for i in range(cfg.n_networks):
            wi = [np.asarray(w[i], np.float64) * (np.asarray(mk[i]) > 0)
                  for w, mk in zip(p.weights, m.weights, strict=True)]
            save_policy(os.fspath(every_network).format(i),
                        Policy(wi, [np.asarray(b[i], np.float64) for b in p.biases], cfg.activation, xs, ys,
                               dict(meta, chosen_network=i, val_loss_per_level=res.val_loss[i].tolist()),
                               compress, out_compress))
    save_policy(out_path, pol)
    log(f"  kept network {best}: sparsity {pol.sparsity:.3f} ({pol.n_nonzero}/{pol.n_weights} weights), "
        f"{time.perf_counter() - t0:.0f} s -> {out_path}")
    return load_policy(out_path)


# The start-up rounds' flower phase seeds: round r (from 0), learner i, rollout j flies phase seed
# STARTUP_PHASE_SEED_BASE + STARTUP_ROUND_SEEDS * r + i * startup_rollouts + j (the other data use
# 0..99, the selection 500.., the benchmark 1000..).
STARTUP_PHASE_SEED_BASE = 3000
STARTUP_ROUND_SEEDS = 10000


@dataclass(frozen=True)
class BuildConfig:
    """The whole build: rollouts / duration of the MPC data and of each DAgger round, dagger_rounds,
    beta (DAgger mixing: round r applies the MPC's control with probability beta**r per stroke),
    seed, workers (processes), train (PolicyTrainConfig).  dagger_nominal_fraction: share of the
    DAgger rollouts with the nominal moth and no noise (the learner's own noise-free flights, where
    the first policies diverged).  final_hidden: also train a policy of these hidden widths on all
    the data after the last round (a candidate), with its own training budget (final_max_epochs,
    final_level_epochs, final_lr_schedule, final_label_scaling: a longer cosine schedule and the
    asinh labels, which weigh the small force deviations near the flower's path).
    steady_rollouts / steady_duration: before that final training, MPC rollouts of the nominal
    moth from rest (no offsets, noise or mass change: the benchmark's own start), each
    steady_duration s long, so that the data hold the tracking regime after the start-up and not
    only the 1.5 s rollouts' start-ups (0: none).  final_rounds: DAgger rounds with the final
    policy itself as the learner (beta 0: it flies alone, the MPC labels its states;
    dagger_rollouts rollouts of steady_duration s, final_nominal_fraction of them nominal and
    noise-free), each followed by retraining the final policy on all data; every final policy
    is a candidate.  final_candidates: the last final round trains this many networks at once
    and each is a candidate (the validation loss, which picks the other rounds' network and so
    the next round's learner, does not rank robustness in flight: of 4 networks on the same data,
    measured, 2 lost no selection flight and 2 lost one or two); 1: only its best on validation.
    startup_rounds / startup_rollouts / startup_duration: after the final rounds, DAgger rounds for
    the start-up, where the policies lose the moth (the flights that diverge do so in the first
    0.3 - 1.8 s; on a diagnosis flight the MPC, handed the moth at any stroke, recovered from each of
    the learner's states on the way):
    every candidate of the round before flies startup_rollouts rollouts of startup_duration s
    (final_nominal_fraction of them nominal and noise-free) on flower phase seeds of its own,
    fresh ones (:data:`STARTUP_PHASE_SEED_BASE` on: the other data use 0..99, so 100 flower paths
    and their 100 start-ups), the MPC labels the states, and final_candidates networks are
    retrained on all data; each is a candidate (0: no such round).
    merge_candidates: the result is the merge of the last round's final_candidates networks into one
    (:func:`merge_policies`: their exact average as a single network, block-diagonal in its hidden
    layers), not the selection's pick: the networks lose the moth on different flights, and their
    average on none of the 200 validation flights where each alone lost 2 to 5 (measured); the
    selection flights are then flown by the merged policy alone, as a record (False, or a single
    candidate: the selection picks).  merge_sparsity: with merge_candidates, the last round's
    networks are pruned on (sequential magnitude pruning with retraining, levels of about 2 %, each
    written as ``..._l{level}_net{i}.npz``) to this sparsity, and the merges at each level from the
    final sparsity on are the candidates of the selection (fewer nonzeros, but pruned further the
    members fly worse: measured, the merge of 4 networks at 93 % lost none of 400 validation flights, at
    95 % one);
    0: the one merge of the networks as the round prunes them.
    select_seeds / select_duration: the
    rounds' policies fly flower tasks with these phase seeds (neither data, 0..99 and the start-up
    rounds', nor the benchmark's 1000..) with the nominal moth and with mass 1.2 / noise 1; the one
    with the fewest
    divergences, then the lowest geometric mean of the two conditions' median RMS y from 1 s on
    (scale-free: the nominal moth's errors are several times smaller than the perturbed one's, and
    a plain median over both would rank by whichever lies in the middle), is the result (empty:
    the last round).  Flights of 4 s, as the benchmark's (with 2 s the score from 1 s on covered a
    single second, and a loss later in the flight went unseen).  100 seeds by default: the
    candidates lose the moth in a few per cent of the flights, which a dozen seeds cannot rank
    (the candidate that lost none of the 24 flights on 500-511 loses 4 of the 200 on 500-599)."""

    rollouts: int = 100
    duration: float = 1.5
    dagger_rounds: int = 4
    dagger_rollouts: int = 60
    dagger_duration: float = 1.5
    dagger_nominal_fraction: float = 0.5
    beta: float = 0.5
    seed: int = 0
    workers: int = 2
    train: PolicyTrainConfig = PolicyTrainConfig()
    final_hidden: tuple[int, ...] = (256, 256)
    final_max_epochs: int = 300
    final_level_epochs: int = 20
    final_lr_schedule: str = "cosine"
    final_label_scaling: str = "asinh"
    steady_rollouts: int = 100
    steady_duration: float = 3.0
    final_rounds: int = 3
    final_nominal_fraction: float = 0.75
    final_candidates: int = 4
    startup_rounds: int = 3
    startup_rollouts: int = 100
    startup_duration: float = 1.5
    merge_candidates: bool = True
    merge_sparsity: float = 0.0
    select_seeds: tuple[int, ...] = tuple(range(500, 600))
    select_duration: float = 4.0

    def __post_init__(self) -> None:
        positive = ("rollouts", "dagger_rollouts", "workers", "final_max_epochs", "final_candidates",
                    "startup_rollouts")
        for name in positive + ("dagger_rounds", "steady_rollouts", "final_rounds", "final_level_epochs",
                                "startup_rounds"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (1 if name in positive else 0):
                kind = "positive" if name in positive else "non-negative"
                raise ValueError(f"BuildConfig.{name} must be a {kind} integer, got {v!r}")
        for name in ("duration", "dagger_duration", "steady_duration", "startup_duration", "select_duration"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0.02 and v == v and v != float("inf")):
                raise ValueError(f"BuildConfig.{name} must be a finite duration >= 0.02 s, got {v!r}")
        if not isinstance(self.merge_candidates, bool):
            raise ValueError(f"BuildConfig.merge_candidates must be a bool, got {self.merge_candidates!r}")
        final_s = self.train.schedule[-1]
        if not (isinstance(self.merge_sparsity, (int, float)) and (self.merge_sparsity == 0.0
                                                                   or final_s < self.merge_sparsity < 1.0)):
            raise ValueError(f"BuildConfig.merge_sparsity must be 0 or in ({final_s}, 1) (above the final "
                             f"sparsity), got {self.merge_sparsity!r}")
        for name in ("beta", "dagger_nominal_fraction", "final_nominal_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"BuildConfig.{name} must be in [0, 1], got {v!r}")
        object.__setattr__(self, "final_hidden", tuple(int(h) for h in self.final_hidden))
        if self.final_hidden:
            self.final_train()  # the final training's options, checked by PolicyTrainConfig now
        if self.final_candidates * self.startup_rollouts > STARTUP_ROUND_SEEDS:
            raise ValueError(f"BuildConfig: final_candidates x startup_rollouts must be at most "
                             f"{STARTUP_ROUND_SEEDS} (the phase seeds of one start-up round), got "
                             f"{self.final_candidates} x {self.startup_rollouts}")
        bad = sorted(set(self.select_seeds) & _expand(self.data_phase_seeds()))
        if bad:
            raise ValueError(f"BuildConfig.select_seeds {bad[:5]} are phase seeds of the data; choose others")

    def data_phase_seeds(self) -> list[list[int]]:
        """The flower phase seeds the build's data use, as [low, high] ranges (inclusive)."""
        ranges = [[0, 99]]
        if self.final_hidden and self.startup_rounds > 0:
            n = self.final_candidates * self.startup_rollouts
            ranges += [[self.startup_phase_seed_base(r, 0), self.startup_phase_seed_base(r, 0) + n - 1]
                       for r in range(1, self.startup_rounds + 1)]
        return ranges

    def startup_phase_seed_base(self, round_: int, learner: int) -> int:
        """The first flower phase seed of start-up round ``round_`` (from 1), learner ``learner``."""
        return STARTUP_PHASE_SEED_BASE + STARTUP_ROUND_SEEDS * (round_ - 1) + learner * self.startup_rollouts

    def final_train(self) -> PolicyTrainConfig:
        """The training settings of the final policies: ``train`` with the final widths and budget."""
        return replace(self.train, hidden=self.final_hidden, max_epochs=self.final_max_epochs,
                       level_epochs=self.final_level_epochs, lr_schedule=self.final_lr_schedule,
                       label_scaling=self.final_label_scaling)


def _level_path(member: str, level) -> str:
    """A last-round member's file after pruning level ``level`` (%): ``..._net{i}.npz`` ->
    ``..._l{level}_net{i}.npz`` (only the last ``_net``: a folder's name may contain one)."""
    head, tail = member.rsplit("_net", 1)
    return f"{head}_l{level}_net{tail}"


def build_policy(out_dir: str | os.PathLike[str], cfg: BuildConfig | None = None, *, command: str = "",
                 log: Callable[[str], None] | None = None) -> str:
    """Data, training, pruning and DAgger rounds into ``out_dir``; every finished step is kept and a
    rerun resumes (datasets per rollout).  Returns the final policy path ``out_dir/flower_policy.npz``."""
    cfg = BuildConfig() if cfg is None else cfg
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    out_dir = os.fspath(out_dir)
    os.makedirs(os.path.join(out_dir, "data"), exist_ok=True)
    settings = {"final_hidden": list(cfg.final_hidden), "select_seeds": list(cfg.select_seeds),
                "final_max_epochs": cfg.final_max_epochs, "final_level_epochs": cfg.final_level_epochs,
                "final_lr_schedule": cfg.final_lr_schedule, "final_label_scaling": cfg.final_label_scaling,
                "steady_rollouts": cfg.steady_rollouts, "steady_duration": cfg.steady_duration,
                "final_rounds": cfg.final_rounds, "final_nominal_fraction": cfg.final_nominal_fraction,
                "final_candidates": cfg.final_candidates, "startup_rounds": cfg.startup_rounds,
                "startup_rollouts": cfg.startup_rollouts, "startup_duration": cfg.startup_duration,
                "merge_candidates": cfg.merge_candidates, "merge_sparsity": cfg.merge_sparsity,
                "rollouts": cfg.rollouts, "duration": cfg.duration, "dagger_rounds": cfg.dagger_rounds,
                "dagger_rollouts": cfg.dagger_rollouts, "dagger_duration": cfg.dagger_duration,
                "dagger_nominal_fraction": cfg.dagger_nominal_fraction, "beta": cfg.beta,
                "seed": cfg.seed, "train": cfg.train.to_dict()}
    extra = {"build_settings": settings, "data_phase_seeds": cfg.data_phase_seeds()}
    data = [os.path.join(out_dir, "data", "mpc.h5")]
    log(f"[1/{2 + 2 * cfg.dagger_rounds}] MPC rollouts -> {data[0]}")
    generate_policy_data(PolicyDataSpec(kind="mpc", n_rollouts=cfg.rollouts, duration=cfg.duration,
                                        seed=cfg.seed),
                         data[0], workers=cfg.workers, command=command)
    step = 2
    pol_path = os.path.join(out_dir, "policy_round0.npz")
    log(f"[{step}/{2 + 2 * cfg.dagger_rounds}] train + prune -> {pol_path}")
    if not os.path.exists(pol_path):
        train_policy(data, pol_path, cfg.train, command=command, log=log, extra_meta=extra,
                     dense_path=pol_path[:-4] + "_dense.npz")
    for r in range(1, cfg.dagger_rounds + 1):
        step += 1
        dpath = os.path.join(out_dir, "data", f"dagger{r}.h5")
        log(f"[{step}/{2 + 2 * cfg.dagger_rounds}] DAgger round {r}: learner {pol_path} -> {dpath}")
        spec = PolicyDataSpec(kind="dagger", n_rollouts=cfg.dagger_rollouts, duration=cfg.dagger_duration,
                              seed=cfg.seed + r, beta=cfg.beta ** r, policy_sha256=_sha256(pol_path),
                              nominal_fraction=cfg.dagger_nominal_fraction)
        generate_policy_data(spec, dpath, policy_path=pol_path, workers=cfg.workers, command=command)
        data.append(dpath)
        step += 1
        pol_path = os.path.join(out_dir, f"policy_round{r}.npz")
        log(f"[{step}/{2 + 2 * cfg.dagger_rounds}] train + prune on {len(data)} datasets -> {pol_path}")
        if not os.path.exists(pol_path):
            train_policy(data, pol_path, cfg.train, command=command, log=log, extra_meta=extra,
                         dense_path=pol_path[:-4] + "_dense.npz")
    final = os.path.join(out_dir, "flower_policy.npz")
    rounds = [os.path.join(out_dir, f"policy_round{r}.npz") for r in range(cfg.dagger_rounds + 1)]
    if cfg.final_hidden:
        fh = "x".join(str(h) for h in cfg.final_hidden)
        final_cfg = cfg.final_train()

        def train_round(what: str, path: str, rcfg: PolicyTrainConfig, every: str | None,
                        each_level: bool = False) -> list[str]:
            """Train (unless done) rcfg.n_networks final policies on all data so far -> the candidates
            (``path``, or each network's file ``every``; each_level: also each network after each
            pruning level, for the merges of merge_sparsity)."""
            outs = [path] if every is None else [every.format(i) for i in range(rcfg.n_networks)]
            log(f"[{what}] train + prune {rcfg.n_networks} {fh} policies on all {len(data)} datasets "
                f"-> {path}")
            if not all(os.path.exists(q) for q in [path, *outs]):
                levels = (_level_path(every, "{level}").replace("{}", "{i}")  # train_policy's fields
                          if every and each_level else None)
                train_policy(data, path, rcfg, command=command, log=log, extra_meta=extra,
                             dense_path=path[:-4] + "_dense.npz", every_network=every, every_level=levels)
            return outs

        merge_levels: list[int] = []  # merge_sparsity: the last round's levels from the final sparsity on (%)

        def last_round(rcfg: PolicyTrainConfig, path: str) -> tuple[PolicyTrainConfig, str]:
            """The last round's training, pruned on to merge_sparsity (if set) for the merge."""
            if not (cfg.merge_candidates and cfg.merge_sparsity):
                return rcfg, path
            s0, s1 = rcfg.schedule[-1], cfg.merge_sparsity
            n = max(1, int(np.ceil((s1 - s0) / 0.02 - 1e-9)))
            more = tuple(float(v) for v in np.round(np.linspace(s0, s1, n + 1)[1:], 4))
            merge_levels[:] = [round(100 * v) for v in (s0, *more)]
            return replace(rcfg, schedule=rcfg.schedule + more), path[:-4] + f"_to{round(100 * s1)}.npz"

        if cfg.steady_rollouts > 0:
            spath = os.path.join(out_dir, "data", "steady.h5")
            log(f"[steady] {cfg.steady_rollouts} nominal MPC rollouts from rest, {cfg.steady_duration} s "
                f"-> {spath}")
            generate_policy_data(PolicyDataSpec(kind="mpc", n_rollouts=cfg.steady_rollouts,
                                                duration=cfg.steady_duration, seed=cfg.seed + 11,
                                                nominal_fraction=1.0, offset_pos=0.0, offset_vel=0.0,
                                                offset_theta=0.0),
                                 spath, workers=cfg.workers, command=command)
            data.append(spath)
        for r in range(cfg.final_rounds + 1):
            if r > 0:
                dpath = os.path.join(out_dir, "data", f"final_dagger{r}.h5")
                log(f"[final DAgger {r}/{cfg.final_rounds}] learner {pol_path} -> {dpath}")
                spec = PolicyDataSpec(kind="dagger", n_rollouts=cfg.dagger_rollouts,
                                      duration=cfg.steady_duration, seed=cfg.seed + 100 + r, beta=0.0,
                                      policy_sha256=_sha256(pol_path),
                                      nominal_fraction=cfg.final_nominal_fraction)
                generate_policy_data(spec, dpath, policy_path=pol_path, workers=cfg.workers, command=command)
                data.append(dpath)
            # keyed by the round and the data (a resumed build with more data retrains it)
            pol_path = os.path.join(out_dir, f"policy_final{r}_{fh}_{len(data)}data.npz")
            rcfg, every = final_cfg, None
            if r == cfg.final_rounds and cfg.final_candidates > 1:  # the last round: each network a candidate
                rcfg = replace(final_cfg, n_networks=cfg.final_candidates)
                pol_path = pol_path[:-4] + f"_{cfg.final_candidates}nets.npz"
                if cfg.startup_rounds == 0:
                    rcfg, pol_path = last_round(rcfg, pol_path)
                every = pol_path[:-4] + "_net{}.npz"
            outs = train_round("final", pol_path, rcfg, every, each_level=bool(merge_levels))
            rounds += outs
        learners = outs
        for r in range(1, cfg.startup_rounds + 1):
            for i, lp in enumerate(learners):
                dpath = os.path.join(out_dir, "data", f"startup{r}_{i}.h5")
                log(f"[start-up DAgger {r}/{cfg.startup_rounds}] learner {lp} -> {dpath}")
                spec = PolicyDataSpec(kind="dagger", n_rollouts=cfg.startup_rollouts,
                                      duration=cfg.startup_duration, seed=cfg.seed + 200 + 10 * (r - 1) + i,
                                      beta=0.0, policy_sha256=_sha256(lp),
                                      nominal_fraction=cfg.final_nominal_fraction,
                                      phase_seed_base=cfg.startup_phase_seed_base(r, i),
                                      n_phase_seeds=cfg.startup_rollouts)
                generate_policy_data(spec, dpath, policy_path=lp, workers=cfg.workers, command=command)
                data.append(dpath)
            rcfg = replace(final_cfg, n_networks=cfg.final_candidates)
            pol_path = os.path.join(out_dir,
                                    f"policy_startup{r}_{fh}_{len(data)}data_{rcfg.n_networks}nets.npz")
            if r == cfg.startup_rounds:
                rcfg, pol_path = last_round(rcfg, pol_path)
            outs = train_round("start-up", pol_path, rcfg, pol_path[:-4] + "_net{}.npz",
                               each_level=bool(merge_levels))
            rounds += outs
            learners = outs
    rule = "fewest divergences, then the lowest score"
    if cfg.merge_candidates and cfg.final_hidden and len(outs) > 1:
        # one merged network, or with merge_sparsity one per pruning level from the final sparsity on
        groups = [("", outs)] if not merge_levels else [
            (f"_l{lv}", [_level_path(q, lv) for q in outs]) for lv in merge_levels]
        rounds = []
        for tag, members in groups:
            mpath = pol_path[:-4] + tag + "_merged.npz"
            digests = [_sha256(q) for q in members]
            if not (os.path.exists(mpath) and load_policy(mpath).meta.get("merged_from_sha256") == digests):
                at = f" at level {tag[2:]} %" if tag else ""
                log(f"[merge] the {len(members)} networks of the last round{at} -> {mpath}")
                merged = merge_policies([load_policy(q) for q in members])
                merged.meta.update(merged_from=[os.path.basename(q) for q in members],
                                   merged_from_sha256=digests)
                save_policy(mpath, merged)
            rounds.append(mpath)
        pol_path = rounds[-1]
        rule = (f"the merge of the last round's {len(outs)} networks (not a choice)" if len(rounds) == 1 else
                f"the merges of the last round's {len(outs)} networks at its pruning levels "
                f"{merge_levels} %: fewest divergences, then the lowest score")
    pol = load_policy(pol_path)
    if cfg.select_seeds:
        log(f"[select] flying the {len(rounds)} candidate policies on phase seeds {list(cfg.select_seeds)}")
        scores = [_select_score(p, cfg, log) for p in rounds]
        best = min(range(len(rounds)),
                   key=lambda i: (scores[i]["diverged"], scores[i]["score"]))
        pol = load_policy(rounds[best])
        pol.meta["selection"] = {"seeds": list(cfg.select_seeds), "duration_s": cfg.select_duration,
                                 "conditions": [[1.0, 0.0], [1.2, 1.0]], "rule": rule,
                                 "chosen": os.path.basename(rounds[best]),
                                 "candidates": [os.path.basename(r) for r in rounds], "scores": scores}
        log(f"  chose {os.path.basename(rounds[best])}: {scores[best]}")
    # the build that wrote this file (a resumed build may have trained the chosen candidate under an
    # earlier command; its own command and settings stay under "trained_by")
    trained = {"command": pol.meta.get("command"), "build_settings": pol.meta.get("build_settings")}
    if trained != {"command": command, "build_settings": settings}:
        pol.meta["trained_by"] = trained
    pol.meta.update(command=command, build_settings=settings, data_phase_seeds=cfg.data_phase_seeds())
    pol = order_for_kernel(top_up_sparsity(pol, cfg.train.schedule[-1]))
    save_policy(final, pol)
    log(f"done: {final} (sparsity {pol.sparsity:.3f}, {pol.n_nonzero} nonzero weights)")
    return final


def _expand(ranges) -> set[int]:
    """[[low, high], ...] (inclusive) -> the set of seeds."""
    return {s for lo, hi in ranges for s in range(int(lo), int(hi) + 1)}


def data_phase_seeds(policy: Policy) -> set[int]:
    """The flower phase seeds a policy's data were made with (its file's ``data_phase_seeds``: one
    [low, high] range, as files before the start-up rounds wrote, or a list of them; 0..99 when the
    file does not say): closed-loop figures on any of them are not held out."""
    r = policy.meta.get("data_phase_seeds", [0, 99])
    ranges = [r] if len(r) == 2 and all(isinstance(v, int) for v in r) else r
    try:
        return _expand(ranges)
    except (TypeError, ValueError):
        raise ValueError(f"policy file: data_phase_seeds must be [low, high] ranges, got {r!r}") from None


def _select_one(args) -> dict:
    path, seed, mass, noise, duration = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from ..control import PlantSimulator, SimulatorSettings, flower_task
    from ._controller import PolicyController
    from ._data import NOISE_UNIT, plant_params
    from ._fly import fly

    task = flower_task(duration=duration, phase_seed=seed)
    sim = PlantSimulator(SimulatorSettings(params=plant_params(mass),
                                           noise_std=tuple(noise * s for s in NOISE_UNIT), seed=seed))
    _, s = fly(task, PolicyController(path, sparse=False), sim)
    return {"diverged": s["diverged"], "rms_y_cm_after_1s": s["rms_y_cm_after_1s"]}


def _select_score(path: str, cfg: BuildConfig, log) -> dict:
    """Closed-loop score of one policy on the selection seeds (cached next to it as JSON)."""
    cache = path[:-4] + "_selection.json"
    digest = _sha256(path)
    if os.path.exists(cache):
        with open(cache) as fh:
            d = json.load(fh)
        if (d.get("sha256") == digest and d.get("seeds") == list(cfg.select_seeds)
                and d.get("duration_s") == cfg.select_duration and "score" in d.get("score", {})):
            return d["score"]
    jobs = [(path, s, m, n, cfg.select_duration) for s in cfg.select_seeds
            for (m, n) in ((1.0, 0.0), (1.2, 1.0))]
    if cfg.workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        from .._util import spawn_context

        with ProcessPoolExecutor(cfg.workers, mp_context=spawn_context()) as ex:
            runs = list(ex.map(_select_one, jobs))
    else:
        runs = [_select_one(j) for j in jobs]
    def median_ok(rs) -> float:
        ok = [r["rms_y_cm_after_1s"] for r in rs if not r["diverged"]]
        return float(np.median(ok)) if ok else float("inf")

    nominal, perturbed = median_ok(runs[0::2]), median_ok(runs[1::2])  # jobs alternate the conditions
    score = {"diverged": int(sum(r["diverged"] for r in runs)), "runs": len(runs),
             "rms_y_cm_after_1s_median": median_ok(runs),
             "rms_y_cm_after_1s_median_nominal": nominal,
             "rms_y_cm_after_1s_median_mass1.2_noise1": perturbed,
             "score": float(np.sqrt(nominal * perturbed))}
    with open(cache, "w") as fh:
        json.dump({"sha256": digest, "seeds": list(cfg.select_seeds), "duration_s": cfg.select_duration,
                   "score": score}, fh)
    log(f"  {os.path.basename(path)}: {score}")
    return score


def top_up_sparsity(pol: Policy, target: float) -> Policy:
    """Prune the smallest remaining weights (all layers together) until at least ``target`` of all
    weights are pruned: the per-layer counts of nets' schedule round to the nearest integer, which
    can leave a network a fraction of a weight short of the target."""
    need = int(np.ceil(target * pol.n_weights - 1e-9)) - (pol.n_weights - pol.n_nonzero)
    if need <= 0:
        return pol
    ws = [np.array(w, np.float64) for w in pol.weights]
    cand = [(abs(v), li, idx) for li, w in enumerate(ws) for idx, v in np.ndenumerate(w) if v != 0]
    cand.sort(key=lambda c: (c[0], c[1], c[2]))
    for _, li, idx in cand[:need]:
        ws[li][idx] = 0.0
    meta = dict(pol.meta, topped_up_weights=int(need))
    return Policy(ws, list(pol.biases), pol.activation, pol.x_scaler, pol.y_scaler, meta, pol.compress,
                  pol.out_compress)
