"""Parameter perturbations of the hardware level ("simulated hardware"), drawn per robot.

Every link's mass, inertia and CoM position, the ground friction, the ground stiffness and the
actuator delay are each scaled by a factor drawn uniformly in ``[1 - p, 1 + p]`` (SPEC §4), with
``p`` in {0, 0.2, 0.4, 0.6} in the paper. Each robot's draw comes from its own seed, so it does not
depend on which batch it is simulated in.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.robot import ROBOT_BODIES, Robot

LEVELS = (0.0, 0.2, 0.4, 0.6)
FACTOR_NAMES = tuple(
    [f"{b}_{q}" for b in ROBOT_BODIES for q in ("mass", "inertia", "com")]
    + ["ground_friction", "ground_stiffness", "actuator_delay"]
)


def check_perturbation(p: float) -> float:
    p = float(p)
    if not np.isfinite(p) or p < 0.0 or p >= 1.0:
        raise ValueError(f"perturbation must be a fraction in [0, 1) (the paper uses {LEVELS}); got {p}")
    return p


def draw_factors(p: float, seeds: np.ndarray | list[int]) -> np.ndarray:
    """Scale factors ``nsim x len(FACTOR_NAMES)``, uniform in [1-p, 1+p], one row per seed."""
    p = check_perturbation(p)
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    out = np.ones((seeds.shape[0], len(FACTOR_NAMES)))
    if p == 0.0:
        return out
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng([int(seed), 0xD06B0])
        out[i] = rng.uniform(1.0 - p, 1.0 + p, size=len(FACTOR_NAMES))
    return out


def apply_factors(batch, robot: Robot, factors: np.ndarray) -> None:
    """Write per-simulation model fields of a ``mujoco.batch.Batch`` from scale factors."""
    model = robot.model
    factors = np.asarray(factors, dtype=np.float64)
    if factors.shape != (batch.nsim, len(FACTOR_NAMES)):
        raise ValueError(f"factors must be ({batch.nsim}, {len(FACTOR_NAMES)}); got {factors.shape}")
    if np.all(factors == 1.0):
        return
    bodies = np.array([model.body(b).id for b in ROBOT_BODIES])
    nb = len(bodies)
    f = factors[:, : 3 * nb].reshape(-1, nb, 3)
    mass = batch.expand("body_mass")
    mass[:, bodies] = model.body_mass[bodies] * f[:, :, 0]
    inertia = batch.expand("body_inertia")
    inertia[:, bodies] = model.body_inertia[bodies] * f[:, :, 1:2]
    ipos = batch.expand("body_ipos")
    ipos[:, bodies] = model.body_ipos[bodies] * f[:, :, 2:3]
    k = 3 * nb
    friction = batch.expand("pair_friction")
    friction[:, :, :2] = model.pair_friction[:, :2] * factors[:, k, None, None]
    solref = batch.expand("pair_solref")
    solref[:, :, 0] = model.pair_solref[:, 0] * factors[:, k + 1, None]
    delay = batch.expand("actuator_delay")
    delay[:] = model.actuator_delay * factors[:, k + 2, None]
    batch.set_const()
