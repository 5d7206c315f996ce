"""The state and control layout: names, units, sizes and the index constants used everywhere.

States are (x, xdot, y, ydot, theta, thetadot, phi, phidot); controls are (F, alpha, tau), constant
over one wing stroke.  Units CGS and radians.
"""

from __future__ import annotations

__all__ = ["STATE_NAMES", "STATE_UNITS", "CONTROL_NAMES", "CONTROL_UNITS", "NX", "NU",
           "POSITION_INDEX", "VELOCITY_INDEX", "POSITION_NAMES", "POSITION_UNITS"]

STATE_NAMES: tuple[str, ...] = ("x", "xdot", "y", "ydot", "theta", "thetadot", "phi", "phidot")
STATE_UNITS: tuple[str, ...] = ("cm", "cm/s", "cm", "cm/s", "rad", "rad/s", "rad", "rad/s")
CONTROL_NAMES: tuple[str, ...] = ("F", "alpha", "tau")
CONTROL_UNITS: tuple[str, ...] = ("g*cm/s^2", "rad", "g*cm^2/s^2")

NX = 8  # (x, xdot, y, ydot, theta, thetadot, phi, phidot)
NU = 3  # (F, alpha, tau)

POSITION_INDEX: tuple[int, ...] = (0, 2, 4, 6)  # x, y, theta, phi in the state
VELOCITY_INDEX: tuple[int, ...] = (1, 3, 5, 7)  # xdot, ydot, thetadot, phidot
POSITION_NAMES: tuple[str, ...] = ("x", "y", "theta", "phi")
POSITION_UNITS: tuple[str, ...] = ("cm", "cm", "rad", "rad")
