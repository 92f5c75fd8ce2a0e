"""Controllers by name: their parameter boxes and constructors."""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import reactive
from dogbo.sim.controllers.params import ParamSpace
from dogbo.sim.robot import Robot

CONTROLLERS: dict[str, ParamSpace] = dict(reactive.SPACES)


def space(name: str) -> ParamSpace:
    """The parameter box of controller ``name`` (``5d``, ``9d``)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


def make(name: str, robot: Robot, params: np.ndarray):
    """A batched controller for ``nsim`` simulations from free parameters ``nsim x d``."""
    full = space(name).full(params)
    return reactive.ReactiveController(robot, full)
