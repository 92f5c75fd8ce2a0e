"""DoGKernel in a plain BoTorch loop on a Branin-like problem (python docs/examples/kernel_example.py).

Its output is quoted in docs/kernels.md; tests/gp/test_kernel_example.py checks that the quote is
what it prints.
"""

import math
import warnings

import torch
from botorch.acquisition import LogExpectedImprovement
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.optim import optimize_acqf_discrete
from gpytorch.kernels import ScaleKernel
from gpytorch.mlls import ExactMarginalLogLikelihood

from dogbo import DoGKernel, FeatureTable


def phi(X):  # the user's "cheap simulation": two smooth features of x in [0, 1]^2
    x1, x2 = 15 * X[..., 0] - 5, 15 * X[..., 1]
    return torch.stack([x2 - 5.1 / (4 * math.pi**2) * x1**2 + 5 / math.pi * x1 - 6, torch.cos(x1)], -1)


def f(X):  # the expensive objective (negated Branin): simple in phi, wiggly in x
    p = phi(X)
    return -(p[..., 0] ** 2 + 10 * (1 - 1 / (8 * math.pi)) * p[..., 1] + 10)


torch.manual_seed(0)
torch.set_num_threads(1)  # tiny GPs: one thread is faster on busy cores
warnings.filterwarnings("ignore", message=".*not p.d.*")
g = torch.linspace(0, 1, 60, dtype=torch.float64)
grid = torch.cartesian_prod(g, g)  # 3600 candidates; phi is precomputed on them
table = FeatureTable(grid, phi(grid))
optimum = f(grid).max()
for name, make in [("DoG", lambda: ScaleKernel(DoGKernel(table))), ("SE on x", lambda: None)]:
    idx = torch.randperm(len(grid))[:2].tolist()
    for _ in range(12):
        X, Y = grid[idx], f(grid[idx]).unsqueeze(-1)
        model = SingleTaskGP(X, Y, covar_module=make())
        fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        left = torch.ones(len(grid), dtype=torch.bool)
        left[idx] = False  # evaluated points leave the candidate set
        x_new, _ = optimize_acqf_discrete(LogExpectedImprovement(model, best_f=Y.max()), 1, grid[left])
        idx.append(int(table.index(x_new)[0]))
    best = f(grid[idx]).cummax(0).values
    found = (best == optimum).nonzero()
    when = f"at trial {int(found[0]) + 1}" if len(found) else f"not in {len(idx)} trials"
    print(
        f"{name:8s} best after 2/5/8/11/14 trials:",
        " ".join(f"{best[i]:8.3f}" for i in (1, 4, 7, 10, 13)),
        f"  optimum {when}",
    )
print(f"grid optimum: {optimum:.3f}")
