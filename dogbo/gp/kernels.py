r"""GPyTorch kernels on simulation-informed features (Determinants of Gait).

* :class:`DoGKernel` -- :math:`k(x, x') = k_{base}(\phi(x), \phi(x'))`, a base kernel (default
  RBF-ARD, one lengthscale per feature column) applied to features of the inputs.
* :class:`AdjustedDoGKernel` -- the same on mismatch-adjusted features
  :math:`\phi_{adj}(x) = [\phi_{sim}(x), \bar g(x)]` ("concat") or
  :math:`\phi_{sim}(x) - s\,\bar g(x)` ("difference"), where :math:`\bar g` is the posterior
  mean of the mismatch GP (:class:`~dogbo.gp.mismatch.MismatchGP`) fitted to the
  sim-vs-hardware feature mismatch seen so far.

Shapes follow BoTorch: inputs ``batch_shape x n x d``, features ``batch_shape x n x m``.
Design notes (details in ``docs/kernels.md``):

* The feature map (possibly a 200k-row :class:`~dogbo.gp.features.FeatureTable`) -- and for the
  adjusted kernel the mismatch GP -- live in a :class:`~dogbo.gp.cache.SharedState` that deep
  copies return as it is: GPyTorch deep-copies kernels in ``Kernel.__getitem__`` /
  ``expand_batch`` (BoTorch copies models, e.g. for fantasies), and those copies share the state
  instead of copying or slicing the table.  The state is not a registered buffer or submodule, so
  ``fit_gpytorch_mll`` on the outer model never trains the mismatch GP, ``.to()`` / ``.double()``
  never touch the table, and ``state_dict`` stays small.  Changing it (``kernel.feature_map =
  ...``, ``update_mismatch``) is seen by the kernel and all its copies.
* Features are cached per kernel object (:class:`~dogbo.gp.cache.FeatureCache`); the cache is
  dropped whenever the shared state changes and is never copied.

This module imports only torch, gpytorch, botorch and the GP layer's own modules.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import torch
from botorch.models import SingleTaskGP
from gpytorch.constraints import GreaterThan
from gpytorch.kernels import Kernel, RBFKernel
from torch import Tensor

from dogbo.gp.cache import FeatureCache, SharedState
from dogbo.gp.compat import tensor_version
from dogbo.gp.features import FeatureMap, FeatureTable, apply_feature_map, as_feature_map, to_feature_map
from dogbo.gp.mismatch import MismatchGP

__all__ = ["DoGKernel", "AdjustedDoGKernel", "MIN_LENGTHSCALE"]

#: Smallest lengthscale of the default base kernel on a FeatureTable, as a fraction of its column's
#: spread (std): far below any spacing that matters, far above where distances lose precision
#: (docs/kernels.md, "The base kernel")
MIN_LENGTHSCALE = 1e-4
_VARIANTS = ("concat", "difference")

FeatureMapLike = FeatureMap | Callable[[Tensor], Tensor]


def _column_scales(feature_map: FeatureMap) -> Tensor | None:
    """Per-column std of a FeatureTable's values (a sensible initial lengthscale), else None."""
    if not isinstance(feature_map, FeatureTable):
        return None
    v = feature_map.values.to(torch.float64)
    if v.shape[0] < 2:
        return None
    std = v.std(dim=0)
    top = float(std.max())
    if not math.isfinite(top) or top <= 0:
        return None
    return std.clamp(min=1e-3 * top)


def _default_base_kernel(num_dims: int, batch_shape: torch.Size, init: Tensor | None) -> RBFKernel:
    if init is None:
        return RBFKernel(ard_num_dims=num_dims, batch_shape=batch_shape)
    # lengthscales stay above MIN_LENGTHSCALE of the column's spread: GPyTorch forms squared
    # distances as |a|² + |b|² − 2ab after centring, which for features far larger than the
    # lengthscale loses every digit
    bound = (MIN_LENGTHSCALE * init).to(torch.get_default_dtype())
    base = RBFKernel(
        ard_num_dims=num_dims, batch_shape=batch_shape, lengthscale_constraint=GreaterThan(bound.reshape(1, num_dims))
    )
    base.lengthscale = init.to(base.raw_lengthscale).expand(*batch_shape, 1, num_dims)
    return base


