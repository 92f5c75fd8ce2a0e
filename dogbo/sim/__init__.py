"""The simulated ATRIAS biped: MuJoCo model and fidelity levels, perturbations, batched closed-loop
rollouts, controllers, gait features (DoG), cost and behaviour descriptors. Knows nothing of GPs.

Modules: ``robot`` (MJCF levels), ``perturb`` (per-robot parameter errors), ``rollout`` (batched
episodes), ``controllers`` (5-D/9-D reactive, 50-D VNMC), ``gait`` (DoG, cost, outcome),
``behaviour`` (gait descriptor for MAP-Elites), ``viz`` (pictures).
"""

#: Version of the simulated numbers. Bump it with any change of the robot model, the rollout, the
#: start state, perturbations, the DoG or the cost that changes a simulated number: maps are keyed
#: by it (:mod:`dogbo.maps.store`), so a bump makes every stored map stale instead of silently
#: reused. A controller's own module declares its own ``VERSION``.
SIMULATOR_VERSION = 2

try:  # the simulator is an extra of the package: say which one when it is missing
    import mujoco  # noqa: F401
except ModuleNotFoundError as err:  # pragma: no cover - exercised by the wheel check's core install
    raise ModuleNotFoundError(
        f"dogbo.sim needs {err.name!r}, which the core install leaves out: pip install 'dogbo[sim]'", name=err.name
    ) from err
