"""`moth-ocp inverse` on a generated dataset and on a CSV."""

import h5py
import numpy as np
import pytest

import moth_ocp as mo
from moth_ocp.cli import main
from moth_ocp.integrate import FAST_RTOL


def test_inverse_cli_on_a_fast_dataset(tmp_path):
    data, out = tmp_path / "d.h5", tmp_path / "inv.h5"
    mo.generate_dataset(data, mo.DatasetSpec(n=50, seed=2))
    assert main(["inverse", str(data), "-o", str(out), "--limit", "8", "--workers", "1"]) == 0
    with h5py.File(out) as f:
        assert f["controls"].shape == (8, 3) and f["success"][:].all()
        assert f.attrs["residual_tol"] == pytest.approx(6 * FAST_RTOL)  # the fast targets' precision
        u_true, u = f["u_true"][:], f["controls"][:]
    assert np.allclose(u[:, 0], u_true[:, 0], rtol=0, atol=1e-4 * 44300)  # F to 1e-4 of its range


def test_inverse_cli_csv_and_bad_columns(tmp_path, capsys):
    x0 = np.array([[0, 0, 0, 0, 1.0, 0, 1.0 + np.pi, 0]])
    r = mo.simulate(x0, np.array([[2e4, 1.2, 1e3]]), method="reference")
    csv = tmp_path / "p.csv"
    cols = "x,xdot,y,ydot,theta,thetadot,phi,phidot,x_f,y_f,theta_f,phi_f"
    np.savetxt(csv, np.hstack([x0, r.xf[:, [0, 2, 4, 6]]]), delimiter=",", header=cols, comments="")
    out = tmp_path / "o.h5"
    assert main(["inverse", str(csv), "-o", str(out), "--workers", "1"]) == 0
    with h5py.File(out) as f:
        assert f.attrs["residual_tol"] == 1e-8
        assert np.allclose(f["controls"][0], [2e4, 1.2, 1e3], rtol=1e-6)
    bad = tmp_path / "bad.csv"
    bad.write_text("x,xdot\n1,2\n")
    assert main(["inverse", str(bad), "-o", str(tmp_path / "b.h5")]) == 2
    assert "missing CSV column" in capsys.readouterr().err


def test_inverse_cli_bad_invocations(tmp_path, capsys):
    with pytest.raises(SystemExit):  # argparse: the input is required
        main(["inverse"])
    out = str(tmp_path / "x.h5")
    assert main(["inverse", str(tmp_path / "missing.h5"), "-o", out]) == 2
    assert f"input {tmp_path / 'missing.h5'} does not exist" in capsys.readouterr().err
    text = tmp_path / "notes.h5"
    text.write_text("not HDF5\n")
    assert main(["inverse", str(text), "-o", out]) == 2
    assert f"{text} is not a readable HDF5 file" in capsys.readouterr().err
    assert main(["inverse", str(tmp_path), "-o", out]) == 2
    assert "is a directory" in capsys.readouterr().err
    words = tmp_path / "w.csv"
    words.write_text("x,xdot,y,ydot,theta,thetadot,phi,phidot,x_f,y_f,theta_f,phi_f\n"
                     "0,0,0,0,1,0,4,0,abc,0,1,4\n")
    assert main(["inverse", str(words), "-o", out]) == 2
    assert f"{words}: line 2, column 9 (x_f): could not convert string 'abc'" in capsys.readouterr().err
    assert not (tmp_path / "x.h5.parts").exists()  # refused before any journal is made


def _inverse_cmd(data, out, *extra):
    import sys

    return [sys.executable, "-m", "moth_ocp.cli", "inverse", str(data), "-o", str(out), "--workers", "1",
            "--chunk-size", "10", *extra]


