"""Controllers by name: their parameter boxes and constructors."""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import reactive
from dogbo.sim.controllers.params import ParamSpace
from dogbo.sim.controllers.vnmc import params as vnmc_params
from dogbo.sim.robot import Robot

CONTROLLERS: dict[str, ParamSpace] = {**reactive.SPACES, "50d": vnmc_params.SPACE}


def space(name: str) -> ParamSpace:
    """The parameter box of controller ``name`` (``5d``, ``9d``, ``50d``)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


def make(name: str, robot: Robot, params: np.ndarray):
    """A batched controller for ``nsim`` simulations from free parameters ``nsim x d``."""
    full = space(name).full(params)
    if name == "50d":
        from dogbo.sim.controllers.vnmc.controller import VNMController

        return VNMController(robot, full)
    return reactive.ReactiveController(robot, full)
