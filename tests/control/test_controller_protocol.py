"""The controllers implement the Controller protocol that run_closed_loop relies on."""

import numpy as np

from moth_ocp import mpc
from moth_ocp.control import Controller
from moth_ocp.study import NetworkController


def test_controllers_implement_the_protocol():
    sampler = mpc.SamplingController(settings=mpc.SamplingSettings(n_samples=16))
    net = NetworkController(lambda X: np.zeros((len(X), 7)))
    ctrl = mpc.MPCController(settings=mpc.MPCSettings(horizon=2))
    for c in (ctrl, sampler, net):
        assert isinstance(c, Controller), type(c).__name__
    assert mpc.Controller is Controller
