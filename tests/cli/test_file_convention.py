"""The HDF5 convention of the mpc output: attributes, units and columns, named dimensions, and an
existing output refused unless --overwrite."""

from __future__ import annotations

import json

import h5py
import pytest

from moth_ocp.cli import main

ARGS = ["mpc", "--task", "hover", "--controller", "sampling", "--samples", "20", "--strokes", "1", "--quiet"]


def test_mpc_file_convention_and_overwrite(tmp_path, capsys):
    out = tmp_path / "run.h5"
    assert main([*ARGS, "-o", str(out)]) == 0
    with h5py.File(out) as f:
        a = f.attrs
        assert a["format"] == "moth_ocp.closed_loop" and a["format_version"] == 1 and a["package_version"]
        assert json.loads(a["params"])["K"] > 0
        s = json.loads(a["settings"])
        assert s["task"] == "hover" and s["point_cm"] == [0.0, 0.0] and s["samples"] == 20 and s["seed"] == 0
        assert "moth-ocp" in a["command"]
        assert list(f["x"].attrs["columns"])[:3] == ["x", "xdot", "y"]
        assert list(f["x"].attrs["units"])[0] == "cm"
        assert list(f["u"].attrs["columns"]) == list(f["control"].asstr()[:])
        assert f["t"].attrs["units"] == "s" and f["solve_time"].attrs["units"] == "s"
        assert f["status"].dtype.kind == "O" and isinstance(f["status"].asstr()[0], str)  # text, not bytes
        names = ("t", "x", "u", "status", "stroke_time")
        dims = {k: [d[0].name.lstrip("/") for d in f[k].dims] for k in names}
        assert dims == {"t": ["step"], "x": ["step", "state"], "u": ["decision", "control"],
                        "status": ["decision"], "stroke_time": ["stroke"]}
    stamp = out.stat().st_mtime_ns
    assert main([*ARGS, "-o", str(out)]) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err
    assert out.stat().st_mtime_ns == stamp
    assert main([*ARGS, "-o", str(out), "--overwrite"]) == 0


def test_xarray_sees_named_dimensions(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    out = tmp_path / "run.h5"
    assert main([*ARGS, "-o", str(out)]) == 0
    ds = xr.open_dataset(out, engine="h5netcdf", phony_dims="access")
    assert ds["x"].dims == ("step", "state") and ds["u"].dims == ("decision", "control")
    assert list(ds["state"].values[:2]) == ["x", "xdot"]
    ds.close()


def test_dataset_named_dimensions(tmp_path):
    out = tmp_path / "d.h5"
    assert main(["generate", "--n", "20", "-o", str(out), "--workers", "1", "--method", "reference",
                 "--quiet"]) == 0
    with h5py.File(out) as f:
        assert f.attrs["format"] == "moth_ocp.dataset" and f.attrs["format_version"] >= 1
        assert [d[0].name for d in f["xf"].dims] == ["/row", "/state"]
        assert list(f["u"].attrs["units"]) and list(f["u"].attrs["columns"]) == ["F", "alpha", "tau"]
    assert main(["generate", "--n", "20", "-o", str(out), "--workers", "1", "--quiet"]) == 2  # refused
    try:
        import h5netcdf  # noqa: F401
        import xarray as xr
    except ImportError:  # the dev extra installs both; the h5py checks above hold regardless
        return
    with xr.open_dataset(out, engine="h5netcdf", phony_dims="access") as ds:
        assert ds["x0"].dims == ("row", "state") and ds["u"].dims == ("row", "control")
        assert ds.sizes["row"] == 20 and list(ds["control"].values) == ["F", "alpha", "tau"]


def test_mpc_output_ignores_a_symlink_at_its_old_temp_name_and_takes_the_umask(tmp_path):
    """The output is written through a fresh mkstemp name: `run.h5.tmp -> victim` is left alone;
    the file gets the mode of an ordinary new file (0644 less the umask), not mkstemp's 0600."""
    import os

    victim = tmp_path / "victim"
    victim.write_bytes(b"precious")
    out = tmp_path / "run.h5"
    os.symlink(victim, str(out) + ".tmp")
    old = os.umask(0o027)
    try:
        assert main([*ARGS, "-o", str(out)]) == 0
    finally:
        os.umask(old)
    assert victim.read_bytes() == b"precious"
    assert (out.stat().st_mode & 0o777) == 0o640
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run.h5.")]  # no temp left
