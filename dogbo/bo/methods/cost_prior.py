"""``cost_prior``: the simulated cost map as the GP's prior mean, SE-ARD kernel on x."""

from __future__ import annotations

import torch
from botorch.models import SingleTaskGP
from gpytorch.means import Mean

from dogbo.bo.methods import register
from dogbo.bo.methods.base import Method, cost_to_y
from dogbo.gp.features import FeatureTable


class TableMean(Mean):
    """Prior mean ``a + b·ŷ_sim(x)`` from a table of simulated outcomes on the grid.

    ``a`` (init 0) and ``b`` (init 1) are learned with the other hyperparameters, per batch
    member. The table is looked up exactly (grid rows only), like the DoG features.
    """

    def __init__(self, table: FeatureTable, batch_shape: torch.Size | None = None):
        super().__init__()
        batch_shape = torch.Size() if batch_shape is None else torch.Size(batch_shape)
        self._table = [table]  # a list: not a submodule or buffer, so batching never copies it
        self.register_parameter("offset", torch.nn.Parameter(torch.zeros(*batch_shape, 1)))
        self.register_parameter("gain", torch.nn.Parameter(torch.ones(*batch_shape, 1)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y_sim = self._table[0](x).squeeze(-1)  # ... x n
        return self.offset + self.gain * y_sim


@register
class CostPrior(Method):
    name = "cost_prior"
    uses_refit_gate = True
    needs_cost = True

    def __init__(self, data, **options):
        super().__init__(data, **options)
        self.table = FeatureTable(data.grid, cost_to_y(data.cost_sim).unsqueeze(-1))

    def model(self, X, Y):
        return SingleTaskGP(X, Y, mean_module=TableMean(self.table, X.shape[:-2]), outcome_transform=None)
