"""The closed-loop (``moth-ocp mpc``) output file, in the project's HDF5 convention
(``moth_ocp.data.write_header`` / ``write_array``): format ``moth_ocp.closed_loop`` version 1.

Dimensions: ``step`` (K+1 decision times and the end), ``decision`` (K), ``stroke`` (S wing
strokes), ``state`` (8 names), ``control`` (3 names).  Arrays: t (step) s; x, goal, tracking_error
(step, state); u (decision, control); solve_time (decision) s; status (decision) solver status
strings; stroke_time (stroke) s.  Attributes: format, format_version, package_version, params
(the plant's), settings (task, controller, horizon, ...), command, the summary (rms_*, ...)."""

from __future__ import annotations

FORMAT = "moth_ocp.closed_loop"
FORMAT_VERSION = 1


def write_closed_loop(path, res, *, params, settings: dict, command: str | None = None,
                      overwrite: bool = False, how: str = "--overwrite") -> None:
    import os

    import h5py
    import numpy as np

    from .._util import committed_temp
    from ..data import add_dimensions, refuse_overwrite, write_array, write_header
    from ..model import CONTROL_NAMES, CONTROL_UNITS, STATE_NAMES, STATE_UNITS

    refuse_overwrite(path, overwrite, how=how)
    # mkstemp: a symlink planted at a predictable name is never followed
    with committed_temp(os.fspath(path)) as tmp:
        with h5py.File(tmp, "w") as f:
            write_header(f, FORMAT, FORMAT_VERSION, params=params, settings=settings, command=command)
            K = len(res.u)
            add_dimensions(f, {"step": K + 1, "decision": K, "stroke": len(res.stroke_time),
                               "state": STATE_NAMES, "control": CONTROL_NAMES})
            write_array(f, "t", res.t, ("step",), "s", description="decision times and the end time")
            for name, data, desc in (("x", res.x, "plant state"), ("goal", res.goal, "goal state"),
                                     ("tracking_error", res.x - res.goal, "x - goal")):
                write_array(f, name, data, ("step", "state"), STATE_UNITS, STATE_NAMES, desc)
            write_array(f, "u", res.u, ("decision", "control"), CONTROL_UNITS, CONTROL_NAMES,
                        "applied controls, held over each decision period")
            write_array(f, "solve_time", res.solve_time, ("decision",), "s", description="compute time")
            write_array(f, "status", np.array([str(s) for s in res.status], dtype=str), ("decision",), "",
                        description="solver status per decision")
            write_array(f, "stroke_time", res.stroke_time, ("stroke",), "s",
                        description="compute time per wing stroke (sum of its decisions)")
            for k, v in res.summary().items():
                f.attrs[k] = v
            f.attrs["task"] = settings.get("task", "")
