"""``adjusted_dog`` and ``adjusted_dog_1d``: DoG features adjusted by a mismatch GP.

φ_adj(x) = [φ_sim(x), ḡ(x)] (or φ_sim(x) − s·ḡ(x) for the 1-D variant), where ḡ is the
posterior mean of a GP fitted per run to d = (φ_sim − c·φ_hw) / s of that run's hardware trials.
"""

from __future__ import annotations

import copy

from botorch.models import SingleTaskGP
from gpytorch.kernels import ScaleKernel

from dogbo.bo.methods import register
from dogbo.bo.methods.base import Method
from dogbo.gp.features import FeatureTable
from dogbo.gp.kernels import AdjustedDoGKernel


@register
class AdjustedDoG(Method):
    name = "adjusted_dog"
    variant = "concat"
    uses_refit_gate = True
    needs_features = True

    def __init__(
        self,
        data,
        episode_ratio: float = 5.0 / 30.0,
        scale: float = 10.0,
        learn_scale: bool = False,
        mismatch_mean: str = "constant",
        mismatch_space: str = "x",
    ):
        super().__init__(data)
        self.table = FeatureTable(data.grid, data.phi_sim)
        self.kernel = AdjustedDoGKernel(
            self.table,
            episode_ratio=episode_ratio,
            scale=scale,
            learn_scale=learn_scale,
            variant=self.variant,
            batch_shape=(data.nruns,),
            mismatch_mean=mismatch_mean,
            mismatch_space=mismatch_space,
        )
        self._last_x = None
        # the kernel persists across trials (it holds the mismatch GP); its base kernel's
        # hyperparameters must not: every model starts from the same defaults, as for `dog`
        self._base_defaults = copy.deepcopy(self.kernel.base_kernel.state_dict())

    def model(self, X, Y):
        batch = X.shape[:-2]
        self.kernel.clear_cache()
        self.kernel.base_kernel.load_state_dict(self._base_defaults)
        return SingleTaskGP(X, Y, covar_module=ScaleKernel(self.kernel, batch_shape=batch), outcome_transform=None)

    def observe(self, X, result):
        self.kernel.update_mismatch(X.unsqueeze(-2), result.phi_hw.unsqueeze(-2))
        self._last_x = X

    def trace(self):
        if self._last_x is None:
            return {}
        return {"g_bar": self.kernel.mismatch_mean(self._last_x.unsqueeze(-2)).squeeze(-2)}


@register
class AdjustedDoG1D(AdjustedDoG):
    name = "adjusted_dog_1d"
    variant = "difference"


@register
class Recommended(AdjustedDoG):
    """dogbo's recommended method: the adjusted kernel with the mismatch GP on φ_sim and a zero
    prior mean (the selection rule's choice on runs 1-50, :func:`dogbo.results.claims.select_recommended`;
    docs/results/recommend/selection.md). Any option can still be overridden."""

    name = "dogbo"

    def __init__(
        self,
        data,
        episode_ratio: float = 5.0 / 30.0,
        scale: float = 10.0,
        learn_scale: bool = False,
        mismatch_mean: str = "zero",
        mismatch_space: str = "phi",
    ):
        super().__init__(data, episode_ratio, scale, learn_scale, mismatch_mean, mismatch_space)
