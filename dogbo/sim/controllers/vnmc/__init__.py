"""The 50-D Virtual Neuromuscular Controller (VNMC), registered as ``50d`` (SPEC §3.2).

Modules: ``muscle`` (Hill-type muscle-tendon units), ``reflex`` (the reflex laws), ``params``
(the 50 named multipliers), ``controller`` (the batched controller on ATRIAS), ``handover``
(the start state reached by the reactive controller). See docs/simulation.md.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers.vnmc.params import SPACE

SPACES = {"50d": SPACE}
#: these files determine only the 50d maps (dogbo.maps hashes them into those keys)
SOURCES = ("sim/controllers/vnmc/*.py",)


def Controller(robot, params: np.ndarray):
    """The batched VNMC (``VNMController``) of ``nsim x 50`` multipliers on ``robot``."""
    from dogbo.sim.controllers.vnmc.controller import VNMController  # late: the handover imports rollout

    return VNMController(robot, params)
