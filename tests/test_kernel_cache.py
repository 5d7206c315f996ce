"""The compiled-kernel cache: a note on stderr when compiling, bounded (LRU), `moth-ocp cache`."""

from __future__ import annotations

import os
import shutil

import pytest

from moth_ocp.cli import main


def test_cache_cli_and_bound(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MOTH_OCP_CACHE", str(tmp_path))
    for i in range(5):
        p = tmp_path / f"k{i}_x.so"
        p.write_bytes(b"x" * 1000)
        os.utime(p, (1000 + i, 1000 + i))
    assert main(["cache", "--info"]) == 0
    out = capsys.readouterr().out
    assert str(tmp_path) in out and "5 file(s)" in out and "200 files" in out
    monkeypatch.setenv("MOTH_OCP_CACHE_MAX_FILES", "3")
    assert main(["cache", "--prune"]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.so")) == ["k2_x.so", "k3_x.so", "k4_x.so"]  # oldest out
    monkeypatch.setenv("MOTH_OCP_CACHE_MAX_MB", "0.0025")
    assert main(["cache", "--prune"]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.so")) == ["k3_x.so", "k4_x.so"]
    assert main(["cache", "--clear"]) == 0
    assert "removed 2" in capsys.readouterr().out and not list(tmp_path.glob("*.so"))


@pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cc")), reason="needs a C compiler")
def test_compile_note_once(tmp_path, monkeypatch, capsys):
    from moth_ocp.integrate import simulate
    from moth_ocp.model import MothParams

    monkeypatch.setenv("MOTH_OCP_CACHE", str(tmp_path))
    monkeypatch.delenv("MOTH_OCP_QUIET", raising=False)
    import numpy as np

    p = MothParams().replace(K=23456.0)  # a parameter set no other test compiled
    x0 = np.zeros((1, 8))
    u = np.zeros((1, 3))
    simulate(x0, u, params=p, method="fast")
    assert "compiling the Rodas4 kernel for these parameters" in capsys.readouterr().err
    assert len(list(tmp_path.glob("*.so"))) == 1


@pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cc")), reason="needs a C compiler")
def test_kernel_reference_is_checked_and_rewritten(tmp_path, monkeypatch):
    """The kernel is remembered by its recipe (a small .ref beside the library); a damaged or
    stale reference is never followed: the kernel is found again by its source (no second
    compile) and the reference rewritten; `moth-ocp cache --clear` removes references too."""
    from moth_ocp.integrate import compile_kernel

    monkeypatch.setenv("MOTH_OCP_CACHE", str(tmp_path))
    monkeypatch.setenv("MOTH_OCP_QUIET", "1")
    lib = compile_kernel()
    (ref,) = tmp_path.glob("moth_rodas4_*.ref")
    assert ref.read_text().strip() == lib.name and compile_kernel() == lib
    for bad in ("../../elsewhere.so", "moth_rodas4_" + "0" * 20 + ".so", ""):
        ref.write_text(bad + "\n")
        assert compile_kernel() == lib and ref.read_text().strip() == lib.name
    assert len(list(tmp_path.glob("*.so"))) == 1  # found again, not compiled again
    assert main(["cache", "--clear"]) == 0
    assert not list(tmp_path.glob("*.ref")) and not list(tmp_path.glob("*.so"))


@pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cc")), reason="needs a C compiler")
def test_a_cached_kernel_is_found_without_casadi():
    """The fast method in a fresh process whose kernel is cached never loads CasADi (its graph
    and the generated source are skipped), and it gives the same numbers."""
    import subprocess
    import sys

    code = ("import sys, numpy as np, moth_ocp as mo; "
            "r = mo.simulate(np.full((3, 8), 0.1), np.array([[1e4, 0.5, 1e3]] * 3), method='fast'); "
            "print('casadi' in sys.modules, repr(r.xf.tolist()))")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
            for _ in range(2)]  # the first may compile or write the reference
    loaded, xf = runs[1].split(" ", 1)
    assert loaded == "False" and xf == runs[0].split(" ", 1)[1]
