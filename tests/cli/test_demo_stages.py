"""The demo's stale-stage rule: a stage is reused only when its outputs come from the same settings."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

import moth_ocp.cli as cli
from moth_ocp.cli import StageLedger, StaleStageError

MAIN = cli.main


def test_ledger_reuses_only_same_settings(tmp_path):
    out = tmp_path / "o"
    f = out / "a.txt"
    out.mkdir()
    led = StageLedger(out, log=lambda m: None)
    assert not led.check("a", {"n": 1}, [f])
    f.write_text("x")
    led.record("a", {"n": 1}, ran=True)
    led = StageLedger(out, log=lambda m: None)
    assert led.check("a", {"n": 1}, [f])
    msgs = []
    led = StageLedger(out, log=msgs.append)
    assert not led.check("a", {"n": 2}, [f])
    assert not f.exists() and "n 1 -> 2" in msgs[0] and "a" in led.stale
    f.write_text("x")
    with pytest.raises(StaleStageError, match="n 1 -> 3"):
        StageLedger(out, rerun=False).check("a", {"n": 3}, [f])
    assert f.exists()


def test_ledger_unrecorded_outputs_and_upstream(tmp_path):
    f, g = tmp_path / "f", tmp_path / "g"
    f.write_text("x")
    msgs = []
    led = StageLedger(tmp_path, log=msgs.append)
    assert not led.check("a", {}, [f])
    assert "no record" in msgs[0]
    f.write_text("x")
    led.record("a", {"k": 1}, ran=True)
    g.write_text("y")
    led.record("b", {}, ["a"], ran=True)
    assert led.check("b", {}, [g], ["a"])
    led.record("a", {"k": 2}, ran=True)  # upstream rerun with other settings
    assert not led.check("b", {}, [g], ["a"])
    assert "upstream stage(s) rerun: a" in msgs[-1]


def _fake_pipeline(monkeypatch):
    calls = []

    def fake_main(argv):
        calls.append(argv[0])
        path = argv[argv.index("--out") + 1]
        from pathlib import Path

        p = Path(path)
        if argv[0] == "montecarlo":
            p.mkdir(parents=True, exist_ok=True)
            (p / "batch_00000.h5").write_text("x")
        elif argv[0] == "analyze":  # no network under the absolute 1e-3; two of three under 1.27 x
            rel = "--relative-threshold" in argv
            r = float(argv[argv.index("--relative-threshold") + 1]) if rel else None
            p.write_text(json.dumps({
                "n_networks": 3, "split": "val", "sparsity": [0.0, 0.5, 0.9], "median_dense_loss": 2e-3,
                "threshold": 2e-3 * r if rel else float(argv[argv.index("--threshold") + 1]),
                "threshold_rule": "relative x median dense loss" if rel else "absolute",
                "relative_threshold": r, "never_under_threshold": 1 if rel else 3,
                "optimal_level": {"0": 1, "1": 2, "2": -1} if rel else {"0": -1, "1": -1, "2": -1}}))
        elif argv[0] != "report":
            assert argv[0] != "generate" or not p.exists(), "generate must not meet a stale file"
            p.write_text("x")
        return 0

    def fake_compare(ds, run, cfg, command, predictions_path, log):
        calls.append("compare")
        np.savez(predictions_path, a=np.zeros(1))
        return {"chosen_level": {"level": 0}}

    def fake_cl(predict, cl, x_range, label, log):
        calls.append("closed_loop")
        return {}, {"a": np.zeros(1)}

    study = types.SimpleNamespace(CompareConfig=lambda **k: k, compare=fake_compare,
                                  ClosedLoopConfig=lambda **k: k, run_closed_loop_study=fake_cl,
                                  sparse_predictor=lambda *a: (None, None, "net"))
    monkeypatch.setitem(sys.modules, "moth_ocp.study", study)
    monkeypatch.setattr("moth_ocp.cli.main", fake_main)
    return calls


def _demo(tmp_path, *extra):
    return MAIN(["demo", "--out", str(tmp_path / "demo"), "--workers", "1", *extra])


def test_demo_reruns_changed_stages(tmp_path, monkeypatch, capsys):
    calls = _fake_pipeline(monkeypatch)
    assert _demo(tmp_path) == 0
    assert calls == ["generate", "montecarlo", "analyze", "analyze", "compare", "closed_loop", "report"]
    out = capsys.readouterr().out
    assert "using --relative-threshold 1.27" in out
    assert out.rstrip().splitlines()[-1] == ("2 of 3 networks optimally sparse; median optimal sparsity "
                                             "0.70 at threshold 0.00254 (1.27 x median dense loss 0.002) "
                                             "on the val loss")
    a = json.loads((tmp_path / "demo" / "montecarlo" / "analysis.json").read_text())
    assert "out of reach" in a["threshold_reason"] and a["command"].endswith("--relative-threshold 1.27")
    assert json.loads((tmp_path / "demo" / "commands.json").read_text())["analyze"] == a["command"]
    from nets import PAPER, PAPER_RELATIVE_THRESHOLD  # the demo's thresholds are the paper's

    st = json.loads((tmp_path / "demo" / "stages.json").read_text())["analyze"]["settings"]
    assert st == {"threshold": PAPER["threshold"], "relative_fallback": PAPER_RELATIVE_THRESHOLD}
    calls.clear()
    assert _demo(tmp_path) == 0
    assert calls == ["report"]
    assert "reused (same settings): generate, montecarlo" in capsys.readouterr().out
    calls.clear()
    assert _demo(tmp_path, "--networks", "4") == 0  # generate kept, the rest redone
    assert calls == ["montecarlo", "analyze", "analyze", "compare", "closed_loop", "report"]
    assert "networks 9 -> 4" in capsys.readouterr().out
    doc = json.loads((tmp_path / "demo" / "stages.json").read_text())
    assert doc["montecarlo"]["settings"]["networks"] == 4
    calls.clear()
    assert _demo(tmp_path, "--n", "500", "--networks", "4") == 0
    assert calls[0] == "generate" and len(calls) == 7
    with pytest.raises(SystemExit, match="n 500 -> 600"):
        _demo(tmp_path, "--n", "600", "--networks", "4", "--no-rerun")
