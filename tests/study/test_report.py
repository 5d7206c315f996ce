"""The report builds from small results files: figures exist, tables have the right rows.

The results are produced by the real pipeline at a tiny size (a 400-row dataset, 4 networks of
10-8-7, two pruning levels), so the files have exactly the layouts the demo writes.
"""

import json
import re

import numpy as np
import pytest

from moth_ocp.cli import main as cli


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    ds, mc = out / "dataset.h5", out / "montecarlo"
    assert cli(["generate", "--out", str(ds), "--n", "400", "--seed", "1", "--workers", "1"]) == 0
    assert cli(["montecarlo", "--data", str(ds), "--hidden", "8", "--networks", "4", "--parallel", "4",
                "--max-epochs", "2", "--batch-size", "32", "--schedule", "0.5,0.9", "--out", str(mc)]) == 0
    assert cli(["analyze", str(mc), "--out", str(mc / "analysis.json"), "--threshold", "1.0"]) == 0
    from moth_ocp.study import (
        ClosedLoopConfig,
        CompareConfig,
        compare,
        run_closed_loop_study,
        sparse_predictor,
    )

    cfg = CompareConfig(n_physical=4, n_optimizer=2, batch_sizes=(1, 64), min_time=0.01,
                        montecarlo=str(mc), n_montecarlo=2, threshold=1.0)
    res = compare(ds, mc / "batch_00000.h5", cfg, command="test", predictions_path=out / "predictions.npz",
                  log=lambda s: None)
    (out / "compare.json").write_text(json.dumps(res, default=float))
    predict, xr, label = sparse_predictor(mc / "batch_00000.h5", res["chosen_level"]["level"], 0)
    cl = ClosedLoopConfig(flower_duration=0.04, hover_duration=0.04, sampler_samples=16,
                          controllers=("network_state", "network_predicted", "sampler"))
    summary, arrays = run_closed_loop_study(predict, cl, x_range=xr, label=label, log=lambda s: None)
    summary["command"] = "test"
    (out / "closed_loop.json").write_text(json.dumps(summary, default=float))
    np.savez_compressed(out / "closed_loop.npz", **arrays)
    (out / "commands.json").write_text(json.dumps({"montecarlo": "moth-ocp montecarlo ..."}))
    return out, res


def test_compare_result_rows(results):
    _, res = results
    assert len(res["levels"]) == 3  # dense + two levels
    assert all("physical" in lv for lv in res["levels"])
    assert res["optimizer"]["n"] == 2
    assert res["optimizer"]["solve_time_one_problem_alone"]["n"] == 2  # one at a time, beside the batch
    lat = res["latency"]
    assert lat["summary"]["speedup_single_query_vs_optimizer_alone"] > 0
    assert set(lat["rows"]) == {"1", "64"}
    assert max(lat["agreement_max_abs_scaled"].values()) <= 1e-5