def test_inverse_cli_resumes_after_sigkill_with_identical_output(tmp_path):
    import os
    import signal
    import subprocess
    import time

    data = tmp_path / "d.h5"
    mo.generate_dataset(data, mo.DatasetSpec(n=80, seed=5))
    ref, out = tmp_path / "ref.h5", tmp_path / "out.h5"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [os.path.dirname(os.path.dirname(mo.__file__)), os.environ.get("PYTHONPATH", "")])}
    assert subprocess.run(_inverse_cmd(data, ref, "--quiet"), env=env, timeout=300).returncode == 0
    proc = subprocess.Popen(_inverse_cmd(data, out), env=env, stderr=subprocess.PIPE, text=True)
    journal = str(out) + ".parts"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # kill once at least one chunk (10 rows) is journaled
        if os.path.isdir(journal) and any(f.startswith("part-") and f.endswith(".npz")
                                          for f in os.listdir(journal)):
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    parts = [f for f in os.listdir(journal) if f.startswith("part-") and f.endswith(".npz")]
    assert 1 <= len(parts) < 8, parts
    r = subprocess.run(_inverse_cmd(data, out), env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr and "8 problems" not in r.stderr
    assert "ETA" in r.stderr and "/80 problems" in r.stderr  # plain progress lines off a terminal
    assert not os.path.exists(journal)
    with h5py.File(ref) as a, h5py.File(out) as b:
        assert set(a.keys()) == set(b.keys())
        for k in a.keys():
            if k != "solve_time":  # timings differ between runs; everything else is identical
                assert np.array_equal(a[k][:], b[k][:]), k
        assert b.attrs["source_name"] == "d.h5"
        import hashlib

        assert b.attrs["source_sha256"] == hashlib.sha256(data.read_bytes()).hexdigest()
        assert b["controls"].attrs["units"].startswith("F g*cm/s^2")
        assert f'"residual_tol": {6 * FAST_RTOL!r}' in b.attrs["settings"]


def test_inverse_fallback_accounting(tmp_path):
    # Two reachable problems and one far out of reach (the shooting cannot solve it: Ipopt
    # fallback, which ends "unreachable"); the file and the summary count exactly one fallback.
    x0 = np.array([[0, 0, 0, 0, 1.0, 0, 1.0 + np.pi, 0]] * 3)
    r = mo.simulate(x0, np.array([[2e4, 1.2, 1e3], [3e4, 2.0, -2e3], [2e4, 1.2, 1e3]]), method="reference")
    tg = r.xf[:, [0, 2, 4, 6]].copy()
    tg[2, 0] += 50.0  # 50 cm further in x than one stroke can go
    csv = tmp_path / "p.csv"
    cols = "x,xdot,y,ydot,theta,thetadot,phi,phidot,x_f,y_f,theta_f,phi_f"
    np.savetxt(csv, np.hstack([x0, tg]), delimiter=",", header=cols, comments="")
    out = tmp_path / "o.h5"
    assert main(["inverse", str(csv), "-o", str(out), "--workers", "1", "--quiet",
                 "--ipopt-time-budget", "0.5"]) == 1  # not all solved
    with h5py.File(out) as f:
        assert f["fallback"][:].tolist() == [False, False, True]
        assert f.attrs["fallback_rows"] == 1 and f.attrs["solved_by_shooting"] == 2
        assert f["success"][:].tolist() == [True, True, False]
        assert f["solve_time"][2] < 5.0  # the time budget bounds the fallback


def test_inverse_file_convention_and_overwrite(tmp_path, capsys):
    """The inverse file follows the project's HDF5 convention; an existing output is refused."""
    data, out = tmp_path / "d.h5", tmp_path / "inv.h5"
    mo.generate_dataset(data, mo.DatasetSpec(n=20, seed=4))
    assert main(["inverse", str(data), "-o", str(out), "--limit", "3", "--workers", "1", "--quiet"]) == 0
    with h5py.File(out) as f:
        assert f.attrs["format"] == "moth_ocp.inverse" and f.attrs["format_version"] == 1
        assert "params" in f.attrs and "command" in f.attrs and "source" in f.attrs
        assert f["controls"].dims[1][0].name == "/control" and f["x0"].dims[1][0].name == "/state"
        assert [s.decode() if isinstance(s, bytes) else s for s in f["control"][:]] == list(mo.CONTROL_NAMES)
    assert not list(tmp_path.glob(".inv.h5.*"))  # no temp file left behind
    capsys.readouterr()
    assert main(["inverse", str(data), "-o", str(out), "--limit", "3", "--workers", "1", "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["inverse", str(data), "-o", str(out), "--limit", "3", "--workers", "1", "--quiet",
                 "--overwrite"]) == 0
