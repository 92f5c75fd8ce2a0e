"""``dog``: SE kernel in the simulated Determinants-of-Gait feature space, k(φ(x), φ(x'))."""

from __future__ import annotations

from botorch.models import SingleTaskGP
from gpytorch.kernels import ScaleKernel

from dogbo.bo.methods import register
from dogbo.bo.methods.base import Method
from dogbo.gp.features import FeatureTable
from dogbo.gp.kernels import DoGKernel


@register
class DoG(Method):
    name = "dog"
    uses_refit_gate = True
    needs_features = True

    def __init__(self, data, **options):
        super().__init__(data, **options)
        self.table = FeatureTable(data.grid, data.phi_sim)

    def model(self, X, Y):
        batch = X.shape[:-2]
        kernel = ScaleKernel(DoGKernel(self.table, batch_shape=batch), batch_shape=batch)
        return SingleTaskGP(X, Y, covar_module=kernel, outcome_transform=None)
