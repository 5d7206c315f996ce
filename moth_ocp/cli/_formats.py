"""The CLI's shared conventions, applied to every subcommand's parser by ``moth_ocp.cli``:

* help shows every option's default (``HelpFormatter``);
* one spelling for output paths, ``-o/--out`` (``--output`` still parses, hidden), and lower-case
  long flags (``--F-max`` still parses as ``--f-max``, hidden);
* file formats described in the help's epilog (``EPILOGS``).

Standard library only: this runs for ``moth-ocp --help``."""

from __future__ import annotations

import argparse

__all__ = ["EPILOGS", "HelpFormatter", "normalise_flags"]


def _show(v) -> str:
    if isinstance(v, (tuple, list)):
        return ",".join(str(x) for x in v) or "none"
    return str(v)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs kept as written; ``(default: X)`` appended to every option whose help
    does not already say its default."""

    def _get_help_string(self, action):
        h = action.help or ""
        if action.help is argparse.SUPPRESS or not action.option_strings or "default" in h.lower():
            return h
        d = action.default
        if d is None or d is False or d is argparse.SUPPRESS or action.nargs == 0:
            return h
        return f"{h} (default: {_show(d)})".replace("%(default)s", "").replace("%", "%%").replace(
            "%%%%", "%%")


# What "no value" means for options shared by several commands (shown as their default).
NONE_DEFAULTS = {"--scheduler": "none, local processes", "--max-rows": "all rows", "--limit": "all rows"}


def normalise_flags(p: argparse.ArgumentParser) -> None:
    """``--output`` -> ``-o/--out``, ``--Upper`` -> ``--upper``; the old spellings stay as hidden aliases."""
    table = p._option_string_actions
    for a in p._actions:
        shown = []
        for s in a.option_strings:
            t = "--out" if s == "--output" else (s.lower() if s.startswith("--") else s)
            if t != s and table.get(t, a) is not a:
                t = s  # the new spelling belongs to another option: keep the old one
            table.setdefault(t, a)
            if t not in shown:
                shown.append(t)
        if "--out" in shown and "-o" not in shown and "-o" not in table:
            table["-o"] = a
            shown.insert(0, "-o")
        a.option_strings = shown
        if "--out" in shown and a.metavar is None and a.dest != "out":
            a.metavar = "OUT"
        if (a.default is None and a.help and "default" not in a.help.lower()
                and any(o in NONE_DEFAULTS for o in shown)):
            a.help += f" (default: {next(NONE_DEFAULTS[o] for o in shown if o in NONE_DEFAULTS)})"
        if a.help is None and a.option_strings and not any(a.default is v for v in (None, False,
                                                                                  argparse.SUPPRESS)):
            a.help = "(default: %(default)s)"


EPILOGS = {
    "inverse": """\
input formats:
  HDF5  a dataset from `moth-ocp generate`: x0 (N, 8) and xf (N, 8); the targets are
        xf[:, [x, y, theta, phi]]; rows whose status is FAILED (2) are skipped; u (N, 3), when
        present, is stored alongside as the generating controls.
  CSV   a header line, then one problem per row, comma-separated, columns in any order:
          x, xdot, y, ydot, theta, thetadot, phi, phidot   initial state (cm, cm/s, rad, rad/s)
          x_f, y_f, theta_f, phi_f                         targets after one stroke (cm, rad)
        e.g.  x,xdot,y,ydot,theta,thetadot,phi,phidot,x_f,y_f,theta_f,phi_f
              0,0,0,0,0.785,0,2.356,0,0.01,0.02,0.79,2.36
output: HDF5 with controls, final_state, residual, status, success, outcome, iterations, starts,
        solve_time, unique, cond and the inputs.""",
    "mpc": """\
output: HDF5 (format moth_ocp.closed_loop) with t (step), x and goal (step, state), u (decision,
control), tracking_error, solve_time and status per decision, stroke_time per stroke; units and
column names on every array, named dimensions (xarray/h5netcdf), the plant parameters, the settings
and the command as attributes.  A PNG of target vs moth and the controls goes next to it.
An existing output is refused unless --overwrite.""",
    "report": """\
expects a results folder as `moth-ocp demo --out DIR` writes it: any of
  montecarlo/batch_*.h5 with montecarlo/analysis.json   (`moth-ocp montecarlo`, `moth-ocp analyze`)
  compare.json                                          (network vs optimizer)
  closed_loop.json with closed_loop.npz                 (closed-loop study)
A folder with none of these is an error.""",
}
