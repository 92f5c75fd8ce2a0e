"""Benchmark of one lockstep BO iteration: batched GP fit + discrete LogEI, no simulation.

50 runs advance together on a 200,000-point grid (the 50-D map's size); each run holds ``--n``
observations. Prints, for each method, the seconds of the mismatch-GP update (adjusted DoG), of
the hyperparameter fit started from the defaults ("cold", the reference's protocol) and from the
previous trial's fit ("warm", ``warm_start=true``), and of the acquisition (every repetition a
whole iteration, from the state after the previous trial). Side by side: for models the lean
marginal likelihood of ``dogbo.gp.fit`` computes, the same cold fit through GPyTorch's own loss
(wall and CPU seconds: CPU time of one torch thread hardly depends on what else runs on the
cores); for RBF kernels on x the acquisition through the kernel's own call. Ends with the peak
memory of the process (goals: <= 3 s per iteration, <= 4 GB).

    python scripts/bench_bo.py [--runs 50] [--grid 200000] [--dim 50] [--n 20] [--methods se dog adjusted_dog]
"""

from __future__ import annotations

import argparse
import resource
import time
import warnings

import torch
from botorch.exceptions.warnings import InputDataWarning
from botorch.optim.closures import get_loss_closure
from gpytorch.mlls import ExactMarginalLogLikelihood

from dogbo.bo import acquisition
from dogbo.bo import methods as registry
from dogbo.bo.methods import base
from dogbo.bo.methods.base import SettingData, TrialResult, cost_to_y
from dogbo.gp import fit as gpfit


