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
