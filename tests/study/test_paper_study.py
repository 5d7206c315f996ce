"""The paper-scale study driver (benchmarks/paper_study.py) on a tiny dataset.

The real driver and protocol (the paper's architecture) run with tiny budgets: the JSON report has
the fields the issue asks for, each finished piece leaves a compact committed summary, the report
and a resumed run work from those summaries alone (the large pieces are git-ignored, so a fresh
clone has only the summaries), and the report renders the comparison with the paper.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import nets
from benchmarks import paper_study
from moth_ocp.cli import main as cli

TINY = ["--set", "train.min_batches=4", "--set", "train.window=2", "--set", "train.check_every=2",
        "--set", "train.block=2", "--set", "train.batch_size=64", "--set", "train.eval_rows=256"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper_study")
    ds = d / "data.h5"
    assert cli(["generate", "--out", str(ds), "--n", "500", "--seed", "3", "--workers", "1", "--quiet"]) == 0
    argv = ["--protocol", "paper", "--train", str(ds), "--networks", "2", "--parallel", "1", "--seed", "0",
            "--out", str(d / "out"), "--json", str(d / "rep" / "paper_study.json"), "--schedule", "0.5,0.9",
            "--threshold", "1.0", "--eval-train-rows", "0", *TINY]
    assert paper_study.main(argv) == 0
    return d, argv


def test_json_has_the_issue_fields(study):
    d, _ = study
    s = json.loads((d / "rep" / "paper_study.json").read_text())
    for k in ("protocol", "commands", "rows_train", "networks", "threshold", "split", "levels", "loss",
              "optimal_sparsity", "layer_remaining", "input_connections", "wall_s", "pieces"):
        assert k in s, k
    assert s["protocol"] == "paper" and s["complete"] and s["networks_done"] == 2
    assert s["levels"] == [0.0, 0.5, 0.9]
    assert np.asarray(s["loss"]).shape == (2, 3)
    assert len(s["pieces"]) == 2
    assert nets.load_predictors(d / "out" / "optimal_networks.npz")


def test_summaries_replace_the_large_pieces(study):
    d, argv = study
    rep = d / "rep" / "paper_study.json"
    before = json.loads(rep.read_text())
    summaries = sorted((d / "out" / "paper_pieces").glob("batch_*.npz"))
    assert [p.name for p in summaries] == ["batch_00000.npz", "batch_00001.npz"]
    for piece in (d / "out" / "paper").glob("batch_*.h5"):
        piece.unlink()  # as on a fresh clone: only the committed summaries are left
    assert paper_study.main([*argv, "--report-only"]) == 0
    after = json.loads(rep.read_text())
    for k in before:
        if k not in ("commands",):
            assert after[k] == before[k], k
    # a resumed run skips the batches whose summary is committed (no new piece is trained)
    assert paper_study.main(argv) == 0
    assert not list((d / "out" / "paper").glob("batch_*.h5"))


def test_report_compares_the_study_with_the_paper(study, tmp_path):
    d, _ = study
    assert cli(["report", str(d / "rep"), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    md = (tmp_path / "r" / "index.md").read_text()
    assert "The paper-scale pruning study beside the paper" in md
    assert "| share optimally sparse at >= 0.93 |" in md
    assert "1320" in md


def test_batches_option_runs_only_the_named_batches(study, tmp_path):
    """--batches lets one process per core take its own batch; a batch outside the study is refused."""
    d, argv = study
    out = tmp_path / "out"
    args = list(argv)
    args[args.index("--out") + 1] = str(out)
    args[args.index("--json") + 1] = str(tmp_path / "paper_study.json")
    assert paper_study.main([*args, "--batches", "1"]) == 0
    assert [p.name for p in (out / "paper_pieces").glob("batch_*.npz")] == ["batch_00001.npz"]
    rep = json.loads((tmp_path / "paper_study.json").read_text())
    assert rep["networks_done"] == 1 and not rep["complete"]
    with pytest.raises(SystemExit, match="batches 0..1"):
        paper_study.main([*args, "--batches", "2"])
