r"""The mismatch GP of :class:`~dogbo.gp.kernels.AdjustedDoGKernel`: hardware observations, a
BoTorch GP :math:`g` fitted to the sim-vs-hardware feature mismatch, and its posterior mean
:math:`\bar g`.

With ``c = episode_ratio`` (a 30 s hardware DoG rescaled to 5 s) and ``s = scale``, the targets
are :math:`d_i = (\phi_{sim}(x_i) - c\,\phi_{hw}(x_i)) / s`; :math:`g` is a ``SingleTaskGP`` on
``x`` (or on :math:`\phi_{sim}(x)`, ``space="phi"``) fitted from scratch at every update, and
:math:`\bar g \equiv 0` before any observation.  :class:`MismatchGP` is the adjusted kernel's
:class:`~dogbo.gp.cache.SharedState`: held by reference by the kernel and all its copies, never a
submodule, so the outer model's ``fit_gpytorch_mll`` never trains :math:`g`.

:math:`\bar g` is computed from the pieces of the fitted model (never through ``g.posterior``,
which would form a dense ``rows x rows`` block) with
:func:`~dogbo.gp.numerics.chunked_posterior_mean`; for a
:class:`~dogbo.gp.features.FeatureTable` it is computed on the whole grid once per update and then
looked up by row index.

This module imports only torch, gpytorch, botorch and the GP layer's helpers.
"""

from __future__ import annotations

import math
import warnings

import gpytorch
import torch
from botorch.exceptions.warnings import InputDataWarning
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from gpytorch.means import ZeroMean
from gpytorch.utils.warnings import GPInputWarning
from torch import Tensor

from dogbo.gp import fit as gpfit
from dogbo.gp import numerics
from dogbo.gp.cache import SharedState
from dogbo.gp.crosscov import SharedRBF
from dogbo.gp.features import FeatureMap, FeatureTable, apply_feature_map

__all__ = ["GRID_LAZY_ROWS", "MEAN_CHUNK_ROWS", "PRIOR_MEANS", "SPACES", "MismatchGP"]

#: Rows per block of the posterior-mean sweeps (read at call time; tests lower it to force chunks).
MEAN_CHUNK_ROWS = numerics.MEAN_CHUNK_ROWS
#: A table lookup of at least this many rows per member computes ḡ on the whole grid (once per
#: refit); smaller ones (training rows) are computed directly.
GRID_LAZY_ROWS = 512
#: The mismatch GP's prior means (``prior_mean``) and input spaces (``space``).
PRIOR_MEANS = ("constant", "zero")
SPACES = ("x", "phi")


