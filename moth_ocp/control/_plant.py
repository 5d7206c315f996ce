"""The plant: the true moth advanced by the CVODES reference, optionally with other parameters and noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..integrate import Status, simulate
from ..model import NX, MothParams
from ._checks import check_vector as _check_vector

__all__ = ["SimulatorSettings", "PlantSimulator"]


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimulatorSettings:
    """The plant: parameters (may differ from the controller's: a heavier moth), noise, seed.

    noise_std: (8,) standard deviation of additive Gaussian state noise after each control period.
    """

    params: MothParams = field(default_factory=MothParams)
    noise_std: tuple[float, ...] = (0.0,) * 8
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.params, MothParams):
            raise TypeError("SimulatorSettings.params must be a MothParams, "
                            f"got {type(self.params).__name__}")
        object.__setattr__(self, "noise_std", _check_vector("SimulatorSettings", "noise_std",
                                                            self.noise_std, NX))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"SimulatorSettings.seed must be an integer, got {self.seed!r}")


class PlantSimulator:
    """Advances the true moth with the CVODES reference integrator (``simulate(method="reference")``)."""

    def __init__(self, settings: SimulatorSettings | None = None):
        self.settings = SimulatorSettings() if settings is None else settings
        self.rng = np.random.default_rng(self.settings.seed)

    def advance(self, x: np.ndarray, u: np.ndarray, duration: float) -> np.ndarray:
        r = simulate(x, u, params=self.settings.params, method="reference", horizon=duration, workers=1)
        if int(r.status) == Status.FAILED:
            raise RuntimeError(f"plant integration failed from state {x.tolist()} with controls {u.tolist()}")
        std = np.asarray(self.settings.noise_std)
        return r.xf + (self.rng.standard_normal(NX) * std if np.any(std > 0) else 0.0)
