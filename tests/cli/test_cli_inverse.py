"""`moth-ocp inverse` on a generated dataset and on a CSV."""

import h5py
import numpy as np
import pytest

import moth_ocp as mo
from moth_ocp.cli import main


def test_inverse_cli_on_a_fast_dataset(tmp_path):
    data, out = tmp_path / "d.h5", tmp_path / "inv.h5"
    mo.generate_dataset(data, mo.DatasetSpec(n=50, seed=2))
    assert main(["inverse", str(data), "-o", str(out), "--limit", "8", "--workers", "1"]) == 0
    with h5py.File(out) as f:
        assert f["controls"].shape == (8, 3) and f["success"][:].all()
        assert f.attrs["residual_tol"] == 1e-6  # targets from the fast integrator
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


def test_inverse_cli_bad_invocations(tmp_path):
    with pytest.raises(SystemExit):  # argparse: the input is required
        main(["inverse"])
    assert main(["inverse", str(tmp_path / "missing.h5"), "-o", str(tmp_path / "x.h5")]) == 2