def test_report_builds(results, tmp_path):
    out, res = results
    assert cli(["report", str(out), "--out", str(tmp_path / "rep")]) == 0
    rep = tmp_path / "rep"
    for name in ("fig2_learning_curve", "fig3_grid", "fig4_loss_per_sparsity", "fig5_input_connections",
                 "figS1_pred_dense", "figS2_pred_pruned", "fig_example_trajectories", "closed_loop"):
        f = rep / "figures" / f"{name}.png"
        assert f.exists() and f.stat().st_size > 1000, name
    md = (rep / "index.md").read_text()
    assert (rep / "index.html").exists()

    def table_after(title):
        part = md[md.index(title):]
        lines = [ln for ln in part.splitlines() if ln.startswith("|")]
        rows, started = [], False
        for ln in part.splitlines():
            if ln.startswith("|"):
                started = True
                rows.append(ln)
            elif started:
                break
        return rows[2:] if lines else []

    assert len(table_after("| sparsity | median loss")) == 3  # one row per level
    assert len(table_after("### Accuracy on the test split")) == 3
    assert len(table_after("| batch |")) == 2
    cl_rows = table_after("| task/controller")
    assert len(cl_rows) == 6  # 2 tasks x 3 controllers
    paper = table_after("| quantity | ours")
    assert any("median dense loss" in r for r in paper) and any("7.90e-04" in r for r in paper)
    assert re.search(r"optimally sparse at 0.90 \| \d+ / 4", md)
    assert "Threshold rule: absolute, 1 on the val loss" in md
    mc_vs_paper = table_after("| Monte Carlo | ours | paper |")
    assert len(mc_vs_paper) == 6 and "7.90e-04" in mc_vs_paper[0]
    assert "280, 11199, 11199, 447, 8" in mc_vs_paper[3] and "858 / 1320 at 0.93" in mc_vs_paper[2]
    # every Markdown table row has as many cells as its header (a literal | is escaped)
    for block in re.split(r"\n\s*\n", md):
        rows = [ln for ln in block.splitlines() if ln.startswith("|")]
        if rows:
            n = len(re.split(r"(?<!\\)\|", rows[0]))
            assert all(len(re.split(r"(?<!\\)\|", r)) == n for r in rows), rows[0]
    page = (rep / "index.html").read_text()
    assert "`" not in page and "<code>moth-ocp" in page  # code spans, not literal backticks
    assert page.count("<figcaption>") == 8 and md.count("\n*Fig") >= 6


def test_report_states_a_relative_threshold_rule(results, tmp_path):
    import shutil

    out, _ = results
    res = tmp_path / "res"
    shutil.copytree(out / "montecarlo", res / "montecarlo")
    apath = res / "montecarlo" / "analysis.json"
    assert cli(["analyze", str(res / "montecarlo"), "--relative-threshold", "1.27", "--out", str(apath)]) == 0
    a = json.loads(apath.read_text())
    assert a["threshold_rule"] == "relative x median dense loss"
    assert a["threshold"] == pytest.approx(1.27 * a["median_dense_loss"])
    a["threshold_reason"] = "at demo size the absolute 1e-3 of the paper is out of reach"
    apath.write_text(json.dumps(a))
    assert cli(["report", str(res), "--out", str(tmp_path / "rep"), "--quiet"]) == 0
    md = (tmp_path / "rep" / "index.md").read_text()
    assert "Threshold rule: relative, 1.27 x the median dense val loss" in md
    assert "the paper's absolute 0.001 is 1.27 x its median dense loss" in md
    assert "Why: at demo size the absolute 1e-3 of the paper is out of reach." in md
    assert "| threshold |" in md and "(1.27 x median dense loss) |" in md
    assert "Where ours differ, it is the demo size" in md


def test_closed_loop_plot_says_when_it_clips(tmp_path):
    t = np.linspace(0, 0.1, 6)
    goal = np.zeros((6, 8))
    good, bad = np.zeros((6, 8)), np.zeros((6, 8))
    bad[:, 2] = np.linspace(0, 50, 6)  # diverges far beyond goal +- 3 cm
    arrays = {}
    for c, x in (("mpc", good), ("network_state", bad)):
        arrays.update({f"hover/{c}/x": x, f"hover/{c}/t": t, f"hover/{c}/goal": goal})
    np.savez(tmp_path / "closed_loop.npz", **arrays)
    run = {"rms_y_cm": 0.0, "rms_x_cm": 0.0, "rms_theta_rad": 0.0, "stroke_time_mean_s": 1e-3, "strokes": 5}
    (tmp_path / "closed_loop.json").write_text(json.dumps(
        {"network": "net", "runs": {"hover/mpc": run, "hover/network_state": dict(run, rms_y_cm=30.0)}}))
    assert cli(["report", str(tmp_path), "--quiet"]) == 0
    md = (tmp_path / "report" / "index.md").read_text()
    assert "hover/network_state diverge(s)" in md and "hover/mpc diverge" not in md
