"""Save/load without pickle, run files, the optimal-sparsity rule and the layer analysis."""

from __future__ import annotations

import zipfile

import h5py
import numpy as np
import pytest

from nets import (
    MLPConfig,
    RunWriter,
    SequenceResult,
    analyze,
    format_report,
    init_stacked,
    load_networks,
    magnitude_masks,
    network_keys,
    optimal_counts,
    optimal_levels,
    read_level,
    read_run,
    save_networks,
)

MLP = MLPConfig(sizes=(10, 16, 16, 7))


@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_networks_round_trip_without_pickle(tmp_path, suffix):
    p = init_stacked(network_keys(3, np.arange(4)), MLP)
    m = magnitude_masks(p, None, 0.6, prune_biases=True)
    meta = {
        "mlp": {
            "sizes": list(MLP.sizes),
            "activation": "tanh",
            "init": "normal",
            "init_scale": 0.2,
            "bias_init": 0.0,
        },
        "note": "x",
    }
    import os

    old = os.umask(0o027)  # the file gets the mode of an ordinary new file, not mkstemp's 0600
    try:
        path = save_networks(tmp_path / f"n{suffix}", p, m, meta, extra={"batch_loss": np.ones((5, 4))})
    finally:
        os.umask(old)
    assert (os.stat(path).st_mode & 0o777) == 0o640
    q, mq, meta2, extra = load_networks(path, with_extra=True)
    assert meta2 == meta and extra["batch_loss"].shape == (5, 4)
    for a, b in zip(
        p.weights + p.biases + m.weights + m.biases,
        q.weights + q.biases + mq.weights + mq.biases,
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:  # would raise on any object (pickled) array
            assert all(z[k].dtype != object for k in z.files)
        assert zipfile.is_zipfile(path)
    with pytest.raises(ValueError, match="not a networks file"):
        bad = tmp_path / f"bad{suffix}"
        if suffix == ".npz":
            np.savez(bad, W0=np.zeros(3))
        else:
            h5py.File(bad, "w").close()
        load_networks(bad)


def test_optimal_sparsity_rule_on_a_constructed_table():
    t = 1e-3
    loss = np.array(
        [
            [5e-4, 6e-4, 8e-4, 2e-3, 5e-3],  # last level under: 2
            [5e-4, 2e-3, 9e-4, 3e-3, 1e-2],  # not contiguous: most pruned under is 2
            [2e-3, 3e-3, 4e-3, 5e-3, 6e-3],  # never: excluded (-1)
            [1e-3, 1e-3, 1e-3, 1e-3, 1e-3],  # at threshold counts: 4
            [5e-4, np.nan, 7e-4, np.nan, np.nan],  # NaN never counts: 2
            [5e-4, 2e-3, 2e-3, 2e-3, 2e-3],  # only dense: 0
        ]
    )
    lv = optimal_levels(loss, t)
    assert lv.tolist() == [2, 2, -1, 4, 2, 0]
    assert optimal_counts(lv, 5).tolist() == [1, 0, 3, 0, 1]


def _fake_run(path, ids, sparsity, val, rng):
    P, L = val.shape
    w = RunWriter(path, MLP, ids, sparsity)
    p = init_stacked(network_keys(0, ids), MLP)
    m = None
    for lvl, s in enumerate(sparsity):
        m = magnitude_masks(p, m, s) if s > 0 else magnitude_masks(p, None, 0.0)
        w.write_level(lvl, p, m)
    res = SequenceResult(
        np.asarray(sparsity),
        val * 0.9,
        val,
        val * 1.1,
        np.ones((P, L), np.int64),
        np.zeros((P, L), bool),
        [rng.random((7, P)).astype(np.float32) for _ in range(L)],
    )
    return w.finish(res, {"data": {"input_names": [f"in{j}" for j in range(10)]}})


def test_run_files_and_analysis(tmp_path):
    rng = np.random.default_rng(0)
    sparsity = [0.0, 0.5, 0.9]
    v1 = np.array([[5e-4, 6e-4, 2e-3], [5e-4, 8e-4, 9e-4], [3e-3, 3e-3, 3e-3]])
    v2 = np.array([[5e-4, 7e-4, 5e-3], [4e-4, 6e-4, 8e-3]])
    _fake_run(tmp_path / "batch_00000.h5", np.arange(3), sparsity, v1, rng)
    _fake_run(tmp_path / "batch_00001.h5", np.arange(3, 5), sparsity, v2, rng)
    r = read_run(tmp_path / "batch_00000.h5")
    np.testing.assert_array_equal(r.val_loss, v1)
    assert len(r.batch_losses) == 3 and r.has_weights
    p, m = read_level(tmp_path / "batch_00001.h5", 1, rows=[1])
    assert p.weights[0].shape == (1, 10, 16) and m.weights[1].sum() == 128
    a = analyze(tmp_path, threshold=1e-3)
    assert a["n_networks"] == 5 and a["never_under_threshold"] == 1
    assert a["optimal_count"] == {"0.00": 0, "0.50": 3, "0.90": 1}
    assert a["analysed_level"] == 1 and a["n_analysed"] == 3
    assert a["median_dense_loss"] == pytest.approx(5e-4)
    t = a["layer_table"]
    assert [x["mean_remaining"] for x in t] == [80, 128, 56] and all(x["variance"] == 0 for x in t)
    assert [c["input"] for c in a["input_connections"]][:2] == ["in0", "in1"]
    assert sum(c["mean"] for c in a["input_connections"]) == pytest.approx(80)
    with pytest.raises(FileNotFoundError):
        analyze(tmp_path / "nothing")


def test_relative_threshold_picks_levels_from_the_median_dense_loss(tmp_path):
    from nets import PAPER, PAPER_RELATIVE_THRESHOLD

    ratio = PAPER["threshold"] / PAPER["median_dense_loss"]
    assert PAPER_RELATIVE_THRESHOLD == pytest.approx(ratio, abs=5e-3) == 1.27
    rng = np.random.default_rng(0)
    sparsity = [0.0, 0.5, 0.9]
    # dense losses 1e-2, 2e-2, 3e-2: median 2e-2; at 1.27 x that the threshold is 2.54e-2
    val = np.array([[1e-2, 2e-2, 3e-2], [2e-2, 2.5e-2, 2.5e-2], [3e-2, 4e-2, 5e-2]])
    _fake_run(tmp_path / "batch_00000.h5", np.arange(3), sparsity, val, rng)
    absolute = analyze(tmp_path, threshold=1e-3)
    assert absolute["threshold_rule"] == "absolute" and absolute["never_under_threshold"] == 3
    assert absolute["relative_threshold"] is None and absolute["analysed_level"] == -1
    a = analyze(tmp_path, relative_threshold=1.27)
    assert a["threshold_rule"] == "relative x median dense loss" and a["relative_threshold"] == 1.27
    assert a["median_dense_loss"] == pytest.approx(2e-2)
    assert a["threshold"] == pytest.approx(1.27 * 2e-2)
    assert a["optimal_level"] == {0: 1, 1: 2, 2: -1}
    assert a["optimal_count"] == {"0.00": 0, "0.50": 1, "0.90": 1} and a["never_under_threshold"] == 1
    assert a["analysed_level"] == 1 and a["n_analysed"] == 1  # tie between levels: the first
    same = analyze(tmp_path, threshold=1.27 * 2e-2)  # the absolute rule at that value agrees
    assert same["optimal_level"] == a["optimal_level"] and same["threshold_rule"] == "absolute"
    # the relative rule ignores `threshold`, and it scales the chosen split's dense loss (test = 1.1 x val)
    both = analyze(tmp_path, threshold=1.0, relative_threshold=1.27)
    assert both["threshold"] == pytest.approx(a["threshold"])
    t = analyze(tmp_path, split="test", relative_threshold=1.27)
    assert t["threshold"] == pytest.approx(1.27 * 2.2e-2) and t["optimal_level"] == a["optimal_level"]
    assert "1.27 x median dense loss" in format_report(a)
    with pytest.raises(ValueError, match="relative_threshold"):
        analyze(tmp_path, relative_threshold=0.0)


def test_dataset_reader_rejects_bad_files(tmp_path):
    import shutil

    import moth_ocp as mo
    from moth_ocp import load_network_data as load_data

    good = tmp_path / "good.h5"
    mo.generate_dataset(good, mo.DatasetSpec(n=300, seed=1))
    cols7, nan17 = tmp_path / "a.h5", tmp_path / "b.h5"
    shutil.copy(good, cols7)
    shutil.copy(good, nan17)
    with h5py.File(cols7, "a") as f:  # wrong columns
        x = f["x0"][:, :7]
        del f["x0"]
        f["x0"] = x
    with h5py.File(nan17, "a") as f:  # a NaN on a certified row
        f["xf"][17, 2] = np.nan
    with pytest.raises(ValueError, match=r"'x0' has shape \(300, 7\), expected \(300, 8\)"):
        load_data(cols7)
    with pytest.raises(ValueError, match="row 17, xf column 2"):
        load_data(nan17)
    with pytest.raises(FileNotFoundError):
        load_data(tmp_path / "missing.h5")
