"""Every subcommand's help shows its defaults; one spelling for output paths; lower-case flags; the
parser and ``import moth_ocp`` start without the numerical libraries."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from moth_ocp.cli import SUBCOMMANDS, build_parser, main


def _subparsers():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_help_shows_defaults(name):
    p = _subparsers()[name]
    text = p.format_help()
    missing = []
    for a in p._actions:
        if not a.option_strings or a.help == argparse.SUPPRESS or a.required or a.nargs == 0:
            continue
        if isinstance(a, argparse._HelpAction):
            continue
        line = p._get_formatter()._get_help_string(a) if a.help else ""  # argparse prints no empty help
        if "default" not in line.lower():
            missing.append(a.option_strings[-1])
    assert not missing, f"{name}: options whose help does not state a default: {missing}"
    for a in p._actions:  # and the rendered help really shows it
        if a.option_strings and a.default == 0 and a.default is not False and a.help != argparse.SUPPRESS:
            assert "(default: 0)" in text or "default" in (a.help or ""), a.option_strings
    assert "--output" not in text, f"{name}: output paths are spelled -o/--out"
    flags = [s for a in p._actions for s in a.option_strings]
    assert all(s == s.lower() for s in flags if s.startswith("--")), f"{name}: upper-case flag"
    if any(s == "--out" for s in flags):
        assert "-o" in flags


def test_old_spellings_still_parse():
    ps = _subparsers()
    a = ps["inverse"].parse_args(["in.h5", "--output", "o.h5", "--F-max", "1"])
    b = ps["inverse"].parse_args(["in.h5", "-o", "o.h5", "--f-max", "1"])
    assert a.output == b.output == "o.h5" and a.F_max == b.F_max == 1.0
    assert ps["mpc"].parse_args(["--output", "x.h5"]).output == "x.h5"
    assert ps["generate"].parse_args(["--n", "1", "-o", "d.h5"]).out == "d.h5"


def test_report_on_an_unusable_folder(tmp_path, capsys):
    (tmp_path / "batch_00000.h5").write_text("")
    assert main(["report", str(tmp_path)]) != 0
    err = capsys.readouterr().err
    assert "expected" in err and "compare.json" in err


def test_help_and_import_load_no_numerics():
    """`import moth_ocp` and the command's parser (`moth-ocp --help`, `--version`) load no numpy,
    h5py or CasADi: the subpackages load when a name of theirs is first used, which still works."""
    code = ("import sys, moth_ocp, moth_ocp.cli\n"
            "moth_ocp.cli.build_parser()\n"
            "heavy = sorted(m for m in ('numpy', 'h5py', 'casadi', 'jax') if m in sys.modules)\n"
            "assert not heavy, heavy\n"
            "assert moth_ocp.NX == 8 and 'simulate' in dir(moth_ocp)\n"
            "from moth_ocp import DatasetSpec, mpc\n"
            "assert DatasetSpec(n=3).n == 3 and mpc.MPCSettings is not None\n"
            "assert moth_ocp.cli.StageLedger.__name__ == 'StageLedger'\n"
            "assert 0 < moth_ocp.integrate.FAST_RTOL < 1e-5\n"
            "missing = [n for n in moth_ocp.__all__ if getattr(moth_ocp, n, None) is None]\n"
            "assert not missing, missing  # every exported name resolves lazily\n"
            "try:\n"
            "    moth_ocp.no_such_name\n"
            "except AttributeError as e:\n"
            "    assert 'no_such_name' in str(e)\n"
            "else:\n"
            "    raise AssertionError('no AttributeError')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_executable_passes_on_the_exit_status(tmp_path):
    """`python -m moth_ocp.cli` (the `moth-ocp` entry point, which freezes the garbage collector
    before the interpreter's shutdown): 0 for a finished command, 2 for bad input with its message,
    and what the command wrote is complete."""
    out = tmp_path / "d.h5"
    ok = subprocess.run([sys.executable, "-m", "moth_ocp.cli", "generate", "--n", "300", "--seed", "4",
                         "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    from moth_ocp.data import open_dataset

    with open_dataset(out) as ds:
        assert ds.n_rows == 300 and ds.status_counts()["OK"] == 300
    bad = subprocess.run([sys.executable, "-m", "moth_ocp.cli", "generate", "--n", "0", "--out",
                          str(tmp_path / "e.h5")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--n" in bad.stderr