class MismatchGP(SharedState):
    r"""Hardware observations, the mismatch GP :math:`g` and its posterior mean :math:`\bar g`.

    Args:
        feature_map: :math:`\phi_{sim}`, ``... x n x d -> ... x n x m``.
        batch_shape: ``()`` (None) or ``(b,)``: one GP per batch member (one batched ``SingleTaskGP``).
        episode_ratio: ``c``.
        scale: ``s`` (used while a member has fewer than 2 observations with ``learn_scale``).
        learn_scale: set ``s`` per member to the sample std of its raw differences
            :math:`\phi_{sim} - c\,\phi_{hw}` (pooled over observations and columns).
        noise: None (inferred) or a fixed observation-noise variance of ``d``.
        prior_mean: ``"constant"`` (fitted constant mean on standardised ``d``) or ``"zero"``
            (zero mean on ``d`` divided by its root mean square).
        space: ``"x"`` (``g`` on the inputs, which must lie in the unit cube) or ``"phi"`` (``g`` on
            :math:`\phi_{sim}(x)`, scaled to [0, 1] per column by the table's range, or for other
            maps by the range of the observed :math:`\phi_{sim}`).

    ``B = prod(batch_shape)`` members; internal tensors are float64 and carry an explicit
    leading ``B`` dimension where noted.  Every change (:meth:`add`, :meth:`refit`, a new feature
    map) bumps :attr:`generation`, so the kernels' feature caches drop their entries.
    """

    def __init__(
        self,
        feature_map: FeatureMap,
        batch_shape: torch.Size | None = None,
        episode_ratio: float = 5.0 / 30.0,
        scale: float = 10.0,
        learn_scale: bool = False,
        noise: float | None = None,
        prior_mean: str = "constant",
        space: str = "x",
    ):
        batch_shape = torch.Size() if batch_shape is None else torch.Size(batch_shape)
        if len(batch_shape) > 1:
            raise NotImplementedError(f"the mismatch GP supports batch_shape () or (b,), got {tuple(batch_shape)}")
        if prior_mean not in PRIOR_MEANS:
            raise ValueError(f"mismatch_mean must be one of {PRIOR_MEANS}, got {prior_mean!r}")
        if space not in SPACES:
            raise ValueError(f"mismatch_space must be one of {SPACES}, got {space!r}")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be positive and finite, got {scale}")
        if not math.isfinite(episode_ratio):
            raise ValueError(f"episode_ratio must be finite, got {episode_ratio}")
        if noise is not None and not (noise > 0):
            raise ValueError(f"mismatch_noise must be positive, got {noise}")
        super().__init__(feature_map)
        self.batch_shape = batch_shape
        self.B = int(math.prod(self.batch_shape)) if len(self.batch_shape) else 1
        self.episode_ratio = float(episode_ratio)
        self.scale0 = float(scale)
        self.learn_scale = bool(learn_scale)
        self.noise = None if noise is None else float(noise)
        self.prior_mean = prior_mean
        self.space = space
        self.X: Tensor | None = None  # *bs x k x d (as given)
        self.phi_hw: Tensor | None = None  # *bs x k x m (float64)
        self._reset_fit()

    # -- bookkeeping ---------------------------------------------------------------------------
    @property
    def m(self) -> int:
        """Feature columns of φ_sim (and of ``d`` and ḡ)."""
        return self.feature_map.num_features

    @property
    def num_observations(self) -> int:
        """Hardware observations per batch member so far."""
        return 0 if self.X is None else int(self.X.shape[-2])

    def _reset_fit(self) -> None:
        self.model: SingleTaskGP | None = None
        self.targets: Tensor | None = None  # d, *bs x k x m
        self.scale_B = torch.full((self.B, 1, 1), self.scale0, dtype=torch.float64)  # s per member
        self.const_B: Tensor | None = None  # B x 1 x m, used with exactly one observation
        self._gbar_grid: Tensor | None = None  # B x N x m, for a FeatureTable (see gbar_grid)
        self._grid_pending = False
        self._pred: dict | None = None
        self._rms: Tensor | None = None  # *bs x 1 x m, the scale of d (prior_mean "zero")
        self._phi_range: tuple[Tensor, Tensor] | None = None  # lo, span of φ (space "phi")

    def set_feature_map(self, feature_map: FeatureMap) -> None:
        """Use another φ_sim: the stored hardware inputs must be valid for it; ``d`` and ``g`` are
        recomputed (``d`` depends on φ_sim(X))."""
        if self.X is not None:
            apply_feature_map(feature_map, self.X)
        self.feature_map = feature_map
        self.refit()

    @property
    def gbar_grid(self) -> Tensor | None:
        """ḡ on every row of a FeatureTable map, ``B x N x m`` (None for other maps or < 2 points).

        Computed on first use after a refit, not in the refit: the first large request is the
        acquisition's sweep over the grid, which runs where many threads pay off.
        """
        if self._grid_pending:
            grid = self.feature_map.grid.to(device=self.targets.device)
            rows = grid if self.space == "x" else self.inputs(grid, self.feature_map.values)
            fast = self.shared_mean(rows)
            if fast is None:
                fast = self.mean(grid.expand(self.B, *grid.shape), None)
            self._gbar_grid = fast.cpu().contiguous()
            self._grid_pending = False
        return self._gbar_grid

    # -- observations and fit ------------------------------------------------------------------
    def add(self, X: Tensor, phi_hw: Tensor) -> None:
        """Add ``batch_shape x k x d`` hardware inputs and their ``batch_shape x k x m`` features
        (unscaled) and refit; nothing is stored if any check fails."""
        bs, m = self.batch_shape, self.m
        if not torch.is_tensor(X) or not torch.is_tensor(phi_hw):
            raise TypeError("X and phi_hw must be tensors")
        if phi_hw.dim() == X.dim() - 1 and m == 1:
            phi_hw = phi_hw.unsqueeze(-1)
        if X.dim() != len(bs) + 2 or X.shape[:-2] != bs:
            raise ValueError(f"X must have shape {tuple(bs)} x k x d, got {tuple(X.shape)}")
        k = X.shape[-2]
        if phi_hw.shape != bs + torch.Size([k, m]):
            raise ValueError(
                f"phi_hw must have shape {tuple(bs + torch.Size([k, m]))} (batch_shape x k x m), "
                f"got {tuple(phi_hw.shape)}"
            )
        if k == 0:
            return
        if not bool(torch.isfinite(X).all()) or not bool(torch.isfinite(phi_hw).all()):
            raise ValueError("X and phi_hw must be finite")
        if bool((X < 0).any()) or bool((X > 1).any()):
            raise ValueError(
                "the mismatch GP expects inputs normalised to the unit cube [0, 1]^d; "
                f"got values in [{float(X.min())}, {float(X.max())}]"
            )
        if self.X is not None:
            if X.shape[-1] != self.X.shape[-1]:
                raise ValueError(f"X has {X.shape[-1]} columns, earlier observations had {self.X.shape[-1]}")
            X = torch.cat([self.X, X.to(self.X)], dim=-2)
            phi_hw = torch.cat([self.phi_hw, phi_hw.to(self.phi_hw)], dim=-2)
        # validate φ_sim before committing (e.g. X off the table grid raises here)
        apply_feature_map(self.feature_map, X)
        self.X, self.phi_hw = X.detach(), phi_hw.detach().to(torch.float64)
        self.refit()

    def refit(self) -> None:
        """Recompute d, s, g and ḡ from the stored observations (and bump the generation)."""
        self._reset_fit()
        self.bump()
        if self.X is None:
            return
        X, bs, m, B = self.X, self.batch_shape, self.m, self.B
        k = X.shape[-2]
        with torch.no_grad():
            phi_sim = apply_feature_map(self.feature_map, X).to(torch.float64)
            raw = phi_sim - self.episode_ratio * self.phi_hw.to(phi_sim)  # *bs x k x m
            s = torch.full((B, 1, 1), self.scale0, dtype=torch.float64, device=raw.device)
            if self.learn_scale and k >= 2:
                std = raw.reshape(B, -1).std(dim=-1).reshape(B, 1, 1)
                ok = torch.isfinite(std) & (std > 0)
                s = torch.where(ok, std, s)
            self.scale_B = s
            d = raw / s.reshape(bs + torch.Size([1, 1]))
            self.targets = d
        if k == 1 and self.prior_mean == "constant":  # a constant mean of one point: that point
            self.const_B = d.reshape(B, 1, m).clone()
            return
        if self.space == "phi":
            fm = self.feature_map
            v = fm.values.to(torch.float64) if isinstance(fm, FeatureTable) else phi_sim.reshape(-1, m)
            lo, hi = v.min(dim=0).values, v.max(dim=0).values
            span = torch.where(hi > lo, hi - lo, torch.ones_like(hi))
            self._phi_range = (lo.to(phi_sim.device), span.to(phi_sim.device))
        self.model = self._fit_gp(self.inputs(X.to(torch.float64), phi_sim), d)
        self._pred = self._prediction_pieces(self.model)
        self._grid_pending = isinstance(self.feature_map, FeatureTable)  # see gbar_grid

    def inputs(self, x: Tensor, phi: Tensor | None = None) -> Tensor:
        r"""The GP's inputs for rows ``x`` (``... x d``): ``x`` itself, or for ``space="phi"``
        :math:`\phi_{sim}(x)` scaled to [0, 1] per column (``... x m``). ``phi``: φ_sim(x) if known."""
        if self.space == "x":
            return x
        if phi is None:
            phi = apply_feature_map(self.feature_map, x)
        lo, span = self._phi_range
        return (phi.to(device=lo.device, dtype=torch.float64) - lo) / span

    def _fit_gp(self, train_X: Tensor, d: Tensor) -> SingleTaskGP:
        yvar = None if self.noise is None else torch.full_like(d, self.noise)
        with warnings.catch_warnings():
            # d may be (nearly) constant for a member; Standardize copes (std -> 1), the warning
            # about unstandardised outcomes is then noise.
            warnings.simplefilter("ignore", InputDataWarning)
            if self.prior_mean == "constant":
                model = SingleTaskGP(
                    train_X,
                    d,
                    train_Yvar=yvar,
                    outcome_transform=Standardize(m=self.m, batch_shape=self.batch_shape),
                )
            else:  # prior mean 0: d in units of its root mean square (not centred), zero mean
                rms = d.square().mean(dim=-2, keepdim=True).sqrt()  # *bs x 1 x m
                rms = torch.where(rms > 0, rms, torch.ones_like(rms))
                self._rms = rms
                model = SingleTaskGP(
                    train_X,
                    d / rms,
                    train_Yvar=None if yvar is None else yvar / rms.square(),
                    mean_module=ZeroMean(
                        batch_shape=self.batch_shape + (torch.Size([self.m]) if self.m > 1 else torch.Size())
                    ),
                    outcome_transform=None,
                )
        if not gpfit.fit(model):  # keep the initial hyperparameters
            warnings.warn("mismatch GP fit failed, using initial hyperparameters", RuntimeWarning, stacklevel=2)
        model.eval()
        for p in model.parameters():
            p.requires_grad_(False)
        return model

    def _prediction_pieces(self, model: SingleTaskGP) -> dict:
        """Train inputs, (K + Σ)⁻¹(y − μ), the prior mean and the outcome scaling constants."""
        with torch.no_grad(), gpytorch.settings.skip_posterior_variances(), warnings.catch_warnings():
            # with one observation the row below is all the training data: GPyTorch's warning that
            # an eval-mode call on the training inputs may be a mistake does not apply
            warnings.simplefilter("ignore", GPInputWarning)
            tin = model.train_inputs[0]
            model(tin[..., :1, :])  # builds the prediction strategy (and its mean cache)
            alpha = model.prediction_strategy.mean_cache.detach()
        if self.prior_mean == "constant":
            ot = model.outcome_transform
            mu, ymean, ystd = model.mean_module.constant.detach(), ot.means.detach(), ot.stdvs.detach()
        else:
            mu = alpha.new_zeros(alpha.shape[:-1])
            ystd = self._rms
            ymean = torch.zeros_like(ystd)
        return {
            "train": tin,  # *bs (x m) x k x d
            "alpha": alpha,  # *bs (x m) x k
            "mu": mu,  # *bs (x m)
            "ymean": ymean,  # *bs x 1 x m
            "ystd": ystd,  # *bs x 1 x m
        }

    # -- posterior means -----------------------------------------------------------------------
    def shared_mean(self, rows: Tensor) -> Tensor | None:
        r"""Posterior mean of :math:`g` (units of d) on GP input rows ``N x d'`` shared by all
        members (see :meth:`inputs`): ``B x N x m``, through one
        :class:`~dogbo.gp.crosscov.SharedRBF` for every member; None unless g's kernel is an RBF."""
        pr = self._pred
        train = pr["train"]  # *bs (x m) x k x d
        k, dim = train.shape[-2:]
        flat = train.reshape(-1, k, dim)
        fast = SharedRBF.of(self.model.covar_module, flat)
        if fast is None:
            return None
        B, m, N = self.B, self.m, rows.shape[0]
        out = numerics.chunked_posterior_mean(
            fast,
            rows.to(torch.float64),
            pr["alpha"].reshape(-1, k),
            pr["mu"].reshape(-1),
            chunk_rows=MEAN_CHUNK_ROWS,
        )  # M x N, M = B (x m)
        mean = out.reshape(B, m, N).transpose(-1, -2) if m > 1 else out.reshape(B, N, 1)
        return pr["ymean"].reshape(B, 1, m) + pr["ystd"].reshape(B, 1, m) * mean

    def mean(self, xr: Tensor, ids: Tensor | None) -> Tensor:
        r"""Posterior mean of :math:`g` (units of d) at rows that may differ per position:
        ``P x R x d -> P x R x m`` (float64), through g's own kernel.

        ``ids`` (long, ``P``) names the batch member of each of the ``P`` positions; ``None``
        means ``P == B`` positions in member order (or any ``P`` when ``batch_shape == ()``).
        Only ``rows x k`` cross-covariances are formed, in chunks: never an ``R x R`` matrix.
        """
        pr, model, m = self._pred, self.model, self.m
        assert pr is not None and model is not None
        P, R = xr.shape[0], xr.shape[1]
        covar = model.covar_module
        train, alpha, mu = pr["train"], pr["alpha"], pr["mu"]
        ymean, ystd = pr["ymean"], pr["ystd"]
        if ids is not None and len(self.batch_shape) > 0:
            ids = ids.to(train.device)
            covar = covar[ids]
            train, alpha, mu, ymean, ystd = train[ids], alpha[ids], mu[ids], ymean[ids], ystd[ids]
        xr = self.inputs(xr.to(dtype=torch.float64, device=train.device))

        if m == 1:  # k(train, block) as a view of GPyTorch's k(block, train): P x k x c

            def cross(xc: Tensor) -> Tensor:
                return covar.forward(xc, train).transpose(-1, -2)
        else:  # one GP per column: P x m x k x c

            def cross(xc: Tensor) -> Tensor:
                return covar.forward(xc.unsqueeze(-3), train).transpose(-1, -2)

        mean = numerics.chunked_posterior_mean(cross, xr, alpha, mu, chunk_rows=MEAN_CHUNK_ROWS)
        mean = mean.unsqueeze(-1) if m == 1 else mean.transpose(-1, -2)  # P x R x m
        res = ymean + ystd * mean
        return res.expand(P, R, m) if res.shape[0] != P else res

    def _is_identity(self, batch_ids: Tensor) -> bool:
        kbs = batch_ids.shape[:-2]
        if len(self.batch_shape) == 0:
            return True  # one member: broadcasting serves every position
        return kbs == self.batch_shape and torch.equal(batch_ids.reshape(-1).cpu(), torch.arange(self.B))

    def gbar(self, x: Tensor, batch_ids: Tensor, idx: Tensor | None = None) -> Tensor:
        r""":math:`\bar g(x)` per batch position: ``... x n x d -> broadcast(..., kbs) x n x m``.

        ``batch_ids`` is the kernel's ``kbs x 1 x 1`` member map; ``idx`` are table row indices
        of ``x`` (FeatureTable fast path).
        """
        m = self.m
        kbs = batch_ids.shape[:-2]
        n = x.shape[-2]
        full = torch.broadcast_shapes(x.shape[:-2], kbs)
        ids = batch_ids.reshape(-1).to(x.device)
        k = self.num_observations
        if k == 0:
            return torch.zeros(*full, n, m, dtype=torch.float64, device=x.device)
        if self.const_B is not None:  # one observation, constant mean: ḡ is its d
            c = self.const_B.to(x.device)[ids].reshape(*kbs, 1, m)
            return c.expand(*full, n, m)
        if idx is not None and (
            self._gbar_grid is not None or (self._grid_pending and idx.shape[-1] >= GRID_LAZY_ROWS)
        ):
            # numpy gather (no torch thread-pool overhead); broadcast(kbs x 1, ... x n) x m
            sel = self.gbar_grid.numpy()[ids.cpu().numpy().reshape(*kbs, 1), idx.cpu().numpy()]
            return torch.from_numpy(sel).to(x.device)
        # generic path: move the kernel batch dims to the front as P positions
        P = ids.numel()
        nk = len(kbs)
        xe = x.expand(*full, n, x.shape[-1])
        lead = full[: len(full) - nk]
        L = int(math.prod(lead)) if len(lead) else 1
        xr = xe.reshape(L, P, n, x.shape[-1]).transpose(0, 1).reshape(P, L * n, x.shape[-1])
        mean = self.mean(xr, None if self._is_identity(batch_ids) else ids)  # P x (L n) x m
        mean = mean.reshape(P, L, n, m).transpose(0, 1).reshape(*full, n, m)
        return mean.to(x.device)

    def scale_at(self, batch_ids: Tensor) -> Tensor:
        """s per kernel batch position, ``kbs x 1 x 1``."""
        return self.scale_B[batch_ids.reshape(-1).to(self.scale_B.device)].reshape(batch_ids.shape)
