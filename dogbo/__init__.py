"""dogbo: Bayesian optimisation of robot controllers with kernels shaped by cheap simulation.

Public API::

    from dogbo import DoGKernel, AdjustedDoGKernel, FeatureTable, as_feature_map

Layers: ``dogbo.gp.kernels`` / ``dogbo.gp.features`` (torch, GPyTorch; no simulator), ``dogbo.bo``
(methods, lockstep engine, discrete LogEI; receives the hardware as a callable), ``dogbo.sim`` and
``dogbo.sim.gait`` (MuJoCo biped, controllers, DoG and cost; no GPs), ``dogbo.maps.features`` (feature maps),
``dogbo.experiment`` and ``dogbo.apps`` (wiring and command-line entry points).
"""

from importlib import import_module

__version__ = "0.1.0"

_EXPORTS = {
    "DoGKernel": "dogbo.gp.kernels",
    "AdjustedDoGKernel": "dogbo.gp.kernels",
    "FeatureTable": "dogbo.gp.features",
    "FeatureMap": "dogbo.gp.features",
    "as_feature_map": "dogbo.gp.features",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    # imported on first use, so `import dogbo.sim` does not pull in torch and vice versa
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'dogbo' has no attribute {name!r}")
