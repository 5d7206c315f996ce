"""Progress off a terminal: plain periodic lines (a total, a rate, an ETA), never a carriage return."""

from __future__ import annotations

import io

import nets
from moth_ocp.cli import main


def test_plain_lines_off_a_terminal():
    buf = io.StringIO()
    bar = nets.progress_bar(1000, "train 2 nets", "step", file=buf, interval=1e9)
    assert isinstance(bar, nets.Progress)
    with bar:
        for _ in range(100):
            bar.update(10)
    text = buf.getvalue()
    lines = text.splitlines()
    assert "\r" not in text
    assert len(lines) == 10  # one per 10 % up to 90 %, then the final line
    assert lines[0].startswith("train 2 nets: 100/1000 step (10%)") and "ETA" in lines[0]
    assert lines[-1].startswith("train 2 nets: 1000/1000 step (100%)") and "done in" in lines[-1]


def test_quiet_is_silent():
    buf = io.StringIO()
    with nets.progress_bar(10, "x", "step", file=buf, quiet=True) as bar:
        bar.update(10)
    assert buf.getvalue() == ""


def test_generate_progress_in_a_log(tmp_path, capsys):
    out = tmp_path / "d.h5"
    args = ["generate", "--n", "30", "--out", str(out), "--workers", "1", "--chunk-size", "10",
            "--method", "reference", "--rtol", "1e-6", "--atol", "1e-6"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    assert "integrating: 30/30 traj (100%)" in err and "writing: 30/30 row (100%)" in err
    out.unlink()
    assert main([*args, "--quiet"]) == 0
    assert "integrating" not in capsys.readouterr().err
