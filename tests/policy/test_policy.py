"""The policy pipeline: imitation data (determinism, resume), training + pruning, the policy
controller in closed loop, the new `moth-ocp mpc` flags and bad inputs."""

import hashlib
import json
import math
import os

import h5py
import numpy as np
import pytest

from moth_ocp import control, policy
from moth_ocp.cli import main
from moth_ocp.data import MinMaxScaler
from moth_ocp.inference import SparseConfig

TINY = policy.PolicyDataSpec(kind="mpc", n_rollouts=3, duration=0.06, horizon=2)


def _arrays(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f.keys()}, dict(f.attrs)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    d = tmp_path_factory.mktemp("pdata")
    path = str(d / "a.h5")
    policy.generate_policy_data(TINY, path, workers=1, command="test", progress=False)
    return path


def _tiny_policy(horizon=2, seed=0):
    rng = np.random.default_rng(seed)
    sizes = (9 + 5 * horizon, 16, 3)
    ws = [rng.normal(0, 0.3, (a, b)) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    for w in ws:  # prune 90 %
        w[np.abs(w) < np.quantile(np.abs(w), 0.9)] = 0.0
    bs = [np.zeros(b) for b in sizes[1:]]
    xs = MinMaxScaler(np.full(sizes[0], -10.0), np.full(sizes[0], 10.0))
    ys = MinMaxScaler(np.array([-0.1, 0.0, -0.1]), np.array([0.1, 0.3, 0.1]))
    return policy.Policy(ws, bs, "tanh", xs, ys, {"horizon": horizon, "command": "test"})


@pytest.fixture(scope="module")
def tiny_policy_file(tmp_path_factory):
    p = str(tmp_path_factory.mktemp("pol") / "tiny_policy.npz")
    policy.save_policy(p, _tiny_policy())
    return p


def test_policy_data_units_provenance_and_determinism(tiny_data, tmp_path):
    a, attrs = _arrays(tiny_data)
    assert attrs["format"] == "moth_ocp.policy_data" and attrs["command"] == "test"
    assert json.loads(attrs["spec"])["n_rollouts"] == 3
    assert a["inputs"].shape == (9, 19) and a["labels"].shape == (9, 3)
    with h5py.File(tiny_data, "r") as f:
        assert json.loads(f["inputs"].attrs["units"])[0] == "cm/s"
        assert len(json.loads(f["inputs"].attrs["columns"])) == 19
    # translation invariance: the inputs hold no absolute position
    assert np.allclose(a["inputs"][:, 9], -a["state"][:, 0])
    # the same seed in two worker processes gives identical data
    b_path = str(tmp_path / "b.h5")
    policy.generate_policy_data(TINY, b_path, workers=2, command="test", progress=False)
    b, _ = _arrays(b_path)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    other = policy.PolicyDataSpec(kind="mpc", n_rollouts=1, duration=0.06, horizon=2, seed=1)
    c, _ = _arrays(policy.generate_policy_data(other, str(tmp_path / "c.h5"), progress=False))
    assert not np.array_equal(c["inputs"], a["inputs"][:3])


def test_policy_data_resumes_after_interruption(tiny_data, tmp_path):
    import shutil

    path = str(tmp_path / "r.h5")
    shutil.copytree(tiny_data + ".parts", path + ".parts")
    # as a killed run leaves it: no final file, one rollout missing, a half-written part
    os.remove(path + ".parts/rollout-00001.npz")
    with open(path + ".parts/rollout-00002.npz", "wb") as fh:
        fh.write(b"PK\x03\x04 truncated")
    policy.generate_policy_data(TINY, path, workers=1, command="test", progress=False)
    a, _ = _arrays(tiny_data)
    r, _ = _arrays(path)
    for k in a:
        assert np.array_equal(a[k], r[k]), k
    # a journal of other settings is refused, not mixed
    spec2 = policy.PolicyDataSpec(kind="mpc", n_rollouts=3, duration=0.06, horizon=2, seed=5)
    os.remove(path)
    with pytest.raises(ValueError, match="other settings"):
        policy.generate_policy_data(spec2, path, progress=False)


def test_train_prune_and_fly(tiny_data, tmp_path):
    cfg = policy.PolicyTrainConfig(hidden=(8,), n_networks=2, schedule=(0.9,), level_epochs=1,
                                   max_epochs=2, batch_size=4, val_fraction=0.34)
    out = str(tmp_path / "p.npz")
    pol = policy.train_policy([tiny_data], out, cfg, command="test", log=lambda s: None,
                              dense_path=str(tmp_path / "p_dense.npz"),
                              every_network=str(tmp_path / "p_net{}.npz"))
    assert pol.sparsity >= 0.9 - 1e-9 and pol.horizon == 2 and pol.meta["command"] == "test"
    each = [policy.load_policy(str(tmp_path / f"p_net{i}.npz")) for i in range(2)]  # every trained network
    kept = each[pol.meta["chosen_network"]]
    assert all(np.array_equal(a, b) for a, b in zip(kept.weights, pol.weights, strict=True))
    assert all(q.sparsity >= 0.9 - 1e-9 for q in each)
    assert not np.array_equal(each[0].weights[0], each[1].weights[0])
    dense = policy.load_policy(str(tmp_path / "p_dense.npz"))  # the same network before pruning
    assert dense.sparsity < 0.5 and dense.meta["sizes"] == pol.meta["sizes"] and dense.meta["pruned"] is False
    assert not pol.prev_control_input and pol.meta["sizes"][0] == 6 + 5 * 2  # the default: no w_prev
    ctl = policy.PolicyController(out)
    x = control.flower_task(phase_seed=3).x0
    z = policy.policy_inputs(x, np.tile(x, (2, 1)), policy.initial_w_prev(x, ctl.model.params),
                             prev_control=False)
    assert np.allclose(ctl.net.predict_one(z), pol.predict_dense(z[None])[0], atol=1e-6)  # float32 kernel
    task = control.flower_task(duration=0.1, phase_seed=7)
    res, s = policy.fly(task, ctl)
    assert s["strokes"] == 5 and res.u.shape[1] == 3
    assert s["stroke_time_median_s"] < 1e-3  # a sparse network, not an optimiser
    assert isinstance(s["diverged"], bool)


def test_train_drift_asinh_scalings(tiny_data, tmp_path):
    """Training with the drift features and the asinh input and label scalings: the file records
    them, and the controller (one C call) gives the numpy reference's controls."""
    cfg = policy.PolicyTrainConfig(hidden=(8,), n_networks=1, schedule=(0.9,), level_epochs=1, max_epochs=2,
                                   batch_size=4, val_fraction=0.34, input_features="drift",
                                   input_scaling="asinh", label_scaling="asinh")
    out = str(tmp_path / "p.npz")
    pol = policy.train_policy([tiny_data], out, cfg, command="test", log=lambda s: None)
    assert pol.features == "drift" and pol.compress is not None and pol.out_compress is not None
    assert pol.meta["input_names"][7] == "dy_g1-1dt*ydot"
    ctl = policy.PolicyController(out)
    task = control.flower_task(duration=0.1, phase_seed=7)
    x = task.x0 + 0.01
    goal = task.goal(0.02 * np.arange(1, 3))
    u = ctl.step(x, 0.0, goal)
    ref = policy.controls_from_labels(pol.predict_dense(policy.policy_inputs(x, goal, None, False)[None])[0])
    assert np.allclose(u, ref, rtol=1e-5)  # float32 inside the kernel
    with pytest.raises(ValueError, match="label_scaling"):
        policy.PolicyTrainConfig(label_scaling="log")


@pytest.mark.parametrize("prev", [True, False])
def test_controller_inputs_match_features(prev):
    """The controller's in-place input buffer equals policy_inputs, with and without the previous
    control; a file without the 'prev_control_input' key (the first policies) takes it."""
    pol = _tiny_policy()
    if not prev:
        pol.weights[0] = np.delete(pol.weights[0], [6, 7, 8], axis=0)
        pol.x_scaler = MinMaxScaler(np.full(16, -10.0), np.full(16, 10.0))
        pol.meta["prev_control_input"] = False
    ctl = policy.PolicyController(pol, sparse=False)
    assert ctl.policy.prev_control_input is prev
    task = control.flower_task(duration=0.1, phase_seed=11)
    x = task.x0 + np.arange(8) * 0.01
    goal = task.goal(0.02 * np.arange(1, 3))
    ctl._w_prev = np.array([0.1, 0.2, -0.3])
    z = ctl.inputs(x, goal).copy()
    assert np.array_equal(z, policy.policy_inputs(x, goal, ctl._w_prev, prev_control=prev))
    assert len(z) == (19 if prev else 16) == len(policy.policy_input_names(2, prev))


@pytest.mark.parametrize("compress", [False, True])
def test_drift_features_controller_and_paths_agree(compress, tmp_path):
    """The "drift" feature set: the controller's buffer equals transform_inputs of policy_inputs
    (goal relative to the coasting moth, velocity errors), then the asinh compression if the policy
    has one (kept through save/load); the numpy reference, the SELL kernel ("c", the default) and
    the CasADi code give the same controls; a bad feature set is named."""
    pol = _tiny_policy()
    pol.weights[0] = np.delete(pol.weights[0], [6, 7, 8], axis=0)
    pol.x_scaler = MinMaxScaler(np.full(16, -10.0), np.full(16, 10.0))
    pol.meta.update(prev_control_input=False, input_features="drift")
    if compress:
        pol.compress = (np.linspace(-1, 1, 16), np.linspace(0.5, 2.0, 16))
        pol.out_compress = (np.array([0.04, 0.04, -0.2]), np.array([0.05, 0.06, 0.3]))
        policy.save_policy(tmp_path / "c.npz", pol)
        pol = policy.load_policy(tmp_path / "c.npz")
        assert pol.compress is not None and pol.compress[1][-1] == 2.0 and pol.out_compress[1][2] == 0.3
    task = control.flower_task(duration=0.1, phase_seed=12)
    x = task.x0 + np.array([0.1, 3.0, -0.2, 20.0, 0.05, 1.5, 0.02, -0.7])
    goal = task.goal(0.02 * np.arange(1, 3))
    raw = policy.policy_inputs(x, goal, None, prev_control=False)
    z = policy.transform_inputs(raw[None], 2, False, "drift")[0]
    assert z[6 + 1] == pytest.approx(raw[6 + 1] - 0.02 * x[3])  # dy_g1 - dt * ydot
    assert z[6 + 5 + 1] == pytest.approx(raw[6 + 5 + 1] - 0.04 * x[3])  # dy_g2 - 2 dt * ydot
    assert z[6 + 3] == pytest.approx(raw[6 + 3] - x[3])  # ydot_g1 - ydot
    assert z[6 + 4] == pytest.approx(raw[6 + 4] - 0.02 * x[5])  # dtheta_g1 - dt * thetadot
    if compress:
        z = np.arcsinh((z - pol.compress[0]) / pol.compress[1])
    assert np.allclose(pol.network_inputs(raw[None])[0], z, rtol=0, atol=1e-12)
    us = []
    for kw, path in (({"sparse": False}, "numpy"), ({}, "c-step"),
                     ({"config": SparseConfig(single_query="sx")}, "sx")):
        ctl = policy.PolicyController(pol, **kw)
        assert ctl.compute_path == path
        assert np.allclose(ctl.inputs(x, goal), z, rtol=0, atol=1e-12)
        us.append(ctl.step(x, 0.0, goal))
        w = ctl.last_w.copy()
        bad = x.copy()
        bad[3] = np.nan  # a non-finite input keeps the previous control
        assert np.allclose(ctl.step(bad, 0.02, goal), us[-1]) and np.array_equal(ctl.last_w, w)
    ref = policy.controls_from_labels(pol.predict_dense(raw[None])[0])
    for u in us:  # the default kernel computes in float32
        assert np.allclose(u, ref, rtol=1e-5)
    with pytest.raises(ValueError, match="input features"):
        policy.transform_inputs(raw[None], 2, False, "nope")
    with pytest.raises(ValueError, match="16 columns"):
        policy.transform_inputs(raw[None, :10], 2, False, "drift")


def test_policy_build_end_to_end(tmp_path):
    """`moth-ocp policy build` on tiny settings: MPC data, train + prune, one DAgger round, the
    selection flights, the final file with its command and settings; a rerun resumes (nothing is
    recomputed) and gives the same policy, and so does a build from scratch."""
    out = str(tmp_path / "b")
    argv = ["policy", "build", "--out", out, "--rollouts", "2", "--duration", "0.06", "--dagger-rounds", "1",
            "--dagger-rollouts", "2", "--dagger-duration", "0.06", "--hidden", "8", "--final-hidden", "8",
            "--final-max-epochs", "2", "--final-level-epochs", "1", "--steady-rollouts", "1",
            "--steady-duration", "0.06", "--final-rounds", "1", "--final-candidates", "2",
            "--startup-rounds", "2", "--startup-rollouts", "1", "--startup-duration", "0.06",
            "--networks", "1", "--level-epochs", "1", "--max-epochs", "2", "--batch-size", "2",
            "--workers", "1",
            "--select-seeds", "500", "--select-duration", "0.06", "--copy-to", str(tmp_path / "p.npz")]
    assert main(argv) == 0
    pol = policy.load_policy(str(tmp_path / "p.npz"))
    assert pol.sparsity >= 0.9 and pol.meta["command"].startswith("moth-ocp policy build")
    assert pol.meta["build_settings"]["dagger_rounds"] == 1 and not pol.prev_control_input
    # steady data, then its own DAgger round, whose two networks are both candidates
    finals = ["policy_final0_8_3data.npz", "policy_final1_8_4data_2nets_net0.npz",
              "policy_final1_8_4data_2nets_net1.npz",
              # two start-up rounds (the default is 3): both candidates fly (one rollout each),
              # two networks retrained
              "policy_startup1_8_6data_2nets_net0.npz", "policy_startup1_8_6data_2nets_net1.npz",
              "policy_startup2_8_8data_2nets_net0.npz", "policy_startup2_8_8data_2nets_net1.npz"]
    # the result: the last round's two networks merged into one (their average; hidden widths 2 x 8)
    merged = "policy_startup2_8_8data_2nets_merged.npz"
    assert pol.meta["selection"]["candidates"] == [merged] and "merge" in pol.meta["selection"]["rule"]
    assert pol.meta["merged_from"] == finals[-2:] and pol.meta["merged_members"] == 2
    assert [w.shape for w in pol.weights] == [(26, 16), (16, 3)]
    members = [policy.load_policy(os.path.join(out, f)) for f in finals[-2:]]
    raw = np.random.default_rng(3).normal(0, 1, (5, 26))
    pre = [(m.predict_dense(raw) - m.out_compress[0]) / m.out_compress[1] for m in members]
    assert np.allclose(pol.predict_dense(raw),
                       pol.out_compress[0] + pol.out_compress[1] * np.sinh(np.mean(np.arcsinh(pre), axis=0)))
    settings = pol.meta["build_settings"]
    assert settings["final_rounds"] == 1 and settings["final_candidates"] == 2
    names = sorted(os.listdir(out))
    assert {"data", "policy_round0.npz", "policy_round1.npz", "flower_policy.npz", *finals} <= set(names)
    d = policy.read_policy_data(os.path.join(out, "data", "dagger1.h5"))
    assert d["inputs"].shape == (6, 29) and json.loads(d["attrs"]["spec"])["kind"] == "dagger"
    steady = json.loads(policy.read_policy_data(os.path.join(out, "data", "steady.h5"))["attrs"]["spec"])
    assert steady["nominal_fraction"] == 1.0 and steady["offset_pos"] == 0.0 and steady["duration"] == 0.06
    fd = json.loads(policy.read_policy_data(os.path.join(out, "data", "final_dagger1.h5"))["attrs"]["spec"])
    assert fd["kind"] == "dagger" and fd["beta"] == 0.0
    su = [json.loads(policy.read_policy_data(os.path.join(out, "data", f"startup{r}_{i}.h5"))["attrs"]
                     ["spec"]) for r in (1, 2) for i in range(2)]
    assert [(d["phase_seed_base"], d["n_phase_seeds"], d["duration"], d["seed"]) for d in su] == [
        (3000, 1, 0.06, 200), (3001, 1, 0.06, 201), (13000, 1, 0.06, 210), (13001, 1, 0.06, 211)]
    for d, learner in zip(su, finals[1:5], strict=True):  # round 1: the final round's, round 2: round 1's
        with open(os.path.join(out, learner), "rb") as fh:
            assert d["policy_sha256"] == hashlib.sha256(fh.read()).hexdigest()
    assert pol.meta["data_phase_seeds"] == [[0, 99], [3000, 3001], [13000, 13001]]
    assert policy.data_phase_seeds(pol) == set(range(100)) | {3000, 3001, 13000, 13001}
    final0 = policy.load_policy(os.path.join(out, finals[0]))
    assert final0.meta["train_config"]["lr_schedule"] == "cosine" and final0.out_compress is not None
    kept = ("policy_round0.npz", "policy_round1.npz", *finals, merged)
    stamp = {n: os.path.getmtime(os.path.join(out, n)) for n in kept}
    assert main(argv) == 0  # resumes: the rounds are not retrained
    assert stamp == {n: os.path.getmtime(os.path.join(out, n)) for n in stamp}
    again = policy.load_policy(os.path.join(out, "flower_policy.npz"))
    for a, b in zip(pol.weights + pol.biases, again.weights + again.biases, strict=True):
        assert np.array_equal(a, b)
    # --no-merge: the selection flights choose among every round's candidates (resumed: nothing retrained)
    assert main([*argv[:-2], "--no-merge", "--copy-to", str(tmp_path / "q.npz")]) == 0
    picked = policy.load_policy(str(tmp_path / "q.npz"))
    assert picked.meta["selection"]["candidates"] == ["policy_round0.npz", "policy_round1.npz", *finals]
    assert picked.meta["selection"]["chosen"] in picked.meta["selection"]["candidates"]
    assert "--no-merge" in picked.meta["command"]
    assert stamp == {n: os.path.getmtime(os.path.join(out, n)) for n in stamp}
    # --merge-sparsity: only the last round is retrained, pruned on to 95 % (levels 92, 93, 95); the
    # merges at 90, 92, 93 and 95 % are the selection's candidates
    assert main([*argv[:-2], "--merge-sparsity", "0.95", "--copy-to", str(tmp_path / "r.npz")]) == 0
    thin = policy.load_policy(str(tmp_path / "r.npz"))
    stem = "policy_startup2_8_8data_2nets_to95"
    assert thin.meta["selection"]["candidates"] == [f"{stem}_l{lv}_merged.npz" for lv in (90, 92, 93, 95)]
    lv = thin.meta["selection"]["chosen"].split("_")[-2]
    assert thin.meta["merged_from"] == [f"{stem}_{lv}_net{i}.npz" for i in (0, 1)]
    for i in (0, 1):
        assert policy.load_policy(os.path.join(out, f"{stem}_l95_net{i}.npz")).sparsity >= 0.949
        assert policy.load_policy(os.path.join(out, f"{stem}_l93_net{i}.npz")).sparsity >= 0.929
    assert thin.meta["build_settings"]["merge_sparsity"] == 0.95
    assert stamp == {n: os.path.getmtime(os.path.join(out, n)) for n in stamp}
    # a build from scratch with the same settings is bit-identical (data, training, merge)
    fresh = str(tmp_path / "fresh")
    assert main([fresh if a == out else a for a in argv[:-2]]) == 0
    other = policy.load_policy(os.path.join(fresh, "flower_policy.npz"))
    for a, b in zip(pol.weights + pol.biases + [pol.x_scaler.lo, pol.y_scaler.hi],
                    other.weights + other.biases + [other.x_scaler.lo, other.y_scaler.hi], strict=True):
        assert np.array_equal(a, b)


def test_c_step_fast_path_matches_numpy_over_strokes():
    """After its first stroke the C step runs in one call with little Python; over several strokes
    (inputs as lists, float32 goals and an outside-set previous control on the way) it gives the
    numpy reference's controls; last_w is a copy."""
    pol = _tiny_policy()
    fast, ref = policy.PolicyController(pol), policy.PolicyController(pol, sparse=False)
    assert fast.compute_path == "c-step"
    task = control.flower_task(duration=0.2, phase_seed=9)
    x = task.x0.copy()
    for k in range(6):
        goal = task.goal(0.02 * k + 0.02 * np.arange(1, 3))
        xin, gin = (x.tolist(), goal) if k == 2 else (x, goal.astype(np.float32) if k == 3 else goal)
        if k == 4:  # a DAgger rollout sets the previous control from outside
            fast._w_prev = ref._w_prev = np.array([0.05, 0.3, -0.1])
        u, r = fast.step(xin, 0.02 * k, gin), ref.step(x, 0.02 * k, gin)
        assert np.allclose(u, r, rtol=1e-5, atol=1e-9) and fast.last_solve_time > 0
        w = fast.last_w
        w[0] = 99.0
        assert fast.last_w[0] != 99.0 and np.allclose(fast.last_w, ref.last_w, rtol=1e-5, atol=1e-9)
        x = x + 0.01 * np.arange(8) * (k + 1)
    with pytest.raises(ValueError):
        fast.step(x, 0.2, np.zeros((3, 8)))  # a goal of the wrong size is named, as before


def test_merge_policies_is_the_members_average(tmp_path):
    """merge_policies: K networks of two hidden layers -> one network whose output (before the label
    decompression) is the mean of theirs, hidden layers block-diagonal, sparser than its members;
    the sparse C path flies it like any policy; members that differ are named."""
    rng = np.random.default_rng(7)
    sizes = (19, 12, 10, 3)
    xs = MinMaxScaler(np.full(19, -10.0), np.full(19, 10.0))
    ys = MinMaxScaler(np.array([-0.1, 0.0, -0.1]), np.array([0.1, 0.3, 0.1]))
    oc = (np.array([0.04, 0.04, -0.2]), np.array([0.05, 0.06, 0.3]))
    members = []
    for _ in range(3):
        ws = [rng.normal(0, 0.4, (a, b)) * (rng.random((a, b)) < 0.3)
              for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
        members.append(policy.Policy(ws, [rng.normal(0, 0.1, b) for b in sizes[1:]], "tanh", xs, ys,
                                     {"horizon": 2}, None, oc))
    m = policy.merge_policies(members)
    assert [w.shape for w in m.weights] == [(19, 36), (36, 30), (30, 3)]
    assert m.n_nonzero == sum(p.n_nonzero for p in members) and m.sparsity > max(p.sparsity for p in members)
    assert m.meta["merged_members"] == 3 and np.count_nonzero(m.weights[1][:12, 10:]) == 0
    X = rng.normal(0, 3, (50, 19))
    pre = np.mean([np.arcsinh((p.forward(X) - oc[0]) / oc[1]) for p in members], axis=0)
    assert np.allclose(m.forward(X), oc[0] + oc[1] * np.sinh(pre), rtol=0, atol=1e-12)
    o = policy.order_for_kernel(m)  # the same function, hidden neurons in the kernel's order
    assert np.allclose(o.forward(X), m.forward(X), rtol=0, atol=1e-12) and o.n_nonzero == m.n_nonzero
    assert o.meta["kernel_order"]["steps_after"] <= o.meta["kernel_order"]["steps_before"]
    policy.save_policy(tmp_path / "m.npz", o)
    ctl = policy.PolicyController(str(tmp_path / "m.npz"))
    task = control.flower_task(duration=0.1, phase_seed=5)
    x, goal = task.x0, task.goal(0.02 * np.arange(1, 3))
    raw = policy.policy_inputs(x, goal, policy.initial_w_prev(x, ctl.model.params))
    assert np.allclose(ctl.step(x, 0.0, goal), policy.controls_from_labels(m.predict_dense(raw[None])[0]),
                       rtol=1e-5)
    other = policy.Policy(members[0].weights, members[0].biases, "arctan", xs, ys, {"horizon": 2}, None, oc)
    with pytest.raises(ValueError, match="policy 1 differs from policy 0 in its activation"):
        policy.merge_policies([members[0], other])
    shifted = policy.Policy(members[0].weights, members[0].biases, "tanh", MinMaxScaler(xs.lo - 1, xs.hi), ys,
                            {"horizon": 2}, None, oc)
    with pytest.raises(ValueError, match="input scaler"):
        policy.merge_policies([members[0], shifted])
    with pytest.raises(ValueError, match="no policies"):
        policy.merge_policies([])


@pytest.mark.parametrize("field,value,match", [
    ("final_rounds", -1, "final_rounds must be a non-negative integer"),
    ("steady_rollouts", 1.5, "steady_rollouts must be a non-negative integer"),
    ("steady_duration", 0.0, "steady_duration must be a finite duration"),
    ("final_nominal_fraction", 1.5, r"final_nominal_fraction must be in \[0, 1\]"),
    ("final_lr_schedule", "step", "lr_schedule must be 'constant' or 'cosine'"),
    ("rollouts", 0, "rollouts must be a positive integer"),
    ("startup_rollouts", 0, "startup_rollouts must be a positive integer"),
    ("startup_duration", float("nan"), "startup_duration must be a finite duration"),
    ("startup_rollouts", 3000, r"final_candidates x startup_rollouts must be at most 10000"),
    ("select_seeds", (500, 3001), r"select_seeds \[3001\] are phase seeds of the data"),
    ("merge_candidates", 1, "merge_candidates must be a bool"),
])
def test_build_config_rejects_bad_settings(field, value, match):
    with pytest.raises(ValueError, match=match):
        policy.BuildConfig(**{field: value})


def test_flower_phase_seed():
    zero = control.flower_task(duration=1.0)
    assert np.allclose(zero.x0, control.rest_state()) and zero.goal([0.0])[0, 2] == 0.0
    t = control.flower_task(duration=1.0, phase_seed=1000)
    ph = control.flower_phases(1000)
    assert ph.shape == (11,) and np.all((ph >= 0) & (ph < 2 * math.pi))
    g0 = t.goal([0.0])[0]
    assert t.x0[2] == pytest.approx(g0[2]) and t.x0[2] != 0.0
    assert t.x0[1] == t.x0[3] == t.x0[5] == t.x0[7] == 0.0  # at rest
    assert not np.array_equal(control.flower_phases(1), control.flower_phases(2))


KEYS = ("rms_y_cm", "rms_x_cm", "rms_theta_rad", "rms_y_cm_after_1s", "rms_x_cm_after_1s",
        "rms_theta_rad_after_1s", "stroke_time_median_s", "diverged")


@pytest.mark.parametrize("ctl", ["network", "mpc", "sampling"])
def test_cli_mpc_summary_json(ctl, tiny_policy_file, tmp_path):
    js = str(tmp_path / "s.json")
    argv = ["mpc", "--task", "flower", "--controller", ctl, "--strokes", "2", "--phase-seed", "1000",
            "--summary-json", js, "-o", str(tmp_path / "run.h5"), "--mass-factor", "1.2", "--noise", "1"]
    if ctl == "network":
        argv += ["--network", tiny_policy_file]
    if ctl == "sampling":
        argv += ["--samples", "50"]
    assert main(argv) == 0
    s = json.load(open(js))
    assert all(k in s for k in KEYS) and isinstance(s["diverged"], bool)
    assert s["phase_seed"] == 1000 and s["mass_factor"] == 1.2
    assert math.isnan(s["rms_y_cm_after_1s"]) or s["rms_y_cm_after_1s"] >= 0  # 2 strokes: none after 1 s


def test_cli_bad_network(tmp_path, tiny_policy_file, capsys):
    base = ["mpc", "--task", "flower", "--strokes", "1", "-o", str(tmp_path / "x.h5")]
    assert main(base + ["--controller", "network", "--network", str(tmp_path / "nope.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
    foreign = str(tmp_path / "foreign.npz")
    np.savez(foreign, W0=np.zeros((3, 3)))
    assert main(base + ["--controller", "network", "--network", foreign]) == 2
    assert "not a moth_ocp policy file" in capsys.readouterr().err
    junk = str(tmp_path / "junk.npz")
    open(junk, "wb").write(b"not a zip")
    assert main(base + ["--controller", "network", "--network", junk]) == 2
    assert "not a readable" in capsys.readouterr().err
    assert main(base + ["--controller", "network"]) == 2
    assert "needs --network" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError):
        policy.load_policy(str(tmp_path / "nope.npz"))


def test_report_shows_the_policy(tmp_path):
    from moth_ocp.study import build_report

    r = {"runs": 2, "diverged": 0, "rms_y_cm_after_1s_median": 0.1, "rms_x_cm_after_1s_median": 0.1,
         "rms_theta_rad_after_1s_median": 0.01, "stroke_time_median_s": 5e-5}
    js = {"command": "python -m benchmarks.policy", "policy": "p.npz",
          "policy_command": "moth-ocp policy build",
          "sizes": [29, 128, 128, 3], "sparsity": 0.9, "nonzero_weights": 2047, "dense_weights": 20480,
          "duration_s": 4.0, "seeds": {"data_phase_seeds": [0, 99]},
          "results": {"nominal": {"policy": r, "mpc": dict(r, stroke_time_median_s=0.08), "sampler": {}}}}
    (tmp_path / "policy.json").write_text(json.dumps(js))
    run = {"rms_y_cm": 64.0, "rms_theta_rad": 17.6, "stroke_time_median_s": 1.8, "strokes_flown": 30}
    one = {"command": "python -m benchmarks.one_stroke", "duration_s": 2.0, "divergence_limits": {},
           "network": None,
           "runs": [dict(run, row="exact optimizer, one stroke", diverged=True, diverged_at_s=0.6,
                         inverse_outcomes={"unreachable": 30}),
                    dict(run, row="pruned policy network", diverged=False, diverged_at_s=None)]}
    (tmp_path / "one_stroke.json").write_text(json.dumps(one))
    out = build_report(tmp_path)
    md = (out.parent / "index.md").read_text()
    assert "pruned policy network vs MPC vs sampler" in md and "2047 of 20480" in md
    assert "Why the one-stroke inverse map is not a controller" in md
    assert "yes, at 0.60 s" in md and "unreachable 30" in md


def test_sqp_teacher_matches_the_ipopt_mpc():
    """The fast teacher converges to the Ipopt MPC's first-stroke controls on a few closed-loop
    strokes (both warm-started along the same MPC flight; benchmarks/policy_teacher.py measures it
    on learner states)."""
    task = control.flower_task(duration=0.1, phase_seed=3)
    mpc = control.MPCController()
    teacher = policy.SQPTeacher()
    sim = control.PlantSimulator()
    x, dt = task.x0.copy(), mpc.period
    statuses = []
    for k in range(5):
        goal = task.goal(k * dt + dt * np.arange(1, mpc.H + 1))
        if k:
            teacher._w_prev = mpc._w_prev
        u = mpc.step(x, k * dt, goal)
        u_t = teacher.step(x, k * dt, goal)
        assert np.max(np.abs(teacher.first_controls_scaled - mpc._w_prev)) < 1e-4, k
        statuses.append(teacher.last_status)
        assert np.allclose(u_t[[0, 2]], u[[0, 2]], rtol=1e-3, atol=1.0)
        x = sim.advance(x, u, dt)
    # the first decision is Ipopt's; later ones converge by SQP or, slow at the start-up, fall back
    assert statuses[0] == "ipopt:Solve_Succeeded" and "sqp" in statuses[1:]
    assert set(statuses) <= {"sqp", "ipopt:Solve_Succeeded"}
    with pytest.raises(ValueError, match="tol"):
        policy.SQPTeacher(tol=0)
