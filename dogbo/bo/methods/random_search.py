"""``random``: random search over the candidate grid, the baseline every BO method must beat.

Each trial picks, for every run, one of its unevaluated grid points uniformly at random. No
model, no hyperparameters: it shows how hard a setting is (if random search walks by trial 10,
no method can be much faster). The first ``ninit`` trials are the same random points every other
method starts from; later picks come from a generator seeded by (setting seed, run, trial), so a
run's picks do not depend on the other runs.
"""

from __future__ import annotations

import numpy as np
import torch

from dogbo.bo.methods import register
from dogbo.bo.methods.base import Method, Proposal, ProposeOptions


@register
class RandomSearch(Method):
    name = "random"

    def __init__(self, data, **options):
        super().__init__(data, **options)
        # the engine seeds torch with the setting's seed just before it creates the method
        self._stream = int(torch.randint(0, 2**31 - 1, (1,)))

    def propose(
        self,
        X: torch.Tensor | None,
        Y: torch.Tensor | None,
        costs: torch.Tensor | None,
        available: torch.Tensor,
        options: ProposeOptions,
    ) -> Proposal:
        ntried = 0 if X is None else X.shape[-2]
        idx = torch.empty(available.shape[0], dtype=torch.long)
        for run, free in enumerate(available.numpy()):
            choices = np.flatnonzero(free)
            if len(choices) == 0:
                raise ValueError(f"run {run} has no unevaluated grid point left")
            idx[run] = int(np.random.default_rng([self._stream, run, ntried]).choice(choices))
        return Proposal(index=idx)
