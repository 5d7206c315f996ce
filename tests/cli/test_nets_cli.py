"""`moth-ocp train | prune | montecarlo | analyze` end to end on a small generated dataset."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from moth_ocp.cli import main

NET = ["--hidden", "8,8", "--batch-size", "32", "--max-epochs", "1"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from moth_ocp.data import DatasetSpec, generate_dataset

    out = tmp_path_factory.mktemp("data") / "d.h5"
    generate_dataset(
        out, DatasetSpec(n=500, seed=3, method="reference", rtol=1e-8, atol=1e-8), chunk_size=500
    )
    return out


def test_train_prune_montecarlo_analyze(dataset, tmp_path, capsys):
    nets = tmp_path / "nets.h5"
    assert main(["train", "--data", str(dataset), "--networks", "2", "--out", str(nets), *NET]) == 0
    with h5py.File(nets) as f:
        assert f["W0"].shape == (2, 10, 8) and f.attrs["format"] == "nets.networks"
    err = capsys.readouterr().err  # not a terminal: plain lines with a total, one unit
    assert "\r" not in err and "train 2 nets: 11/11 step (100%)" in err and "done in" in err
    run = tmp_path / "run.h5"
    assert (
        main(
            [
                "prune",
                "--data",
                str(dataset),
                "--trained",
                str(nets),
                "--schedule",
                "0.5,0.9",
                "--out",
                str(run),
                *NET,
            ]
        )
        == 0
    )
    with h5py.File(run) as f:
        assert f["loss/val"].shape == (2, 3) and f["masks/W1"].shape == (2, 3, 8, 8)
        assert int(f["masks/W1"][0, 2].sum()) == 64 - round(0.9 * 64)
    mc = tmp_path / "mc"
    args = [
        "montecarlo",
        "--data",
        str(dataset),
        "--networks",
        "3",
        "--parallel",
        "2",
        "--seed",
        "1",
        "--schedule",
        "0.5,0.9",
        "--out",
        str(mc),
        *NET,
    ]
    assert main(args) == 0
    files = sorted(p.name for p in mc.glob("batch_*.h5"))
    assert files == ["batch_00000.h5", "batch_00001.h5"]
    stamp = (mc / "batch_00000.h5").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 0  # resume: nothing left to do
    assert "done, skipped" in capsys.readouterr().err
    assert (mc / "batch_00000.h5").stat().st_mtime_ns == stamp
    # other settings in the same directory are refused, naming the field
    assert main([*args[: -len(NET)], "--hidden", "8,9", "--batch-size", "32", "--max-epochs", "1"]) == 2
    assert "mlp.sizes" in capsys.readouterr().err
    assert main(["analyze", str(mc), "--threshold", "1.0"]) == 0
    a = json.loads((mc / "analysis.json").read_text())
    assert a["n_networks"] == 3 and len(a["loss_by_level"]) == 3
    assert a["optimal_count"]["0.90"] + a["never_under_threshold"] <= 3


def test_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f["x0"] = np.zeros((10, 7))
    assert main(["train", "--data", str(bad), "--out", str(tmp_path / "n.h5"), *NET]) == 2
    assert "error" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "none.h5"), "--out", str(tmp_path / "n.h5"), *NET]) == 2


@pytest.mark.parametrize("protocol", ["paper", "improved"])
def test_montecarlo_protocol(dataset, tmp_path, protocol):
    """--protocol selects the named procedure; changed flags override it; analyze uses its split."""
    mc = tmp_path / protocol
    args = ["montecarlo", "--data", str(dataset), "--networks", "2", "--parallel", "2",
            "--protocol", protocol, "--schedule", "0.5", "--hidden", "8,8", "--batch-size", "32",
            "--eval-train-rows", "100", "--dense-batches", "20", "--level-batches", "10", "--out", str(mc)]
    assert main(args) == 0
    manifest = json.loads((mc / "manifest.json").read_text())
    cfg = manifest["config"]
    assert cfg["mlp"]["sizes"] == [10, 8, 8, 7] and cfg["train"]["batch_size"] == 32
    assert cfg["prune"]["schedule"] == [0.5] and cfg["prune"]["level_batches"] == 10
    assert manifest["data"]["protocol"] == protocol
    if protocol == "paper":
        assert cfg["train"]["stop_rule"] == "joint" and cfg["prune"]["mask_rule"] == "rebuild"
        assert manifest["data"]["optimality_split"] == "train"
    else:
        assert cfg["prune"]["mask_rule"] == "monotone" and cfg["prune"]["min_output_inputs"] == 1
        assert cfg["train"]["stop_rule"] == "network" and cfg["mlp"]["init"] == "normal"
        assert manifest["data"]["optimality_split"] == "val"
    assert main(["analyze", str(mc), "--threshold", "1.0"]) == 0