def _probe_width(input_dim: int | None, active_dims: Sequence[int] | None) -> int | None:
    if input_dim is not None:
        return input_dim
    return None if active_dims is None else len(torch.as_tensor(active_dims).reshape(-1))


# --------------------------------------------------------------------------------------------
# DoGKernel
# --------------------------------------------------------------------------------------------


class DoGKernel(Kernel):
    r"""Kernel on features of the inputs: :math:`k(x, x') = k_{base}(\phi(x), \phi(x'))`.

    Args:
        feature_map: :math:`\phi`, ``batch_shape x n x d -> batch_shape x n x m``: a
            :class:`~dogbo.gp.features.FeatureTable` (features precomputed on a grid), any
            :class:`~dogbo.gp.features.FeatureMap` (a callable with an integer attribute
            ``num_features``) or a plain function.  It must be row-wise, deterministic and finite.
            It is held by reference in a shared state (never copied, never a buffer) and is not
            trained.
        base_kernel: kernel on the ``m`` feature columns.  Default
            ``RBFKernel(ard_num_dims=m, batch_shape=batch_shape)``; for a FeatureTable its
            lengthscales start at the per-column std of the table's values (RBF on raw DoG values
            would otherwise start with ``exp(-900)``-small correlations and vanishing gradients)
            and are kept above :data:`MIN_LENGTHSCALE` of it (a ``GreaterThan`` constraint: below
            it GPyTorch's distances lose their precision).  Its ``active_dims`` select feature
            columns; its batch shape is the kernel's.
        num_features: ``m`` for a plain function.  If omitted, it is found from one call of the
            function on a ``1 x d`` input (the centre of the unit cube), with ``d`` from
            ``input_dim`` or ``active_dims``.  Must match the map's own ``num_features`` if it has one.
        input_dim: ``d``, the number of input columns the feature map receives (only needed to
            count a plain function's features).
        batch_shape: batch shape of the default base kernel, e.g. ``torch.Size([R])`` for ``R``
            BO runs in one batched model; with an explicit ``base_kernel`` it must equal
            ``base_kernel.batch_shape`` if given.
        active_dims: columns of ``x`` passed to the feature map (applied by GPyTorch's ``Kernel``
            before the features are computed); ``d = len(active_dims)``.
        last_dim_is_batch: not supported (True raises ``NotImplementedError``).

    Inputs ``x1: batch_shape x n x d``, ``x2: batch_shape x n' x d``; output ``batch_shape x n x
    n'`` (``batch_shape x n`` with ``diag=True``).  A :class:`~dogbo.gp.features.FeatureTable`
    answers only for its grid rows (other rows are a ``ValueError``).

    Example:
        >>> import torch
        >>> from gpytorch.kernels import ScaleKernel
        >>> from dogbo import DoGKernel, FeatureTable
        >>> grid = torch.rand(100, 3, dtype=torch.float64)  # candidates in the unit cube
        >>> table = FeatureTable(grid, grid.sum(-1, keepdim=True))  # phi precomputed on them
        >>> covar_module = ScaleKernel(DoGKernel(table))
        >>> covar = covar_module(grid[:10])  # Output: LinearOperator of size (10 x 10)
        >>>
        >>> # A plain feature function: its number of features is found from one call
        >>> kernel = DoGKernel(lambda X: torch.stack([X[..., 0], X[..., 1:].sum(-1)], -1), input_dim=3)
        >>> kernel.num_features
        2
        >>> # Batch: one kernel per BO run
        >>> batched = DoGKernel(table, batch_shape=torch.Size([4]))
        >>> batched(grid[:10]).shape  # Output: (4 x 10 x 10)
        torch.Size([4, 10, 10])
    """

    has_lengthscale = False

    def __init__(
        self,
        feature_map: FeatureMapLike,
        base_kernel: Kernel | None = None,
        *,
        num_features: int | None = None,
        input_dim: int | None = None,
        batch_shape: torch.Size | None = None,
        active_dims: Sequence[int] | None = None,
        last_dim_is_batch: bool = False,
    ):
        if last_dim_is_batch:
            raise NotImplementedError(f"{type(self).__name__} does not support last_dim_is_batch")
        feature_map = to_feature_map(feature_map, num_features, _probe_width(input_dim, active_dims))
        super().__init__(active_dims=active_dims)
        num_dims = self._base_num_dims(feature_map.num_features)
        if base_kernel is None:
            bs = torch.Size([]) if batch_shape is None else torch.Size(batch_shape)
            base_kernel = _default_base_kernel(num_dims, bs, self._initial_lengthscale(feature_map))
        elif not isinstance(base_kernel, Kernel):
            raise TypeError(f"base_kernel must be a gpytorch Kernel, got {type(base_kernel).__name__}")
        elif batch_shape is not None and torch.Size(batch_shape) != base_kernel.batch_shape:
            raise ValueError(
                f"batch_shape {tuple(batch_shape)} differs from base_kernel.batch_shape "
                f"{tuple(base_kernel.batch_shape)}"
            )
        ard = getattr(base_kernel, "ard_num_dims", None)
        if ard is not None and base_kernel.active_dims is None and ard != num_dims:
            raise ValueError(f"base_kernel.ard_num_dims={ard} but the features have {num_dims} columns")
        self.base_kernel = base_kernel
        self._state: SharedState = SharedState(feature_map)
        self._cache = FeatureCache()

    # -- hooks for subclasses -----------------------------------------------------------------
    def _base_num_dims(self, num_features: int) -> int:
        """Columns the base kernel sees, for a feature map of ``num_features`` columns."""
        return num_features

    def _initial_lengthscale(self, feature_map: FeatureMap) -> Tensor | None:
        return _column_scales(feature_map)

    def _cache_stamp(self) -> tuple[tuple, tuple]:
        return (self._state.generation,), ()

    def _compute_features(self, x: Tensor) -> Tensor:
        return apply_feature_map(self._state.feature_map, x)

    # -- public API ---------------------------------------------------------------------------
    @property
    def batch_shape(self) -> torch.Size:
        """The base kernel's batch shape."""
        return self.base_kernel.batch_shape

    @batch_shape.setter
    def batch_shape(self, val: torch.Size) -> None:
        # GPyTorch's __getitem__ sets this; the batch shape is derived from the base kernel instead
        Kernel.batch_shape.fset(self, torch.Size(val))

    @property
    def feature_map(self) -> FeatureMap:
        """The feature map (shared with every copy of this kernel).

        Setting it (a FeatureMap, a FeatureTable or a plain function of the same number of
        features) clears the feature caches of this kernel and its copies.
        """
        return self._state.feature_map

    @feature_map.setter
    def feature_map(self, new_map: FeatureMapLike) -> None:
        old = self._state.feature_map.num_features
        if not hasattr(new_map, "num_features") and callable(new_map):
            new_map = as_feature_map(new_map, old)
        new_map = to_feature_map(new_map)
        if new_map.num_features != old:
            raise ValueError(f"new feature map has {new_map.num_features} features, the kernel was built for {old}")
        self._state.set_feature_map(new_map)

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "feature_map":  # also when the map is an nn.Module: never register it
            type(self).feature_map.fset(self, value)
            return
        super().__setattr__(name, value)

    @property
    def num_features(self) -> int:
        """Number of feature columns the base kernel sees."""
        return self._base_num_dims(self._state.feature_map.num_features)

    def clear_cache(self) -> None:
        """Forget cached features (of this kernel and of every copy sharing its state)."""
        self._cache.clear()
        self._state.bump()

    def features(self, x: Tensor, cache: bool = True) -> Tensor:
        """Features the base kernel sees: ``batch_shape x n x d -> batch_shape x n x m``.

        Cached by input tensor unless ``cache=False`` (blocks of candidates seen once).
        """
        if not torch.is_tensor(x) or x.dim() < 2:
            raise ValueError(
                f"expected x of shape batch_shape x n x d (a tensor with at least 2 dimensions), got "
                f"{tuple(x.shape) if torch.is_tensor(x) else type(x).__name__}"
            )
        if not cache:
            return self._compute_features(x)
        stamp, refs = self._cache_stamp()
        return self._cache.get(x, self._compute_features, stamp, refs)

    def forward(
        self, x1: Tensor, x2: Tensor, diag: bool = False, last_dim_is_batch: bool = False, **params: Any
    ) -> Tensor:
        r"""The base kernel on the features: :math:`k_{base}(\phi(x_1), \phi(x_2))`.

        Args:
            x1: ``batch_shape x n x d`` (after ``active_dims``).
            x2: ``batch_shape x n' x d``; batch shapes broadcast.
            diag: only the diagonal (``x1`` and ``x2`` of the same ``n``).

        Returns:
            ``batch_shape x n x n'`` (``batch_shape x n`` with ``diag=True``), a tensor.

        Example:
            >>> import torch
            >>> from dogbo import DoGKernel
            >>> kernel = DoGKernel(lambda X: X.square(), input_dim=2)
            >>> x1, x2 = torch.rand(3, 5, 2), torch.rand(3, 4, 2)
            >>> kernel.forward(x1, x2).shape  # Output: (3 x 5 x 4)
            torch.Size([3, 5, 4])
            >>> kernel.forward(x1, x1, diag=True).shape  # Output: (3 x 5)
            torch.Size([3, 5])
        """
        if last_dim_is_batch:
            raise NotImplementedError(f"{type(self).__name__} does not support last_dim_is_batch")
        for name, x in (("x1", x1), ("x2", x2)):
            if not torch.is_tensor(x) or x.dim() < 2:
                raise ValueError(
                    f"{name} must be batch_shape x n x d, got "
                    f"{tuple(x.shape) if torch.is_tensor(x) else type(x).__name__}"
                )
        if x1.shape[-1] != x2.shape[-1]:
            raise ValueError(
                f"x1 and x2 must have the same number of columns d (batch_shape x n x d); "
                f"got {tuple(x1.shape)} and {tuple(x2.shape)}"
            )
        f1 = self.features(x1)
        f2 = f1 if x2 is x1 else self.features(x2)
        ad = self.base_kernel.active_dims
        if ad is not None:
            f1, f2 = f1.index_select(-1, ad), f2.index_select(-1, ad)
        return self.base_kernel.forward(f1, f2, diag=diag, **params)

    # -- GPyTorch copies ----------------------------------------------------------------------
    @contextlib.contextmanager
    def _without_active_dims(self) -> Iterator[Tensor | None]:
        # Kernel.__getitem__/expand_batch index/expand *every* buffer of this module with the
        # batch index, including ``active_dims`` (a column list, not batched): hide it meanwhile.
        ad = self.active_dims
        self.active_dims = None
        try:
            yield ad
        finally:
            self.active_dims = ad

    def __getitem__(self, index: Any) -> DoGKernel:
        with self._without_active_dims() as ad:
            new = super().__getitem__(index)
        if new is not self:
            new.active_dims = None if ad is None else ad.clone()
        return new

    def expand_batch(self, *sizes: Any) -> DoGKernel:
        with self._without_active_dims() as ad:
            new = super().expand_batch(*sizes)
        if new is not self:
            new.active_dims = None if ad is None else ad.clone()
        return new

    def extra_repr(self) -> str:
        return f"feature_map={self._state.feature_map!r}"


