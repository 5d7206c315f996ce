"""Imitation data for the policy network: closed-loop rollouts on flower tasks, labelled by the
Ipopt MPC (its first-stroke controls), written as an HDF5 dataset with units and provenance.

* ``kind="mpc"``: the MPC flies the moth (behaviour cloning).
* ``kind="dagger"``: a learner policy flies the moth (DAgger); at every stroke the MPC is solved
  from the learner's state (with the learner's previous control as its 'last control') and its
  first-stroke controls are the label.  ``beta`` is the per-stroke probability of applying the
  MPC's control instead of the learner's.

Every rollout has its own random stream ``default_rng([seed, KIND_ID, index])``: the flower's phase
seed (``phase_seed_base + index % n_phase_seeds``), an initial offset from rest at the flower, the
plant's mass factor, state-noise level and noise seed.  :func:`policy_rollout` is one chunk of work
(a pure function of the spec, the index and the learner file: Dask-ready); :func:`generate_policy_data`
runs the missing chunks in processes, journals each finished one atomically
(``FILE.h5.parts/rollout-NNNNN.npz``; a killed run resumes where it stopped) and writes the HDF5
file (atomically) once all are done.  The result is deterministic for a seed.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from typing import Any

import h5py
import numpy as np

from .._util import FileLock, atomic_write, committed_temp, spawn_context
from .._version import __version__
from ..control import (
    MPCController,
    MPCSettings,
    PlantSimulator,
    PredictionModel,
    SimulatorSettings,
    flower_task,
)
from ..model import STATE_NAMES, MothParams
from ._controller import PolicyController, initial_w_prev, load_policy
from ._features import LABEL_NAMES, LABEL_UNITS, labels_from_controls, policy_input_names, policy_input_units
from ._fly import DIVERGENCE_LIMITS, _lost

__all__ = ["PolicyDataSpec", "policy_rollout", "generate_policy_data", "read_policy_data",
           "POLICY_DATA_FORMAT", "NOISE_UNIT"]

POLICY_DATA_FORMAT = "moth_ocp.policy_data"
POLICY_DATA_VERSION = 1
KIND_ID = {"mpc": 1, "dagger": 2}
# The CLI's --noise unit: state noise std per period (x, xdot, y, ydot, theta, thetadot, phi, phidot).
NOISE_UNIT = (1e-3, 1e-1, 1e-3, 1e-1, 1e-3, 1e-1, 1e-3, 1e-1)
_OK_STATUS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_STATE_UNITS = ("cm", "cm/s", "cm", "cm/s", "rad", "rad/s", "rad", "rad/s")


@dataclass(frozen=True)
class PolicyDataSpec:
    """What one dataset holds.

    kind: "mpc" or "dagger"; n_rollouts; duration (s) per rollout; horizon (MPC strokes);
    seed; phase_seed_base, n_phase_seeds: the flower phase seeds used (default 0..99, held out
    from the benchmark's 1000..); mass_factor, noise (ranges, uniform; noise in the CLI's
    ``--noise`` unit :data:`NOISE_UNIT`); nominal_fraction: share of rollouts with the nominal moth
    and no noise; offset_pos (cm), offset_vel (cm/s), offset_theta (rad): half-widths of the uniform
    initial offsets; beta (dagger): probability per stroke of applying the MPC's control;
    policy_sha256: the learner file's digest (dagger; checked on resume).
    """

    kind: str = "mpc"
    n_rollouts: int = 100
    duration: float = 1.5
    horizon: int = 4
    seed: int = 0
    phase_seed_base: int = 0
    n_phase_seeds: int = 100
    mass_factor: tuple[float, float] = (0.85, 1.25)
    noise: tuple[float, float] = (0.0, 1.5)
    nominal_fraction: float = 0.25
    offset_pos: float = 0.3
    offset_vel: float = 5.0
    offset_theta: float = 0.05
    beta: float = 0.0
    policy_sha256: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KIND_ID:
            raise ValueError(f"PolicyDataSpec.kind must be one of {sorted(KIND_ID)}, got {self.kind!r}")
        for name in ("n_rollouts", "horizon", "n_phase_seeds"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"PolicyDataSpec.{name} must be a positive integer, got {v!r}")
        if not (isinstance(self.duration, (int, float)) and math.isfinite(self.duration)
                and self.duration >= 0.02):
            raise ValueError(f"PolicyDataSpec.duration must be >= 0.02 s, got {self.duration!r}")
        for name in ("mass_factor", "noise"):
            lo, hi = (float(a) for a in getattr(self, name))
            if not (0 <= lo <= hi) or (name == "mass_factor" and lo <= 0):
                raise ValueError(f"PolicyDataSpec.{name} must be a range 0 <= low <= high, got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, (lo, hi))
        if not 0.0 <= self.beta <= 1.0 or not 0.0 <= self.nominal_fraction <= 1.0:
            raise ValueError("PolicyDataSpec.beta and nominal_fraction must be in [0, 1]")
        if self.kind == "dagger" and not self.policy_sha256:
            raise ValueError("PolicyDataSpec: a dagger dataset needs the learner's policy_sha256")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mass_factor"], d["noise"] = list(self.mass_factor), list(self.noise)
        return d


def _sha256(path) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _draws(spec: PolicyDataSpec, index: int) -> dict:
    rng = np.random.default_rng([spec.seed, KIND_ID[spec.kind], index])
    nominal = rng.random() < spec.nominal_fraction
    mf = 1.0 if nominal else float(rng.uniform(*spec.mass_factor))
    noise = 0.0 if nominal else float(rng.uniform(*spec.noise))
    off = np.zeros(8)
    off[0], off[2] = rng.uniform(-spec.offset_pos, spec.offset_pos, 2)
    off[1], off[3] = rng.uniform(-spec.offset_vel, spec.offset_vel, 2)
    off[4] = rng.uniform(-spec.offset_theta, spec.offset_theta)
    off[6] = off[4]
    return {"phase_seed": spec.phase_seed_base + index % spec.n_phase_seeds, "mass_factor": mf,
            "noise": noise, "offset": off, "plant_seed": int(rng.integers(2**31)),
            "beta_seed": int(rng.integers(2**31))}


def plant_params(mass_factor: float) -> MothParams:
    p = MothParams()
    if mass_factor != 1.0:
        p = p.replace(rho_head=p.rho_head * mass_factor, rho_butt=p.rho_butt * mass_factor)
    return p


def policy_rollout(spec: PolicyDataSpec, index: int, policy_path: str | None = None) -> dict:
    """One rollout (one chunk of work): arrays inputs (n, 9 + 5 H), labels (n, 3), state (n, 8),
    t (n,), u (n, 3) applied, mpc_ok (n,) bool, mpc_iterations (n,), and the rollout's draws.
    Deterministic for (spec, index, learner)."""
    d = _draws(spec, index)
    H = spec.horizon
    task = flower_task(duration=spec.duration, phase_seed=d["phase_seed"])
    model = PredictionModel()
    dt = model.params.dt
    mpc = MPCController(model, MPCSettings(horizon=H))
    sim = PlantSimulator(SimulatorSettings(params=plant_params(d["mass_factor"]),
                                           noise_std=tuple(d["noise"] * s for s in NOISE_UNIT),
                                           seed=d["plant_seed"]))
    learner = None
    if spec.kind == "dagger":
        if policy_path is None:
            raise ValueError("policy_rollout: a dagger rollout needs the learner's policy file")
        learner = PolicyController(load_policy(policy_path), sparse=False)
    brng = np.random.default_rng(d["beta_seed"])
    x = task.x0 + d["offset"]
    w_prev = initial_w_prev(x, model.params)
    n = int(round(spec.duration / dt))
    keys = ("inputs", "labels", "state", "t", "u", "mpc_ok", "mpc_iterations")
    rows: dict[str, list] = {k: [] for k in keys}
    from ._features import policy_inputs

    for k in range(n):
        t = k * dt
        goal = task.goal(t + dt * np.arange(1, H + 1))
        if mpc._x is not None:
            mpc._w_prev = w_prev  # the control actually applied last
        u_mpc = mpc.step(x, t, goal)
        label = np.asarray(mpc._w_prev, np.float64).copy()
        rows["inputs"].append(policy_inputs(x, goal, w_prev))
        rows["labels"].append(label)
        rows["state"].append(x.copy())
        rows["t"].append(t)
        rows["mpc_ok"].append(mpc.last_status in _OK_STATUS)
        rows["mpc_iterations"].append(mpc.last_iterations)
        if learner is not None and brng.random() >= spec.beta:
            learner._w_prev = w_prev
            u = learner.step(x, t, goal)
        else:
            u = u_mpc
        rows["u"].append(np.asarray(u, np.float64))
        w_prev = labels_from_controls(u)
        try:
            x = sim.advance(x, u, dt)
        except RuntimeError:
            break
        if _lost(x - task.goal([t + dt])[0], DIVERGENCE_LIMITS):
            break
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["inputs"] = out["inputs"].reshape(-1, 9 + 5 * H)
    out["labels"] = out["labels"].reshape(-1, 3)
    out["state"] = out["state"].reshape(-1, 8)
    out["u"] = out["u"].reshape(-1, 3)
    out["mpc_ok"] = out["mpc_ok"].astype(bool)
    out["mpc_iterations"] = out["mpc_iterations"].astype(np.int32)
    out["draws"] = np.array([d["phase_seed"], d["mass_factor"], d["noise"], *d["offset"]], np.float64)
    return out


def _rollout_job(spec_dict: dict, index: int, policy_path: str | None) -> tuple[int, dict]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return index, policy_rollout(PolicyDataSpec(**spec_dict), index, policy_path)


def _part(journal: str, i: int) -> str:
    return os.path.join(journal, f"rollout-{i:05d}.npz")


_PART_KEYS = ("inputs", "labels", "state", "t", "u", "mpc_ok", "mpc_iterations", "draws")


def _read_part(p: str) -> dict | None:
    try:
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in _PART_KEYS}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


class _Progress:
    """tqdm with a total on a terminal, plain periodic lines otherwise."""

    def __init__(self, total: int, desc: str, done: int = 0, every: float = 10.0, stream=None):
        self.total, self.n, self.desc, self.every = total, done, desc, every
        self.stream = sys.stderr if stream is None else stream
        self.t0 = self.last = time.monotonic()
        self.bar = None
        if getattr(self.stream, "isatty", lambda: False)():
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=done, desc=desc, file=self.stream)
            except ImportError:
                self.bar = None

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.bar is not None:
            self.bar.update(k)
            return
        now = time.monotonic()
        if now - self.last >= self.every or self.n >= self.total:
            self.last = now
            print(f"{self.desc}: {self.n}/{self.total} ({now - self.t0:.0f} s)", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def generate_policy_data(spec: PolicyDataSpec, path: str | os.PathLike[str], *,
                         policy_path: str | None = None, workers: int = 1, command: str = "",
                         progress: bool = True) -> str:
    """Write the dataset ``path`` (HDF5) for ``spec``; resumes from ``path + '.parts/'``.

    A finished file with the same spec is kept as is.  workers: processes (1 = in this process).
    command: recorded as provenance.  Returns the path.
    """
    path = os.fspath(path)
    if spec.kind == "dagger":
        if policy_path is None or not os.path.exists(policy_path):
            raise FileNotFoundError(f"dagger data needs the learner policy file, got {policy_path!r}")
        if _sha256(policy_path) != spec.policy_sha256:
            raise ValueError(f"{policy_path} does not match the spec's policy_sha256")
    manifest: dict[str, Any] = {"format": POLICY_DATA_FORMAT, "version": POLICY_DATA_VERSION,
                                "spec": spec.to_dict()}
    if os.path.exists(path):
        with h5py.File(path, "r") as f:
            if json.loads(f.attrs.get("manifest", "{}")) == manifest:
                return path
        raise ValueError(f"{path} exists and was made with other settings; remove it or choose another path")
    journal = path + ".parts"
    os.makedirs(journal, exist_ok=True)
    with FileLock(journal, f"another process is writing {journal} right now", create=False):
        mpath = os.path.join(journal, "manifest.json")
        if os.path.exists(mpath):
            with open(mpath) as fh:
                old = json.load(fh)
            if old != manifest:
                diff = [f"{k}: journal {old['spec'].get(k)!r} vs now {v!r}"
                        for k, v in manifest["spec"].items()
                        if old.get("spec", {}).get(k) != v]
                raise ValueError(f"{journal} belongs to a run with other settings ({'; '.join(diff)}); "
                                 "remove it to start over")
        else:
            atomic_write(mpath, lambda fh: fh.write(json.dumps(manifest, sort_keys=True).encode()))
        todo = [i for i in range(spec.n_rollouts) if _read_part(_part(journal, i)) is None]
        bar = _Progress(spec.n_rollouts, f"policy data ({spec.kind})", spec.n_rollouts - len(todo)) \
            if progress else None

        def save(i: int, r: dict) -> None:
            atomic_write(_part(journal, i), lambda fh: np.savez(fh, **{k: r[k] for k in _PART_KEYS}))
            if bar is not None:
                bar.update()

        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                save(i, policy_rollout(spec, i, policy_path))
        else:
            with ProcessPoolExecutor(min(workers, len(todo)), mp_context=spawn_context()) as ex:
                futs = [ex.submit(_rollout_job, spec.to_dict(), i, policy_path) for i in todo]
                for fu in as_completed(futs):
                    i, r = fu.result()
                    save(i, r)
        if bar is not None:
            bar.close()
        parts = [_read_part(_part(journal, i)) for i in range(spec.n_rollouts)]
        _write_h5(path, spec, manifest, parts, command)
    return path


def _write_h5(path: str, spec: PolicyDataSpec, manifest: dict, parts: list, command: str) -> None:
    H = spec.horizon
    cat = {k: np.concatenate([p[k] for p in parts]) for k in _PART_KEYS if k != "draws"}
    rollout = np.concatenate([np.full(len(p["t"]), i, np.int32) for i, p in enumerate(parts)])
    stroke = np.concatenate([np.arange(len(p["t"]), dtype=np.int32) for p in parts])
    draws = np.stack([p["draws"] for p in parts])
    with committed_temp(path) as tmp:  # mkstemp: a symlink planted at a predictable name is never followed
        with h5py.File(tmp, "w") as f:
            a = f.attrs
            a["format"], a["format_version"] = POLICY_DATA_FORMAT, POLICY_DATA_VERSION
            a["manifest"] = json.dumps(manifest, sort_keys=True)
            a["spec"] = json.dumps(spec.to_dict(), sort_keys=True)
            a["command"] = command
            a["package_version"] = __version__
            a["n_rows"], a["n_rollouts"], a["horizon"] = len(rollout), spec.n_rollouts, H
            a["seeds"] = json.dumps({"seed": spec.seed, "phase_seeds": [spec.phase_seed_base,
                                     spec.phase_seed_base + spec.n_phase_seeds - 1]})
            a["mpc_settings"] = json.dumps({k: getattr(MPCSettings(horizon=H), k)
                                            for k in MPCSettings.__dataclass_fields__})

            def put(name, arr, names, units, desc):
                ds = f.create_dataset(name, data=arr, compression="gzip", shuffle=True)
                ds.attrs["columns"] = json.dumps(list(names))
                ds.attrs["units"] = json.dumps(list(units))
                ds.attrs["description"] = desc

            put("inputs", cat["inputs"], policy_input_names(H), policy_input_units(H),
                "policy inputs: state without position, previous control, goal over the horizon relative")
            put("labels", cat["labels"], LABEL_NAMES, LABEL_UNITS, "the MPC's first-stroke controls, scaled")
            put("state", cat["state"], STATE_NAMES, _STATE_UNITS, "plant state at the decision")
            put("u", cat["u"], ("F", "alpha", "tau"), ("g*cm/s^2", "rad", "g*cm^2/s^2"), "control applied")
            put("t", cat["t"], ("t",), ("s",), "time of the decision")
            put("mpc_ok", cat["mpc_ok"], ("mpc_ok",), ("1",), "Ipopt solved (succeeded or acceptable)")
            put("mpc_iterations", cat["mpc_iterations"], ("iterations",), ("1",), "Ipopt iterations")
            put("rollout", rollout, ("rollout",), ("1",), "rollout index")
            put("stroke", stroke, ("stroke",), ("1",), "stroke within the rollout")
            put("rollout_draws", draws,
                ("phase_seed", "mass_factor", "noise", *[f"offset_{s}" for s in STATE_NAMES]),
                ("1", "1", "1 (--noise unit)", *_STATE_UNITS), "per rollout: perturbations drawn")


def read_policy_data(path: str | os.PathLike[str]) -> dict:
    """Arrays of a policy dataset (inputs, labels, mpc_ok, rollout, ...) and its attrs; clear errors
    for missing or foreign files."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"policy dataset {path} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path} is not a readable HDF5 file ({e})") from None
    with f:
        if f.attrs.get("format") != POLICY_DATA_FORMAT:
            raise ValueError(f"{path} is not a moth_ocp policy dataset (format {f.attrs.get('format')!r})")
        out = {k: f[k][()] for k in f.keys()}
        out["attrs"] = dict(f.attrs)
    return out
