"""Physical parameters of the two-ellipsoid hawkmoth model and the data sampling box.

Units throughout: cm, g, s, rad (CGS).  Defaults are Table S1 of Zahn et al. 2022 with the
gravity typo corrected (g = 980 cm/s^2, not 14075.8), derived quantities are Table S2.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

__all__ = ["MothParams", "SamplingRanges", "STATE_NAMES", "STATE_UNITS", "CONTROL_NAMES",
           "CONTROL_UNITS"]

from .._util import check_finite as _check_finite
from ._layout import CONTROL_NAMES, CONTROL_UNITS, STATE_NAMES, STATE_UNITS


@dataclass(frozen=True)
class MothParams:
    """Model parameters (Table S1).  Frozen and validated at construction.

    Lengths in cm, densities in g/cm^3, ``mu_air`` in g/(cm s), ``K`` in g cm^2/(rad s^2),
    ``c`` in g cm^2/s, ``g`` in cm/s^2, ``beta_R`` in rad, ``dt`` (one wing stroke) in s.

    >>> p = MothParams()
    >>> round(p.m1, 4), round(p.m2, 4)
    (0.8482, 1.7907)
    >>> MothParams(L1=-1.0)
    Traceback (most recent call last):
    ...
    ValueError: MothParams.L1 must be > 0 (a length in cm), got -1.0
    """

    L1: float = 0.9  # pin -> head-thorax centre of mass
    L2: float = 1.9  # pin -> abdomen centre of mass
    L3: float = 0.75  # pin -> point of application of the aerodynamic force
    rho_head: float = 0.9  # head-thorax density
    rho_butt: float = 0.4  # abdomen density
    rho_air: float = 0.00118
    mu_air: float = 0.000186
    a_head: float = 0.9  # half axes of the ellipsoids
    b_head: float = 0.5
    a_butt: float = 1.9
    b_butt: float = 0.75
    K: float = 23000.0  # torsional spring
    c: float = 14075.8  # torsional damper
    g: float = 980.0  # gravity (Table S1 prints 14075.8: a copy of c, a typo)
    beta_R: float = 0.0  # spring rest angle: phi - theta - pi at rest
    dt: float = 0.02  # one wing stroke

    _POSITIVE = ("L1", "L2", "L3", "rho_head", "rho_butt", "rho_air", "mu_air", "a_head",
                 "b_head", "a_butt", "b_butt", "dt")
    _NONNEGATIVE = ("K", "c", "g")

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check_finite("MothParams", f.name, getattr(self, f.name)))
        for name in self._POSITIVE:
            v = getattr(self, name)
            if v <= 0:
                what = "a length in cm" if name[0] in "Lab" else "must be positive"
                raise ValueError(f"MothParams.{name} must be > 0 ({what}), got {v!r}")
        for name in self._NONNEGATIVE:
            v = getattr(self, name)
            if v < 0:
                raise ValueError(f"MothParams.{name} must be >= 0, got {v!r}")
        for name in ("m1", "m2", "I1", "I2"):  # derived quantities must be finite numbers too
            try:
                v = getattr(self, name)
            except OverflowError:
                v = math.inf
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"MothParams: derived {name} = {v!r} is not a positive finite number "
                                 "(lengths or densities too large or too small; e.g. a --scale far "
                                 "out of range)")

    # ----- Table S2: derived quantities -------------------------------------------------
    @property
    def m1(self) -> float:
        """Head-thorax mass, g."""
        return self.rho_head * (4.0 / 3.0) * math.pi * self.b_head**2 * self.a_head

    @property
    def m2(self) -> float:
        """Abdomen mass, g."""
        return self.rho_butt * (4.0 / 3.0) * math.pi * self.b_butt**2 * self.a_butt

    @property
    def I1(self) -> float:
        """Head-thorax moment of inertia about its centre of mass, g cm^2."""
        return 0.2 * self.m1 * self.b_head**2 * (1.0 + (self.a_head / self.b_head) ** 2)

    @property
    def I2(self) -> float:
        """Abdomen moment of inertia about its centre of mass, g cm^2."""
        return 0.2 * self.m2 * self.b_butt**2 * (1.0 + (self.a_butt / self.b_butt) ** 2)

    @property
    def S_head(self) -> float:
        """Head-thorax frontal area, cm^2."""
        return math.pi * self.b_head**2

    @property
    def S_butt(self) -> float:
        """Abdomen frontal area, cm^2."""
        return math.pi * self.b_butt**2

    def scaled(self, s: float) -> MothParams:
        """Body-size scaling: every length (a_*, b_*, L1, L2, L3) times ``s``; densities, K, c, g stay."""
        s = _check_finite("MothParams.scaled", "s", s)
        if s <= 0:
            raise ValueError(f"MothParams.scaled: scale factor s must be > 0, got {s!r}")
        lengths = ("L1", "L2", "L3", "a_head", "b_head", "a_butt", "b_butt")
        if not 1e-6 <= s <= 1e6:
            raise ValueError(f"MothParams.scaled: scale factor s must be in [1e-6, 1e6], got {s!r}")
        return dataclasses.replace(self, **{k: getattr(self, k) * s for k in lengths})

    def replace(self, **changes: float) -> MothParams:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"MothParams has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, float]) -> MothParams:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"MothParams has no field(s) {sorted(unknown)}")
        return cls(**{k: float(v) for k, v in d.items()})


_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class SamplingRanges:
    """Uniform sampling box for datasets (Table S3): each entry is (low, high).

    States are sampled in the order of STATE_NAMES (x0 = y0 = 0 by default), controls as
    (F, alpha, tau).  Units as in STATE_UNITS / CONTROL_UNITS.
    """

    x: tuple[float, float] = (0.0, 0.0)
    xdot: tuple[float, float] = (-1500.0, 1500.0)
    y: tuple[float, float] = (0.0, 0.0)
    ydot: tuple[float, float] = (-1500.0, 1500.0)
    theta: tuple[float, float] = (0.0, _TWO_PI)
    thetadot: tuple[float, float] = (-25.0, 25.0)
    phi: tuple[float, float] = (0.0, _TWO_PI)
    phidot: tuple[float, float] = (-25.0, 25.0)
    F: tuple[float, float] = (0.0, 44300.0)
    alpha: tuple[float, float] = (0.0, _TWO_PI)
    tau: tuple[float, float] = (-1e5, 1e5)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            try:
                lo, hi = (float(v[0]), float(v[1]))
                if len(v) != 2:
                    raise TypeError
            except (TypeError, ValueError, IndexError):
                raise TypeError(f"SamplingRanges.{f.name} must be a (low, high) pair, got {v!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"SamplingRanges.{f.name} must be finite, got {(lo, hi)!r}")
            if lo > hi:
                raise ValueError(f"SamplingRanges.{f.name}: low {lo!r} > high {hi!r}")
            if f.name == "F" and lo < 0:
                raise ValueError(f"SamplingRanges.F: force magnitude cannot be negative, got low={lo!r}")
            object.__setattr__(self, f.name, (lo, hi))

    def state_bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(low[8], high[8]) in STATE_NAMES order."""
        b = [getattr(self, n) for n in STATE_NAMES]
        return tuple(lo for lo, _ in b), tuple(hi for _, hi in b)

    def control_bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(low[3], high[3]) in CONTROL_NAMES order."""
        b = [getattr(self, n) for n in CONTROL_NAMES]
        return tuple(lo for lo, _ in b), tuple(hi for _, hi in b)

    def replace(self, **changes: tuple[float, float]) -> SamplingRanges:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"SamplingRanges has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, list[float]]:
        return {f.name: list(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> SamplingRanges:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"SamplingRanges has no field(s) {sorted(unknown)}")
        return cls(**{k: tuple(v) for k, v in d.items()})
