"""``se``: a GP with a squared-exponential ARD kernel on the controller parameters x."""

from __future__ import annotations

from botorch.models import SingleTaskGP

from dogbo.bo.methods import register
from dogbo.bo.methods.base import Method


@register
class SE(Method):
    name = "se"

    def model(self, X, Y):
        # BoTorch's default: constant mean, RBF-ARD kernel on x with dimension-scaled priors
        return SingleTaskGP(X, Y, outcome_transform=None)
