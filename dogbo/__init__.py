"""dogbo: Bayesian optimisation of robot controllers with kernels shaped by cheap simulation.

Layers: ``dogbo.sim`` (MuJoCo biped, fidelity levels, perturbations, batched rollouts,
controllers) and ``dogbo.gait`` (DoG features, cost, outcomes) know nothing of GPs.
"""

__version__ = "0.1.0"