# --------------------------------------------------------------------------------------------
# AdjustedDoGKernel
# --------------------------------------------------------------------------------------------


class AdjustedDoGKernel(DoGKernel):
    r"""DoG kernel on mismatch-adjusted features.

    .. math::
        \phi_{adj}(x) = [\phi_{sim}(x), \bar g(x)] \quad\text{("concat", 2m columns)}, \qquad
        \phi_{adj}(x) = \phi_{sim}(x) - s\,\bar g(x) \quad\text{("difference", m columns)},

    and :math:`k(x, x') = k_{base}(\phi_{adj}(x), \phi_{adj}(x'))`.  :math:`\bar g` is the
    posterior mean of the mismatch GP :math:`g` (:class:`~dogbo.gp.mismatch.MismatchGP`) fitted to
    hardware observations :math:`d_i = (\phi_{sim}(x_i) - c\,\phi_{hw}(x_i)) / s` with
    ``c = episode_ratio`` (a 30 s hardware DoG rescaled to 5 s) and ``s = scale``;
    :math:`\bar g \equiv 0` before any observation.  In the "difference" variant
    :math:`\phi_{sim} - s\bar g` estimates :math:`c\,\phi_{hw}` (the SPEC's 1-D variant written as
    :math:`\phi_{sim} - \bar g` has :math:`\bar g` in units of the unscaled mismatch).

    The mismatch GP is a BoTorch ``SingleTaskGP`` (constant mean, BoTorch's default RBF-ARD
    covariance with its dimension-scaled lengthscale prior, Gaussian noise inferred -- or fixed
    to ``mismatch_noise`` -- and ``Standardize`` on d), fitted by marginal likelihood
    (:func:`dogbo.gp.fit.fit`, i.e. ``fit_gpytorch_mll``) on ``x`` as given: inputs must already be
    normalised to the unit cube (checked).  It is refit from scratch on all observations at every
    :meth:`update_mismatch` from 2 points on; with one point :math:`\bar g` is that point's d (a
    constant).  It is held in the shared state, not as a submodule: the outer
    ``fit_gpytorch_mll`` never trains it and :math:`\bar g` is computed under ``torch.no_grad()``.

    Batched runs: with ``batch_shape = (b,)`` the kernel belongs to a batched outer model (b BO
    runs in lockstep); each run has its own observations and its own mismatch GP (one batched
    ``SingleTaskGP`` with ``train_X: b x k x d``), and :math:`\bar g` is per batch member.

    Args:
        feature_map: :math:`\phi_{sim}`, ``batch_shape x n x d -> batch_shape x n x m``, as for
            :class:`DoGKernel`.  With a :class:`~dogbo.gp.features.FeatureTable`, :math:`\bar g`
            is precomputed on the whole grid after each update (``b x N x m`` float64) and looked
            up by row index.
        base_kernel: kernel on :math:`\phi_{adj}`; default RBF-ARD with ``2m`` ("concat") or
            ``m`` ("difference") lengthscales and ``batch_shape`` (which it must match).
        episode_ratio: ``c``; default ``5/30``.
        scale: ``s``; default 10 (the reference's hand-set value).
        learn_scale: if True, ``s`` is set at every update to the sample std (unbiased) of the
            raw differences :math:`\phi_{sim}(x_i) - c\,\phi_{hw}(x_i)` of that batch member,
            pooled over its ``k`` observations and ``m`` columns (``scale`` is used while
            ``k < 2`` or if that std is 0).  It is a data-driven plug-in, not a hyperparameter
            trained by any marginal likelihood.
        variant: ``"concat"`` or ``"difference"``.
        batch_shape: ``torch.Size([])`` (also None, the default) or ``torch.Size([b])`` (one
            mismatch GP per member; more batch dimensions raise ``NotImplementedError``).
        mismatch_noise: ``None`` (noise of g inferred by the fit) or a fixed observation-noise
            variance of d (in units of d).
        mismatch_mean: ``"constant"`` (default, the reference protocol: g has a constant mean,
            fitted, on standardised d; far from the hardware trials ḡ tends to the mean mismatch
            seen) or ``"zero"`` (g has prior mean 0 on d scaled by its root mean square; far from
            the trials ḡ tends to 0, "no mismatch expected where none was seen"; fitted from
            the first observation on).
        mismatch_space: ``"x"`` (default, the reference protocol: g on the normalised
            controller parameters) or ``"phi"`` (g on :math:`\phi_{sim}(x)`, scaled to [0, 1] per
            column by the feature table's range: the mismatch as a function of what simulation
            predicts, so controllers that look alike in simulation are expected to be wrong
            alike; for a 1-D φ a calibration curve from simulated to hardware DoG).
        num_features, input_dim, active_dims: as for :class:`DoGKernel`.

    Inputs ``batch_shape x n x d``; output ``batch_shape x n x n'``.

    Example:
        >>> import torch
        >>> from gpytorch.kernels import ScaleKernel
        >>> from dogbo import AdjustedDoGKernel, FeatureTable
        >>> grid = torch.rand(200, 2, dtype=torch.float64)
        >>> table = FeatureTable(grid, 10 * grid[:, :1])  # phi_sim on the grid
        >>> kernel = AdjustedDoGKernel(table, batch_shape=torch.Size([3]))  # 3 BO runs
        >>> X = grid[:12].reshape(3, 4, 2)  # 4 hardware trials per run
        >>> kernel.update_mismatch(X, 6 * table(X) + 1.0)  # their (30 s) hardware features
        >>> kernel.mismatch_mean(grid[:5]).shape  # ḡ per run: (3 x 5 x 1)
        torch.Size([3, 5, 1])
        >>> ScaleKernel(kernel, batch_shape=torch.Size([3]))(grid[:5]).shape  # Output: (3 x 5 x 5)
        torch.Size([3, 5, 5])
    """

    def __init__(
        self,
        feature_map: FeatureMapLike,
        base_kernel: Kernel | None = None,
        episode_ratio: float = 5.0 / 30.0,
        scale: float = 10.0,
        learn_scale: bool = False,
        variant: str = "concat",
        batch_shape: torch.Size | None = None,
        mismatch_noise: float | None = None,
        mismatch_mean: str = "constant",
        mismatch_space: str = "x",
        *,
        num_features: int | None = None,
        input_dim: int | None = None,
        active_dims: Sequence[int] | None = None,
        last_dim_is_batch: bool = False,
    ):
        if variant not in _VARIANTS:
            raise ValueError(f"variant must be one of {_VARIANTS}, got {variant!r}")
        batch_shape = torch.Size() if batch_shape is None else torch.Size(batch_shape)
        feature_map = to_feature_map(feature_map, num_features, _probe_width(input_dim, active_dims))
        # validates the mismatch options before anything is built
        mismatch = MismatchGP(
            feature_map,
            batch_shape=batch_shape,
            episode_ratio=episode_ratio,
            scale=scale,
            learn_scale=learn_scale,
            noise=mismatch_noise,
            prior_mean=mismatch_mean,
            space=mismatch_space,
        )
        if base_kernel is not None and base_kernel.batch_shape != batch_shape:
            raise ValueError(
                f"base_kernel.batch_shape {tuple(base_kernel.batch_shape)} differs from batch_shape "
                f"{tuple(batch_shape)}"
            )
        # read by the hooks DoGKernel.__init__ calls (plain attributes, set before Module.__init__)
        self._variant, self._scale0 = variant, float(scale)
        super().__init__(
            feature_map,
            base_kernel=base_kernel,
            batch_shape=batch_shape,
            active_dims=active_dims,
            last_dim_is_batch=last_dim_is_batch,
        )
        self._state: MismatchGP = mismatch  # the shared state of this kernel and its copies
        # Maps each kernel batch position to its mismatch-GP member.  A buffer on purpose:
        # GPyTorch's __getitem__/expand_batch index/expand it together with the base kernel's
        # hyperparameters, so kernel[i] looks up ḡ of run i.
        self.register_buffer("_batch_ids", torch.arange(mismatch.B).reshape(*batch_shape, 1, 1))

    # -- hooks ---------------------------------------------------------------------------------
    def _base_num_dims(self, num_features: int) -> int:
        return 2 * num_features if self._variant == "concat" else num_features

    def _initial_lengthscale(self, feature_map: FeatureMap) -> Tensor | None:
        sc = _column_scales(feature_map)
        if sc is None or self._variant == "difference":
            return sc
        # ḡ is in units of d = Δφ / s: a ḡ column starts at its φ column's lengthscale in those
        # units, so one lengthscale means the same change of DoG in both columns
        return torch.cat([sc, sc / self._scale0])

    def _cache_stamp(self) -> tuple[tuple, tuple]:
        ids = self._batch_ids
        return (self._state.generation, id(ids), tensor_version(ids)), (ids,)

    def _compute_features(self, x: Tensor) -> Tensor:
        st = self._state
        fm = st.feature_map
        ids = self._batch_ids
        if isinstance(fm, FeatureTable):
            idx = fm.index(x)
            phi = fm.lookup_values(idx, dtype=x.dtype, device=x.device)
        else:
            idx = None
            phi = apply_feature_map(fm, x)
        gbar = st.gbar(x, ids, idx=idx).to(dtype=x.dtype)
        phi = phi.expand(*gbar.shape[:-2], *phi.shape[-2:])
        if self._variant == "concat":
            return torch.cat([phi, gbar], dim=-1)
        s = st.scale_at(ids).to(dtype=x.dtype, device=x.device)  # kbs x 1 x 1
        return phi - s * gbar

    # -- public API ----------------------------------------------------------------------------
    @property
    def batch_shape(self) -> torch.Size:
        """The batch shape of the kernel (its member map broadcast with the base kernel's)."""
        return torch.broadcast_shapes(self._batch_ids.shape[:-2], self.base_kernel.batch_shape)

    @batch_shape.setter
    def batch_shape(self, val: torch.Size) -> None:
        Kernel.batch_shape.fset(self, torch.Size(val))

    @property
    def mismatch(self) -> MismatchGP:
        """The mismatch GP with its observations (shared with every copy of this kernel)."""
        return self._state

    @property
    def variant(self) -> str:
        return self._variant

    @property
    def episode_ratio(self) -> float:
        return self._state.episode_ratio

    @property
    def learn_scale(self) -> bool:
        return self._state.learn_scale

    @property
    def mismatch_space(self) -> str:
        """What the mismatch GP is a function of: ``"x"`` or ``"phi"``."""
        return self._state.space

    @property
    def mismatch_prior_mean(self) -> str:
        """The mismatch GP's prior mean, the ``mismatch_mean`` argument: ``"constant"`` or ``"zero"``."""
        return self._state.prior_mean

    @property
    def mismatch_batch_shape(self) -> torch.Size:
        """Batch shape of the mismatch data and GP (the kernel's, before any slicing)."""
        return self._state.batch_shape

    @property
    def num_observations(self) -> int:
        """Hardware observations per batch member so far."""
        return self._state.num_observations

    @property
    def mismatch_model(self) -> SingleTaskGP | None:
        """The fitted mismatch GP g: ``None`` before any observation, and with one observation
        under ``mismatch_mean="constant"`` (ḡ is then that observation's d)."""
        return self._state.model

    @property
    def mismatch_targets(self) -> Tensor | None:
        """d = (φ_sim(X) − c φ_hw) / s, ``batch_shape x k x m`` float64 (``None`` before data)."""
        return self._state.targets

    @property
    def mismatch_scale(self) -> Tensor:
        """s in use, ``batch_shape x 1 x 1`` float64."""
        st = self._state
        return st.scale_B.reshape(st.batch_shape + torch.Size([1, 1]))

    @property
    def mismatch_inputs(self) -> Tensor | None:
        """Hardware inputs seen so far, ``batch_shape x k x d``."""
        return self._state.X

    def update_mismatch(self, X: Tensor, phi_hw: Tensor) -> None:
        r"""Add hardware observations and refit the mismatch GP.

        Args:
            X: ``batch_shape x k x d`` inputs of the hardware trials (unit cube; grid rows if the
                feature map is a FeatureTable).
            phi_hw: ``batch_shape x k x m`` hardware features (unscaled, e.g. 30 s DoG).

        Observations accumulate across calls (same ``batch_shape``; every member gets ``k`` new
        points).  Afterwards the feature caches of this kernel and all its copies are stale and
        dropped.  An outer GP in eval mode keeps its own prediction caches built with the old
        features: refit/rebuild it, or call ``model.train()`` before predicting again.
        """
        self._state.add(X, phi_hw)

    def mismatch_mean(self, X: Tensor) -> Tensor:
        r""":math:`\bar g(X)` for this kernel's batch positions: ``batch_shape x n x d ->
        broadcast(batch_shape, kernel batch_shape) x n x m`` (units of d)."""
        st = self._state
        idx = st.feature_map.index(X) if isinstance(st.feature_map, FeatureTable) else None
        out = st.gbar(X, self._batch_ids, idx=idx)
        return out.to(dtype=X.dtype) if X.is_floating_point() else out

    def extra_repr(self) -> str:
        st = self._state
        return (
            f"feature_map={st.feature_map!r}, variant={self._variant!r}, "
            f"episode_ratio={st.episode_ratio:.4g}, scale={st.scale0:g}, learn_scale={st.learn_scale}, "
            f"mismatch_mean={st.prior_mean!r}, mismatch_space={st.space!r}, "
            f"mismatch_batch_shape={tuple(st.batch_shape)}, num_observations={st.num_observations}"
        )
