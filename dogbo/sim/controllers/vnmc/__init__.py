"""The 50-D Virtual Neuromuscular Controller (VNMC), registered as ``50d`` (SPEC §3.2).

Modules: ``muscle`` (Hill-type muscle-tendon units), ``reflex`` (the reflex laws), ``params``
(the 50 named multipliers), ``geometry`` (the virtual leg on ATRIAS's pantograph), ``controller`` (the batched
controller on ATRIAS), ``handover``
(the start state reached by the reactive controller). See docs/simulation.md.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers.vnmc.controller import VNMController
from dogbo.sim.controllers.vnmc.params import SPACE

SPACES = {"50d": SPACE}
#: bump when a change of this subpackage changes a simulated number (it keys the 50d maps)
VERSION = 2


def Controller(robot, params: np.ndarray):
    """The batched VNMC (``VNMController``) of ``nsim x 50`` multipliers on ``robot``."""
    return VNMController(robot, params)
