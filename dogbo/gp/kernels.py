r"""GPyTorch kernels on simulation-informed features (Determinants of Gait).

* :class:`DoGKernel` -- :math:`k(x, x') = k_{base}(\phi(x), \phi(x'))`, a base kernel (default
  RBF-ARD, one lengthscale per feature column) applied to features of the inputs.
* :class:`AdjustedDoGKernel` -- the same on mismatch-adjusted features
  :math:`\phi_{adj}(x) = [\phi_{sim}(x), \bar g(x)]` ("concat") or
  :math:`\phi_{sim}(x) - s\,\bar g(x)` ("difference"), where :math:`\bar g` is the posterior
  mean of a GP fitted to the sim-vs-hardware feature mismatch seen so far.

Shapes follow BoTorch: inputs ``batch_shape x n x d``, features ``batch_shape x n x m``.
Design notes (see also ``docs/kernels.md``):

* The feature map (possibly a 200k-row :class:`~dogbo.gp.features.FeatureTable`) and the mismatch
  GP live in a *shared state* object whose ``__deepcopy__`` returns itself.  GPyTorch deep-copies
  kernels in ``Kernel.__getitem__`` / ``expand_batch`` (and BoTorch deep-copies models, e.g. for
  fantasies); those copies share the state instead of copying or slicing the table.  The state is
  not a registered buffer or submodule, so ``fit_gpytorch_mll`` on the outer model never trains
  the mismatch GP, ``.to()`` / ``.double()`` never touch the table, and ``state_dict`` stays small.
* Changing the state (``kernel.feature_map = ...``, ``update_mismatch``) mutates the shared
  state, so the kernel and all its copies see the change.
* Features are cached per kernel object in a small LRU keyed on the input tensor object, its
  ``_version`` and shape; a query whose leading rows equal a cached input (ExactGP evaluates the
  kernel on ``cat([train, test])`` in eval mode) reuses the cached rows.  The cache is dropped
  whenever the shared state changes (a generation counter) and is never copied.

This module imports only torch, gpytorch, botorch and numpy (plus :mod:`dogbo.gp.features`).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from typing import Any, Callable, List, Optional, Tuple

import gpytorch
import torch
from botorch.exceptions.warnings import InputDataWarning
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from gpytorch.constraints import GreaterThan
from gpytorch.kernels import Kernel, RBFKernel
from gpytorch.means import ZeroMean
from gpytorch.utils.warnings import GPInputWarning
from torch import Tensor

from dogbo.gp import fit as gpfit
from dogbo.gp.crosscov import SharedRBF
from dogbo.gp.features import FeatureMap, FeatureTable

__all__ = ["DoGKernel", "AdjustedDoGKernel"]

#: Rows of candidates per chunk when computing mismatch posterior means (upper bound).
MEAN_CHUNK_ROWS = 10_000
#: Element budget of one ``P x m x rows x k`` cross-covariance block in the chunked means.
_MEAN_CHUNK_ELEMENTS = 1 << 23
#: A table lookup of at least this many rows per member computes ḡ on the whole grid (once per
#: refit); smaller ones (training rows) are computed directly.
GRID_LAZY_ROWS = 512
#: Grid rows per block of :meth:`_MismatchState.grid_mean`: small blocks stay in cache (measured
#: 0.9 s at 2,000 rows against 2.0 s at 8,000 for 50 runs x 200,000 rows x 20 points x 50-D)
GRID_CHUNK_ROWS = 2_000
#: Entries of the per-kernel feature cache.
CACHE_SIZE = 4
#: Smallest lengthscale of the default base kernel on a FeatureTable, as a fraction of its column's
#: spread (std): far below any spacing that matters, far above where distances lose precision
MIN_LENGTHSCALE = 1e-4
_VARIANTS = ("concat", "difference")
_MISMATCH_MEANS = ("constant", "zero")
_MISMATCH_SPACES = ("x", "phi")


# --------------------------------------------------------------------------------------------
# Shared state and per-kernel cache
# --------------------------------------------------------------------------------------------


class _SharedState:
    """State shared by reference between a kernel and its deep copies.

    ``copy.deepcopy`` returns the object itself, so ``Kernel.__getitem__`` / ``expand_batch``
    and BoTorch's model copies never duplicate or slice what it holds.  ``generation`` counts
    changes; per-kernel feature caches compare it to know when they are stale.
    """

    def __init__(self, feature_map: FeatureMap):
        self.feature_map = feature_map
        self.generation = 0

    def __deepcopy__(self, memo: dict) -> "_SharedState":
        return self

    def __copy__(self) -> "_SharedState":
        return self

    def bump(self) -> None:
        self.generation += 1


class _FeatureCache:
    """Small LRU of ``input tensor -> features``; deep copies start empty."""

    def __init__(self, size: int = CACHE_SIZE):
        self.size = size
        self._entries: List[Tuple[Tensor, int, Tensor]] = []  # (x, x._version, phi), newest last
        self._stamp: Optional[tuple] = None
        self._stamp_refs: tuple = ()
        self.hits = 0
        self.prefix_hits = 0
        self.misses = 0

    def __deepcopy__(self, memo: dict) -> "_FeatureCache":
        return _FeatureCache(self.size)

    def __getstate__(self) -> dict:  # never pickle cached tensors
        return {"size": self.size}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state.get("size", CACHE_SIZE))

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        self._entries.clear()

    def _check_stamp(self, stamp: tuple, refs: tuple) -> None:
        if stamp != self._stamp:
            self._entries.clear()
            self._stamp = stamp
            self._stamp_refs = refs  # keep the stamped objects alive so their ids stay unique

    def get(self, x: Tensor, compute: Callable[[Tensor], Tensor], stamp: tuple, refs: tuple = ()) -> Tensor:
        self._check_stamp(stamp, refs)
        if x.requires_grad or x.is_inference() or self.size <= 0:
            return compute(x)
        ver = x._version
        n = x.shape[-2]
        # 1. the same tensor object, unchanged
        for i in range(len(self._entries) - 1, -1, -1):
            ex, ever, ephi = self._entries[i]
            if ex is x and ever == ver:
                self._entries.append(self._entries.pop(i))
                self.hits += 1
                return ephi
        # 2. a cached input equal to the leading rows of x (ExactGP: cat([train, test]))
        best, best_c = None, 0
        for i, (ex, ever, _) in enumerate(self._entries):
            c = ex.shape[-2]
            if (
                c <= best_c
                or c > n
                or ex._version != ever
                or ex.dtype != x.dtype
                or ex.device != x.device
                or ex.shape[-1] != x.shape[-1]
            ):
                continue
            try:
                if torch.broadcast_shapes(ex.shape[:-2], x.shape[:-2]) != x.shape[:-2]:
                    continue
            except RuntimeError:
                continue
            if torch.equal(x[..., :c, :], ex.expand(*x.shape[:-2], c, ex.shape[-1])):
                best, best_c = i, c
        if best is not None:
            entry = self._entries.pop(best)
            self._entries.append(entry)
            ephi = entry[2]
            if best_c == n:
                batch = torch.broadcast_shapes(ephi.shape[:-2], x.shape[:-2])
                phi = ephi.expand(*batch, *ephi.shape[-2:])
            else:
                rest = _compute_dedup(x[..., best_c:, :], compute)
                head = ephi.expand(*rest.shape[:-2], *ephi.shape[-2:])
                phi = torch.cat([head, rest], dim=-2)
            self.prefix_hits += 1
        else:
            phi = _compute_dedup(x, compute)
            self.misses += 1
        if not phi.requires_grad:
            self._entries.append((x, ver, phi))
            while len(self._entries) > self.size:
                self._entries.pop(0)
        return phi


def _compute_dedup(x: Tensor, compute: Callable[[Tensor], Tensor]) -> Tensor:
    """``compute(x)``, computed once along batch dims over which ``x`` is constant.

    In eval mode GPyTorch expands the train inputs to the test batch shape
    (``t x n x d``, t copies of the same rows) before concatenating them with the test points;
    features are row-wise, so one copy suffices.  Equality is checked exactly.
    """
    xs = x
    for dim in range(x.dim() - 2):
        if xs.shape[dim] > 1 and torch.equal(xs, xs.narrow(dim, 0, 1).expand_as(xs)):
            xs = xs.narrow(dim, 0, 1)
    if xs is x:
        return compute(x)
    phi = compute(xs)
    batch = torch.broadcast_shapes(phi.shape[:-2], x.shape[:-2])
    return phi.expand(*batch, *phi.shape[-2:])


def _check_feature_map(feature_map: Any) -> int:
    if not callable(feature_map):
        raise TypeError(f"feature_map must be callable, got {type(feature_map).__name__}")
    m = getattr(feature_map, "num_features", None)
    if isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise TypeError(
            "feature_map must have an integer attribute num_features >= 1 "
            "(wrap a plain function with dogbo.gp.features.as_feature_map)"
        )
    return m


def _apply_feature_map(feature_map: FeatureMap, x: Tensor) -> Tensor:
    phi = feature_map(x)
    m = feature_map.num_features
    expected = x.shape[:-1] + torch.Size([m])
    if not torch.is_tensor(phi) or phi.shape != expected:
        raise ValueError(
            f"feature map returned {tuple(phi.shape) if torch.is_tensor(phi) else type(phi).__name__} "
            f"for inputs of shape {tuple(x.shape)}; expected {tuple(expected)}"
        )
    return phi.to(dtype=x.dtype, device=x.device)


def _column_scales(feature_map: FeatureMap) -> Optional[Tensor]:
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


def _default_base_kernel(num_dims: int, batch_shape: torch.Size, init: Optional[Tensor]) -> RBFKernel:
    if init is None:
        base = RBFKernel(ard_num_dims=num_dims, batch_shape=batch_shape)
    else:
        # lengthscales stay above MIN_LENGTHSCALE of the column's spread: GPyTorch forms squared
        # distances as |a|² + |b|² − 2ab after centring, which for features far larger than the
        # lengthscale loses every digit (measured: a DoG lengthscale fitted to 2e-6 made fallers
        # with DoG 0 look identical whatever their ḡ, and the covariance indefinite)
        bound = (MIN_LENGTHSCALE * init).to(torch.get_default_dtype())
        base = RBFKernel(ard_num_dims=num_dims, batch_shape=batch_shape,
                         lengthscale_constraint=GreaterThan(bound.reshape(1, num_dims)))
        base.lengthscale = init.to(base.raw_lengthscale).expand(*batch_shape, 1, num_dims)
    return base


# --------------------------------------------------------------------------------------------
# DoGKernel
# --------------------------------------------------------------------------------------------


class DoGKernel(Kernel):
    r"""Kernel on features of the inputs: :math:`k(x, x') = k_{base}(\phi(x), \phi(x'))`.

    Args:
        feature_map: a :class:`~dogbo.gp.features.FeatureMap` ``... x n x d -> ... x n x m`` (a
            :class:`~dogbo.gp.features.FeatureTable` or a function wrapped by
            :func:`~dogbo.gp.features.as_feature_map`).  It is held by reference in a shared state
            (never copied, never a buffer) and is not trained.
        base_kernel: kernel on the ``m`` feature columns.  Default
            ``RBFKernel(ard_num_dims=m, batch_shape=batch_shape)``; for a FeatureTable its
            lengthscales start at the per-column std of the table's values (RBF on raw DoG
            values would otherwise start with ``exp(-900)``-small correlations and vanishing
            gradients) and are kept above :data:`MIN_LENGTHSCALE` of it (a ``GreaterThan``
            constraint: below it GPyTorch's distances lose their precision).  Active dims of the base kernel select feature columns.
        batch_shape: batch shape of the default base kernel (e.g. ``(nruns,)``); with an explicit
            ``base_kernel`` it must equal ``base_kernel.batch_shape`` if given.
        active_dims: input columns of ``x`` passed to ``feature_map`` (applied by the Kernel base
            class before the features are computed).

    Inputs ``x1: batch_shape x n x d``, ``x2: batch_shape x n' x d``; output
    ``batch_shape x n x n'`` (``batch_shape x n`` with ``diag=True``).  ``last_dim_is_batch`` is
    not supported.  The kernel's ``batch_shape`` is the base kernel's.
    """

    has_lengthscale = False

    def __init__(self, feature_map: FeatureMap, base_kernel: Optional[Kernel] = None, **kwargs: Any):
        if kwargs.pop("last_dim_is_batch", False):
            raise NotImplementedError("DoGKernel does not support last_dim_is_batch")
        batch_shape = kwargs.pop("batch_shape", None)
        num_features = _check_feature_map(feature_map)
        super().__init__(**kwargs)
        num_dims = self._base_num_dims(num_features)
        if base_kernel is None:
            bs = torch.Size([]) if batch_shape is None else torch.Size(batch_shape)
            base_kernel = _default_base_kernel(num_dims, bs, self._initial_lengthscale(feature_map))
        elif batch_shape is not None and torch.Size(batch_shape) != base_kernel.batch_shape:
            raise ValueError(
                f"batch_shape {tuple(batch_shape)} differs from base_kernel.batch_shape "
                f"{tuple(base_kernel.batch_shape)}"
            )
        if not isinstance(base_kernel, Kernel):
            raise TypeError(f"base_kernel must be a gpytorch Kernel, got {type(base_kernel).__name__}")
        ard = getattr(base_kernel, "ard_num_dims", None)
        if ard is not None and base_kernel.active_dims is None and ard != num_dims:
            raise ValueError(f"base_kernel.ard_num_dims={ard} but the features have {num_dims} columns")
        self.base_kernel = base_kernel
        self._state = self._make_state(feature_map, **getattr(self, "_state_kwargs", {}))
        self._cache = _FeatureCache()

    # -- hooks for subclasses -----------------------------------------------------------------
    def _base_num_dims(self, num_features: int) -> int:
        return num_features

    def _initial_lengthscale(self, feature_map: FeatureMap) -> Optional[Tensor]:
        return _column_scales(feature_map)

    def _make_state(self, feature_map: FeatureMap, **kwargs: Any) -> _SharedState:
        return _SharedState(feature_map)

    def _cache_stamp(self) -> Tuple[tuple, tuple]:
        return (self._state.generation,), ()

    def _compute_features(self, x: Tensor) -> Tensor:
        return _apply_feature_map(self._state.feature_map, x)

    # -- public API ---------------------------------------------------------------------------
    @property
    def batch_shape(self) -> torch.Size:
        return self.base_kernel.batch_shape

    @batch_shape.setter
    def batch_shape(self, val: torch.Size) -> None:
        # GPyTorch's __getitem__/expand_batch set this; the batch shape is derived instead.
        self._batch_shape = torch.Size(val)

    @property
    def feature_map(self) -> FeatureMap:
        """The feature map (shared with every copy of this kernel)."""
        return self._state.feature_map

    @feature_map.setter
    def feature_map(self, new_map: FeatureMap) -> None:
        m = _check_feature_map(new_map)
        old = self._state.feature_map.num_features
        if m != old:
            raise ValueError(f"new feature map has {m} features, the kernel was built for {old}")
        self._check_new_feature_map(new_map)
        self._state.feature_map = new_map
        self._on_feature_map_changed()
        self._state.bump()

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "feature_map":  # also when the map is an nn.Module: never register it
            type(self).feature_map.fset(self, value)
            return
        super().__setattr__(name, value)

    def _check_new_feature_map(self, new_map: FeatureMap) -> None:
        pass

    def _on_feature_map_changed(self) -> None:
        pass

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
        if x.dim() < 2:
            raise ValueError(f"expected x of shape batch_shape x n x d, got {tuple(x.shape)}")
        if not cache:
            return self._compute_features(x)
        stamp, refs = self._cache_stamp()
        return self._cache.get(x, self._compute_features, stamp, refs)

    def forward(
        self, x1: Tensor, x2: Tensor, diag: bool = False, last_dim_is_batch: bool = False, **params: Any
    ) -> Tensor:
        if last_dim_is_batch:
            raise NotImplementedError(f"{type(self).__name__} does not support last_dim_is_batch")
        f1 = self.features(x1)
        f2 = f1 if x2 is x1 else self.features(x2)
        ad = self.base_kernel.active_dims
        if ad is not None:
            f1, f2 = f1.index_select(-1, ad), f2.index_select(-1, ad)
        return self.base_kernel.forward(f1, f2, diag=diag, **params)

    # -- GPyTorch copies ----------------------------------------------------------------------
    @contextlib.contextmanager
    def _without_active_dims(self):
        # Kernel.__getitem__/expand_batch index/expand *every* buffer of this module with the
        # batch index, including ``active_dims`` (a column list, not batched): hide it meanwhile.
        ad = self.active_dims
        self.active_dims = None
        try:
            yield ad
        finally:
            self.active_dims = ad

    def __getitem__(self, index: Any) -> "DoGKernel":
        with self._without_active_dims() as ad:
            new = super().__getitem__(index)
        if new is not self:
            new.active_dims = None if ad is None else ad.clone()
        return new

    def expand_batch(self, *sizes: Any) -> "DoGKernel":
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


class _MismatchState(_SharedState):
    r"""Hardware observations, the mismatch GP :math:`g` and its posterior mean :math:`\bar g`.

    ``batch_shape`` is ``()`` or ``(b,)``; ``B = prod(batch_shape)`` members.  Internal tensors
    are float64 and carry an explicit leading ``B`` dimension where noted.
    """

    def __init__(
        self,
        feature_map: FeatureMap,
        batch_shape: torch.Size,
        episode_ratio: float,
        scale: float,
        learn_scale: bool,
        mismatch_noise: Optional[float],
        mismatch_mean: str = "constant",
        mismatch_space: str = "x",
    ):
        super().__init__(feature_map)
        self.batch_shape = torch.Size(batch_shape)
        self.B = int(math.prod(self.batch_shape)) if len(self.batch_shape) else 1
        self.episode_ratio = float(episode_ratio)
        self.scale0 = float(scale)
        self.learn_scale = bool(learn_scale)
        self.mismatch_noise = None if mismatch_noise is None else float(mismatch_noise)
        self.mismatch_mean = mismatch_mean
        self.mismatch_space = mismatch_space
        self.X: Optional[Tensor] = None  # *bs x k x d (as given)
        self.phi_hw: Optional[Tensor] = None  # *bs x k x m (float64)
        self._reset_fit()

    # -- bookkeeping ---------------------------------------------------------------------------
    @property
    def m(self) -> int:
        return self.feature_map.num_features

    @property
    def num_observations(self) -> int:
        return 0 if self.X is None else int(self.X.shape[-2])

    def _reset_fit(self) -> None:
        self.model: Optional[SingleTaskGP] = None
        self.targets: Optional[Tensor] = None  # d, *bs x k x m
        self.scale_B = torch.full((self.B, 1, 1), self.scale0, dtype=torch.float64)  # s per member
        self.const_B: Optional[Tensor] = None  # B x 1 x m, used with exactly one observation
        self._gbar_grid: Optional[Tensor] = None  # B x N x m, for a FeatureTable (see gbar_grid)
        self._grid_pending = False
        self._pred: Optional[dict] = None
        self._rms: Optional[Tensor] = None  # *bs x 1 x m, the scale of d (mismatch_mean "zero")
        self._phi_range: Optional[Tuple[Tensor, Tensor]] = None  # lo, span of φ (space "phi")

    @property
    def gbar_grid(self) -> Optional[Tensor]:
        """ḡ on every row of a FeatureTable map, ``B x N x m`` (None for other maps or < 2 points).

        Computed on first use after a refit, not in the refit: the first large request is the
        acquisition's sweep over the grid, which runs where many threads pay off.
        """
        if self._grid_pending:
            grid = self.feature_map.grid.to(device=self.targets.device)
            rows = grid if self.mismatch_space == "x" else self.gp_inputs(grid, self.feature_map.values)
            fast = self.grid_mean(rows)
            if fast is None:
                fast = self.mean_rows(grid.expand(self.B, *grid.shape), None)
            self._gbar_grid = fast.cpu().contiguous()
            self._grid_pending = False
        return self._gbar_grid

    def add(self, X: Tensor, phi_hw: Tensor) -> None:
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
        _apply_feature_map(self.feature_map, X)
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
            phi_sim = _apply_feature_map(self.feature_map, X).to(torch.float64)
            raw = phi_sim - self.episode_ratio * self.phi_hw.to(phi_sim)  # *bs x k x m
            s = torch.full((B, 1, 1), self.scale0, dtype=torch.float64, device=raw.device)
            if self.learn_scale and k >= 2:
                std = raw.reshape(B, -1).std(dim=-1).reshape(B, 1, 1)
                ok = torch.isfinite(std) & (std > 0)
                s = torch.where(ok, std, s)
            self.scale_B = s
            d = raw / s.reshape(bs + torch.Size([1, 1]))
            self.targets = d
        if k == 1 and self.mismatch_mean == "constant":  # a constant mean of one point: that point
            self.const_B = d.reshape(B, 1, m).clone()
            return
        if self.mismatch_space == "phi":
            fm = self.feature_map
            v = fm.values.to(torch.float64) if isinstance(fm, FeatureTable) else phi_sim.reshape(-1, m)
            lo, hi = v.min(dim=0).values, v.max(dim=0).values
            span = torch.where(hi > lo, hi - lo, torch.ones_like(hi))
            self._phi_range = (lo.to(phi_sim.device), span.to(phi_sim.device))
        self.model = self._fit_gp(self.gp_inputs(X.to(torch.float64), phi_sim), d)
        self._pred = self._prediction_pieces(self.model)
        self._grid_pending = isinstance(self.feature_map, FeatureTable)  # see gbar_grid

    def gp_inputs(self, x: Tensor, phi: Optional[Tensor] = None) -> Tensor:
        r"""The mismatch GP's inputs for rows ``x`` (``... x d``): ``x`` itself, or for
        ``mismatch_space="phi"`` :math:`\phi_{sim}(x)` scaled to [0, 1] per column by the range of
        the feature table (other maps: of the observations), ``... x m``. ``phi``: φ_sim(x) if known."""
        if self.mismatch_space == "x":
            return x
        if phi is None:
            phi = _apply_feature_map(self.feature_map, x)
        lo, span = self._phi_range
        return (phi.to(device=lo.device, dtype=torch.float64) - lo) / span

    def grid_mean(self, grid: Tensor) -> Optional[Tensor]:
        r"""Posterior mean of :math:`g` on GP input rows ``N x d'`` shared by all members (see
        :meth:`gp_inputs`), ``B x N x m`` (units of d), through :class:`~dogbo.gp.crosscov.SharedRBF`;
        None unless g's kernel is RBF."""
        pr = self._pred
        train = pr["train"]  # *bs (x m) x k x d
        k, dim = train.shape[-2:]
        flat = train.reshape(-1, k, dim)
        fast = SharedRBF.of(self.model.covar_module, flat)
        if fast is None:
            return None
        alpha = pr["alpha"].reshape(-1, k, 1)  # M x k x 1, M = B (x m)
        mu = pr["mu"].reshape(-1, 1)  # M x 1
        B, m, N = self.B, self.m, grid.shape[0]
        chunk = max(1, min(GRID_CHUNK_ROWS, _MEAN_CHUNK_ELEMENTS // max(1, flat.shape[0] * k)))
        out = torch.empty(flat.shape[0], N, dtype=torch.float64, device=grid.device)
        with torch.no_grad():
            for start in range(0, N, chunk):
                xc = grid[start:start + chunk].to(torch.float64)
                out[:, start:start + xc.shape[0]] = mu + (alpha.transpose(-1, -2) @ fast(xc)).squeeze(-2)
        mean = out.reshape(B, m, N).transpose(-1, -2) if m > 1 else out.reshape(B, N, 1)
        return pr["ymean"].reshape(B, 1, m) + pr["ystd"].reshape(B, 1, m) * mean

    def _fit_gp(self, train_X: Tensor, d: Tensor) -> SingleTaskGP:
        yvar = None if self.mismatch_noise is None else torch.full_like(d, self.mismatch_noise)
        with warnings.catch_warnings():
            # d may be (nearly) constant for a member; Standardize copes (std -> 1), the warning
            # about unstandardised outcomes is then noise.
            warnings.simplefilter("ignore", InputDataWarning)
            if self.mismatch_mean == "constant":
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
                    mean_module=ZeroMean(batch_shape=self.batch_shape + (torch.Size([self.m]) if self.m > 1 else torch.Size())),
                    outcome_transform=None,
                )
        if not gpfit.fit(model):  # keep the initial hyperparameters
            warnings.warn("mismatch GP fit failed, using initial hyperparameters", RuntimeWarning)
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
        if self.mismatch_mean == "constant":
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
    def mean_rows(self, xr: Tensor, ids: Optional[Tensor]) -> Tensor:
        r"""Posterior mean of :math:`g` (in units of d), ``P x R x d -> P x R x m`` (float64).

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
        k = train.shape[-2]
        chunk = max(1, min(MEAN_CHUNK_ROWS, _MEAN_CHUNK_ELEMENTS // max(1, P * m * k)))
        xr = self.gp_inputs(xr.to(dtype=torch.float64, device=train.device))
        out = []
        with torch.no_grad():
            for start in range(0, R, chunk):
                xc = xr[:, start : start + chunk, :]
                if m == 1:
                    K = covar.forward(xc, train)  # P x c x k
                    mean = mu.unsqueeze(-1) + (K @ alpha.unsqueeze(-1)).squeeze(-1)  # P x c
                    mean = mean.unsqueeze(-1)  # P x c x 1
                else:
                    K = covar.forward(xc.unsqueeze(-3), train)  # P x m x c x k
                    mean = mu.unsqueeze(-1) + (K @ alpha.unsqueeze(-1)).squeeze(-1)  # P x m x c
                    mean = mean.transpose(-1, -2)  # P x c x m
                out.append(ymean + ystd * mean)
        res = torch.cat(out, dim=-2) if out else xr.new_zeros(P, 0, m)
        return res.expand(P, R, m) if res.shape[0] != P else res

    def _is_identity(self, batch_ids: Tensor) -> bool:
        kbs = batch_ids.shape[:-2]
        if len(self.batch_shape) == 0:
            return True  # one member: broadcasting serves every position
        return kbs == self.batch_shape and torch.equal(
            batch_ids.reshape(-1).cpu(), torch.arange(self.B)
        )

    def gbar(self, x: Tensor, batch_ids: Tensor, idx: Optional[Tensor] = None) -> Tensor:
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
        if idx is not None and (self._gbar_grid is not None
                                or (self._grid_pending and idx.shape[-1] >= GRID_LAZY_ROWS)):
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
        mean = self.mean_rows(xr, None if self._is_identity(batch_ids) else ids)  # P x (L n) x m
        mean = mean.reshape(P, L, n, m).transpose(0, 1).reshape(*full, n, m)
        return mean.to(x.device)

    def scale_at(self, batch_ids: Tensor) -> Tensor:
        """s per kernel batch position, ``kbs x 1 x 1``."""
        return self.scale_B[batch_ids.reshape(-1).to(self.scale_B.device)].reshape(batch_ids.shape)


class AdjustedDoGKernel(DoGKernel):
    r"""DoG kernel on mismatch-adjusted features.

    .. math::
        \phi_{adj}(x) = [\phi_{sim}(x), \bar g(x)] \quad\text{("concat", 2m columns)}, \qquad
        \phi_{adj}(x) = \phi_{sim}(x) - s\,\bar g(x) \quad\text{("difference", m columns)},

    and :math:`k(x, x') = k_{base}(\phi_{adj}(x), \phi_{adj}(x'))`.  :math:`\bar g` is the
    posterior mean of the mismatch GP :math:`g` fitted to hardware observations
    :math:`d_i = (\phi_{sim}(x_i) - c\,\phi_{hw}(x_i)) / s` with ``c = episode_ratio`` (a 30 s
    hardware DoG rescaled to 5 s) and ``s = scale``; :math:`\bar g \equiv 0` before any
    observation.  In the "difference" variant :math:`\phi_{sim} - s\bar g` estimates
    :math:`c\,\phi_{hw}` (the SPEC's 1-D variant written as :math:`\phi_{sim} - \bar g` has
    :math:`\bar g` in units of the unscaled mismatch).

    The mismatch GP is a BoTorch ``SingleTaskGP`` (constant mean, BoTorch's default RBF-ARD
    covariance with its dimension-scaled lengthscale prior, Gaussian noise inferred -- or fixed
    to ``mismatch_noise`` -- and ``Standardize`` on d), fitted with ``fit_gpytorch_mll`` on
    ``x`` as given: inputs must already be normalised to the unit cube (checked).  It is refit
    from scratch on all observations at every :meth:`update_mismatch` from 2 points on; with one
    point :math:`\bar g` is that point's d (a constant).  It is held in the shared state, not as
    a submodule: the outer ``fit_gpytorch_mll`` never trains it and :math:`\bar g` is computed
    under ``torch.no_grad()``.

    Batched runs: with ``batch_shape = (b,)`` the kernel belongs to a batched outer model (b BO
    runs in lockstep); each run has its own observations and its own mismatch GP (one batched
    ``SingleTaskGP`` with ``train_X: b x k x d``), and :math:`\bar g` is per batch member.

    Args:
        feature_map: :math:`\phi_{sim}`, ``... x n x d -> ... x n x m``.  With a
            :class:`~dogbo.gp.features.FeatureTable`, :math:`\bar g` is precomputed on the whole grid
            after each update (``B x N x m`` float64) and looked up by row index.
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
        batch_shape: ``()`` or ``(b,)``.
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
        active_dims: as for :class:`DoGKernel`.
    """

    def __init__(
        self,
        feature_map: FeatureMap,
        base_kernel: Optional[Kernel] = None,
        episode_ratio: float = 5.0 / 30.0,
        scale: float = 10.0,
        learn_scale: bool = False,
        variant: str = "concat",
        batch_shape: torch.Size = torch.Size([]),
        mismatch_noise: Optional[float] = None,
        mismatch_mean: str = "constant",
        mismatch_space: str = "x",
        **kwargs: Any,
    ):
        if variant not in _VARIANTS:
            raise ValueError(f"variant must be one of {_VARIANTS}, got {variant!r}")
        if mismatch_mean not in _MISMATCH_MEANS:
            raise ValueError(f"mismatch_mean must be one of {_MISMATCH_MEANS}, got {mismatch_mean!r}")
        if mismatch_space not in _MISMATCH_SPACES:
            raise ValueError(f"mismatch_space must be one of {_MISMATCH_SPACES}, got {mismatch_space!r}")
        batch_shape = torch.Size(batch_shape)
        if len(batch_shape) > 1:
            raise NotImplementedError("AdjustedDoGKernel supports batch_shape () or (b,)")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be positive and finite, got {scale}")
        if not math.isfinite(episode_ratio):
            raise ValueError(f"episode_ratio must be finite, got {episode_ratio}")
        if mismatch_noise is not None and not (mismatch_noise > 0):
            raise ValueError(f"mismatch_noise must be positive, got {mismatch_noise}")
        self._variant = variant
        self._state_kwargs = dict(
            batch_shape=batch_shape,
            episode_ratio=episode_ratio,
            scale=scale,
            learn_scale=learn_scale,
            mismatch_noise=mismatch_noise,
            mismatch_mean=mismatch_mean,
            mismatch_space=mismatch_space,
        )
        if base_kernel is not None and base_kernel.batch_shape != batch_shape:
            raise ValueError(
                f"base_kernel.batch_shape {tuple(base_kernel.batch_shape)} differs from batch_shape "
                f"{tuple(batch_shape)}"
            )
        super().__init__(feature_map, base_kernel=base_kernel, batch_shape=batch_shape, **kwargs)
        del self._state_kwargs
        B = self._state.B
        # Maps each kernel batch position to its mismatch-GP member.  A buffer on purpose:
        # GPyTorch's __getitem__/expand_batch index/expand it together with the base kernel's
        # hyperparameters, so kernel[i] looks up ḡ of run i.
        self.register_buffer("_batch_ids", torch.arange(B).reshape(*batch_shape, 1, 1))

    # -- hooks ---------------------------------------------------------------------------------
    def _base_num_dims(self, num_features: int) -> int:
        return 2 * num_features if self._variant == "concat" else num_features

    def _initial_lengthscale(self, feature_map: FeatureMap) -> Optional[Tensor]:
        sc = _column_scales(feature_map)
        if sc is None or self._variant == "difference":
            return sc
        # ḡ is in units of d = Δφ / s: a ḡ column starts at its φ column's lengthscale in those
        # units, so one lengthscale means the same change of DoG in both columns
        return torch.cat([sc, sc / self._state_kwargs["scale"]])

    def _make_state(self, feature_map: FeatureMap, **kwargs: Any) -> _MismatchState:
        return _MismatchState(feature_map, **kwargs)

    def _cache_stamp(self) -> Tuple[tuple, tuple]:
        ids = self._batch_ids
        return (self._state.generation, id(ids), ids._version), (ids,)

    def _check_new_feature_map(self, new_map: FeatureMap) -> None:
        if self._state.X is not None:  # the stored hardware inputs must be valid for the new map
            _apply_feature_map(new_map, self._state.X)

    def _on_feature_map_changed(self) -> None:
        self._state.refit()  # d depends on φ_sim(X)

    def _compute_features(self, x: Tensor) -> Tensor:
        st: _MismatchState = self._state
        fm = st.feature_map
        ids = self._batch_ids
        if isinstance(fm, FeatureTable):
            idx = fm.index(x)
            phi = fm.lookup_values(idx, dtype=x.dtype, device=x.device)
        else:
            idx = None
            phi = _apply_feature_map(fm, x)
        gbar = st.gbar(x, ids, idx=idx).to(dtype=x.dtype)
        phi = phi.expand(*gbar.shape[:-2], *phi.shape[-2:])
        if self._variant == "concat":
            return torch.cat([phi, gbar], dim=-1)
        s = st.scale_at(ids).to(dtype=x.dtype, device=x.device)  # kbs x 1 x 1
        return phi - s * gbar

    # -- public API ----------------------------------------------------------------------------
    @property
    def batch_shape(self) -> torch.Size:
        return torch.broadcast_shapes(self._batch_ids.shape[:-2], self.base_kernel.batch_shape)

    @batch_shape.setter
    def batch_shape(self, val: torch.Size) -> None:
        self._batch_shape = torch.Size(val)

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
        return self._state.mismatch_space

    @property
    def mismatch_prior_mean(self) -> str:
        """The mismatch GP's prior mean, the ``mismatch_mean`` argument: ``"constant"`` or ``"zero"``."""
        return self._state.mismatch_mean

    @property
    def mismatch_batch_shape(self) -> torch.Size:
        """Batch shape of the mismatch data and GP (the kernel's, before any slicing)."""
        return self._state.batch_shape

    @property
    def num_observations(self) -> int:
        """Hardware observations per batch member so far."""
        return self._state.num_observations

    @property
    def mismatch_model(self) -> Optional[SingleTaskGP]:
        """The fitted mismatch GP g (``None`` with fewer than 2 observations)."""
        return self._state.model

    @property
    def mismatch_targets(self) -> Optional[Tensor]:
        """d = (φ_sim(X) − c φ_hw) / s, ``batch_shape x k x m`` float64 (``None`` before data)."""
        return self._state.targets

    @property
    def mismatch_scale(self) -> Tensor:
        """s in use, ``batch_shape x 1 x 1`` float64."""
        st = self._state
        return st.scale_B.reshape(st.batch_shape + torch.Size([1, 1]))

    @property
    def mismatch_inputs(self) -> Optional[Tensor]:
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
        r""":math:`\bar g(X)` for this kernel's batch positions (``... x n x d -> ... x n x m``)."""
        st: _MismatchState = self._state
        idx = st.feature_map.index(X) if isinstance(st.feature_map, FeatureTable) else None
        out = st.gbar(X, self._batch_ids, idx=idx)
        return out.to(dtype=X.dtype) if X.is_floating_point() else out

    def extra_repr(self) -> str:
        st = self._state
        return (
            f"feature_map={st.feature_map!r}, variant={self._variant!r}, "
            f"episode_ratio={st.episode_ratio:.4g}, scale={st.scale0:g}, learn_scale={st.learn_scale}, "
            f"mismatch_mean={st.mismatch_mean!r}, mismatch_space={st.mismatch_space!r}, "
            f"mismatch_batch_shape={tuple(st.batch_shape)}, num_observations={st.num_observations}"
        )