def mll_per_member(model) -> torch.Tensor:
    """The exact marginal log likelihood (with priors) per run, divided by n, at the fitted values."""
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    model.train()
    with torch.no_grad():
        value = -get_loss_closure(mll)()
    model.eval()
    return value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--grid", type=int, default=200_000)
    ap.add_argument("--dim", type=int, default=50)
    ap.add_argument("--n", type=int, default=20, help="observations per run")
    ap.add_argument("--methods", nargs="+", default=["se", "dog", "adjusted_dog", "cost_prior"])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--torch-threads", type=int, default=1, help="fits, as dogbo-run's torch_threads")
    ap.add_argument("--acq-threads", type=int, default=2, help="acquisition, as dogbo-run's nthread")
    args = ap.parse_args()
    torch.set_num_threads(args.torch_threads)
    warnings.simplefilter("ignore", InputDataWarning)  # outcomes use dogbo's fixed affine scaling

    g = torch.Generator().manual_seed(0)
    grid = torch.rand(args.grid, args.dim, generator=g, dtype=torch.float64)
    # a bimodal DoG-like feature and a cost that follows it
    phi = 80 * torch.sigmoid(20 * (grid[:, :2].sum(-1) - 1.2)) + torch.rand(args.grid, generator=g)
    cost = (100 - phi).clamp(0, 100)
    data = SettingData(grid=grid, phi_sim=phi.unsqueeze(-1), cost_sim=cost, nruns=args.runs)
    idx = torch.stack([torch.randperm(args.grid, generator=g)[: args.n] for _ in range(args.runs)])
    X = grid[idx]  # R x n x d
    c = cost[idx] + 5 * torch.rand(args.runs, args.n, generator=g, dtype=torch.float64)
    Y = cost_to_y(c).unsqueeze(-1)
    available = torch.ones(args.runs, args.grid, dtype=torch.bool)
    available[torch.arange(args.runs)[:, None], idx] = False
    print(
        f"{args.runs} runs x {args.n} observations, grid {args.grid} x {args.dim}, "
        f"torch threads: {args.torch_threads} (fits), {args.acq_threads} (acquisition)"
    )
    for name in args.methods:
        phi_hw = (
            phi[idx].unsqueeze(-1) * 6 * (1 + 0.1 * torch.randn(args.runs, args.n, 1, generator=g, dtype=torch.float64))
        )
        for rep in range(args.repeat):
            # every repetition is a whole iteration: the method as it was after the previous
            # trial (not timed), then the iteration's own observation (which refits the mismatch GP)
            method = registry.get(name)(data)
            kernel = getattr(method, "kernel", None)
            if kernel is not None:  # what the mismatch GP has seen before this iteration
                kernel.update_mismatch(X[:, :-1], phi_hw[:, :-1])
            with warnings.catch_warnings():  # the previous trial's fit, for the warm start
                warnings.simplefilter("ignore", InputDataWarning)
                prev = method.model(X[:, :-1], Y[:, :-1])
            if base.fit(prev):
                method._fitted = {n: p.detach().clone() for n, p in prev.named_parameters()}
            t0 = time.perf_counter()
            method.observe(X[:, -1], TrialResult(cost=c[:, -1], walked=c[:, -1] < 50, phi_hw=phi_hw[:, -1]))
            t_obs = time.perf_counter() - t0
            fits, cpu = {}, {}
            for start in ("cold", "warm"):
                t0, c0 = time.perf_counter(), time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", InputDataWarning)
                    model = method.model(X, Y)
                if start == "warm":
                    method.warm_start(model)
                base.fit(model)
                model.eval()
                fits[start], cpu[start] = time.perf_counter() - t0, time.process_time() - c0
            # the models of a method may share modules (adjusted DoG's kernel holds the mismatch
            # GP): the comparisons below refit those, so the warm fit is put back before the
            # acquisition
            fitted_state = {k: v.clone() for k, v in model.state_dict().items()}
            gp_line = ""
            if gpfit.ExactRBFLoss.of(model) is not None:
                # the same cold fit through GPyTorch's own loss, side by side
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", InputDataWarning)
                    ref = method.model(X, Y)
                t0, c0 = time.perf_counter(), time.process_time()
                gpfit.fit(ref, lean=False)
                t_ref, c_ref = time.perf_counter() - t0, time.process_time() - c0
                ours, theirs = mll_per_member(model), mll_per_member(ref)
                gap = ours - theirs
                gp_line = (
                    f"\n  {'':12s}   GPyTorch's loss: fit cold {t_ref:5.2f} s ({t_ref / fits['cold']:3.1f}x), "
                    f"CPU {c_ref:5.2f} s against {cpu['cold']:5.2f} s ({c_ref / cpu['cold']:3.1f}x); "
                    f"fitted MLL per point, lean minus GPyTorch's: median {gap.median():+.1e}, "
                    f"range [{gap.min():+.1e}, {gap.max():+.1e}]; worst member {ours.min():.2f} lean, "
                    f"{theirs.min():.2f} GPyTorch's"
                )
            model.load_state_dict(fitted_state)
            t1 = time.perf_counter()
            best = Y.squeeze(-1).max(-1).values
            with base.torch_threads(args.acq_threads):
                pick, _ = acquisition.maximize_discrete_log_ei(model, grid, available, best)
            t_acq = time.perf_counter() - t1
            line = (
                f"  {name:12s} run {rep + 1}: observe {t_obs:5.2f} s, fit cold {fits['cold']:5.2f} s / "
                f"warm {fits['warm']:5.2f} s, acquisition {t_acq:5.2f} s; iteration cold "
                f"{t_obs + fits['cold'] + t_acq:5.2f} s / warm {t_obs + fits['warm'] + t_acq:5.2f} s"
            )
            line += gp_line
            if acquisition.SharedRBF.of(model.covar_module, X) is not None:
                # the same acquisition through the kernel's own call, side by side
                t2 = time.perf_counter()
                with base.torch_threads(args.acq_threads):
                    pick_slow, _ = acquisition.maximize_discrete_log_ei(model, grid, available, best, fast_rbf=False)
                t3 = time.perf_counter() - t2
                line += (
                    f"\n  {'':12s}   generic kernel path: acquisition {t3:5.2f} s ({t3 / t_acq:3.1f}x), "
                    f"same argmax: {bool(torch.equal(pick, pick_slow))}"
                )
            print(line, flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"peak memory (process RSS): {peak:.2f} GB (goal <= 4 GB); goal <= 3 s per iteration")


if __name__ == "__main__":
    main()
