"""Controllers by name: their parameter boxes, constructors and source files.

Controller modules register themselves: every module or subpackage of ``dogbo.sim.controllers``
that defines

* ``SPACES``: ``{name: ParamSpace}``, the controllers it provides, and
* ``Controller``: a class built as ``Controller(robot, full_params)`` (``nsim x len(names)``),

* ``VERSION``: an integer bumped whenever a change of the module changes a simulated number
  (the maps of its controllers are keyed by it, see :mod:`dogbo.maps.store`),

is found here, so adding a controller never edits this file (nor the feature maps' keys of the
others). A controller object may define ``start_state()`` returning
``(qpos, qvel)`` for its episodes (default: :func:`dogbo.sim.rollout.initial_state`).
"""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path
from types import ModuleType

import numpy as np

from dogbo.sim.controllers.params import ParamSpace
from dogbo.sim.robot import Robot

_PACKAGE = "dogbo.sim.controllers"
_NOT_CONTROLLERS = {"registry", "params", "legs"}


def _discover() -> dict[str, ModuleType]:
    found: dict[str, ModuleType] = {}
    for info in sorted(pkgutil.iter_modules([str(Path(__file__).parent)]), key=lambda i: i.name):
        if info.name in _NOT_CONTROLLERS:
            continue
        module = importlib.import_module(f"{_PACKAGE}.{info.name}")
        for name in getattr(module, "SPACES", {}):
            if name in found:
                raise RuntimeError(
                    f"controller {name!r} is defined by both {found[name].__name__} and {module.__name__}"
                )
            found[name] = module
    return found


_MODULES = _discover()
CONTROLLERS: dict[str, ParamSpace] = {name: mod.SPACES[name] for name, mod in _MODULES.items()}


def _module(name: str) -> ModuleType:
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    return _MODULES[name]


def space(name: str) -> ParamSpace:
    """The parameter box of controller ``name`` (``5d``, ``9d``, ...)."""
    _module(name)
    return CONTROLLERS[name]


def version(name: str) -> int:
    """The declared ``VERSION`` of the module that implements controller ``name``."""
    module = _module(name)
    v = getattr(module, "VERSION", None)
    if isinstance(v, bool) or not isinstance(v, int):
        raise RuntimeError(f"controller module {module.__name__} declares no integer VERSION")
    return v


def make(name: str, robot: Robot, params: np.ndarray):
    """A batched controller for ``nsim`` simulations from free parameters ``nsim x d``."""
    module = _module(name)
    full = space(name).full(params)
    return module.Controller(robot, full)
