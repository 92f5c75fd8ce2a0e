"""Feature maps for DoG kernels: precomputed tables and wrapped user functions.

A *feature map* turns BO inputs ``x`` (points of the unit cube, ``batch_shape x n x d``) into
features ``phi(x)`` (``batch_shape x n x m``), e.g. the Determinants of Gait of a simulated
controller.  It must act row by row: ``phi(X)[..., i, :]`` depends only on ``X[..., i, :]``
(the kernels' caches rely on this), be deterministic and return finite values.

* :class:`FeatureTable` -- ``phi`` precomputed on a grid ("big simulation"); a query is an exact
  lookup of grid rows, and a row that is not on the grid is an error (BO here only ever asks for
  grid rows).
* :func:`as_feature_map` -- wraps a plain user function ``fn(X) -> phi``; its number of features
  is given or found from one call on a ``1 x d`` input.
* :func:`to_feature_map` / :func:`apply_feature_map` -- what the kernels use to accept either and
  to evaluate one with clear errors.

This module imports only torch and numpy (and :mod:`dogbo.gp.compat`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from dogbo.gp.compat import tensor_version

__all__ = ["FeatureMap", "FeatureTable", "apply_feature_map", "as_feature_map", "to_feature_map"]


@runtime_checkable
class FeatureMap(Protocol):
    """Anything callable as ``phi(X)``: ``... x n x d -> ... x n x m``, with ``num_features = m``.

    ``phi`` must be row-wise (row ``i`` of the output depends only on row ``i`` of the input),
    deterministic and finite; its output should have the dtype and device of ``X``.
    """

    num_features: int

    def __call__(self, X: Tensor) -> Tensor:  # pragma: no cover - protocol
        ...


class _FunctionFeatureMap:
    """A user function wrapped as a :class:`FeatureMap` (see :func:`as_feature_map`)."""

    def __init__(self, fn: Callable[[Tensor], Tensor], num_features: int, name: str | None = None):
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {type(fn).__name__}")
        self.fn = fn
        self.num_features = _positive_int(num_features, "num_features")
        self.name = name if name is not None else getattr(fn, "__name__", type(fn).__name__)

    def __call__(self, X: Tensor) -> Tensor:
        if not torch.is_tensor(X) or X.dim() < 2:
            raise ValueError(f"expected X of shape batch_shape x n x d, got {_shape_of(X)}")
        out = self.fn(X)
        if not torch.is_tensor(out):
            raise TypeError(f"feature function {self.name!r} returned {type(out).__name__}, not a Tensor")
        expected = X.shape[:-1] + torch.Size([self.num_features])
        if out.shape != expected:
            raise ValueError(
                f"feature function {self.name!r} returned shape {tuple(out.shape)} for X of shape "
                f"{tuple(X.shape)}; expected {tuple(expected)} (num_features={self.num_features})"
            )
        _check_finite_features(out, X, f"feature function {self.name!r}")
        return out.to(dtype=X.dtype, device=X.device)

    def __repr__(self) -> str:
        return f"FeatureMap({self.name}, num_features={self.num_features})"


def as_feature_map(
    fn: Callable[[Tensor], Tensor], num_features: int | None = None, *, input_dim: int | None = None
) -> FeatureMap:
    """Wrap ``fn: ... x n x d -> ... x n x m`` as a :class:`FeatureMap`.

    Args:
        fn: a row-wise, deterministic function of ``batch_shape x n x d`` tensors.
        num_features: ``m``; if None it is found from one call of ``fn`` on a ``1 x input_dim``
            input (the centre of the unit cube, float64).
        input_dim: ``d``, needed only to find ``num_features``.

    The wrapper checks every output: its shape (``X.shape[:-1] + (m,)``) and that it is finite
    (a NaN or inf is a ``ValueError`` naming the first offending input row); it casts the output
    to ``X``'s dtype and device.

    Example:
        >>> phi = as_feature_map(lambda X: X.sum(-1, keepdim=True), input_dim=3)
        >>> phi.num_features
        1
        >>> phi(torch.rand(2, 5, 3)).shape
        torch.Size([2, 5, 1])
    """
    if not callable(fn):
        raise TypeError(f"fn must be callable, got {type(fn).__name__}")
    if num_features is None:
        num_features = _probe_num_features(fn, input_dim)
    return _FunctionFeatureMap(fn, num_features)


def to_feature_map(feature_map: Any, num_features: int | None = None, input_dim: int | None = None) -> FeatureMap:
    """``feature_map`` as a :class:`FeatureMap`: returned as it is if it has an integer attribute
    ``num_features`` (e.g. a :class:`FeatureTable`), else wrapped by :func:`as_feature_map`.

    Raises ``TypeError`` for a non-callable, and ``ValueError`` if ``num_features`` is given and
    differs from the map's own, or if a plain function's count cannot be found (no ``input_dim``).
    """
    if not callable(feature_map):
        raise TypeError(
            f"feature_map must be callable (a FeatureTable, a FeatureMap or a function X -> phi(X)), "
            f"got {type(feature_map).__name__}"
        )
    own = getattr(feature_map, "num_features", None)
    if own is None:
        return as_feature_map(feature_map, num_features, input_dim=input_dim)
    own = _positive_int(own, "feature_map.num_features")
    if num_features is not None and _positive_int(num_features, "num_features") != own:
        raise ValueError(f"num_features={num_features} but the feature map has num_features={own}")
    return feature_map


def apply_feature_map(feature_map: FeatureMap, x: Tensor) -> Tensor:
    """``feature_map(x)``, checked: ``batch_shape x n x d -> batch_shape x n x m`` in ``x``'s
    dtype and device; a ``ValueError`` says what was expected if the shape is wrong or a feature
    is not finite (a :class:`FeatureTable`'s values were checked when it was built)."""
    phi = feature_map(x)
    m = feature_map.num_features
    expected = x.shape[:-1] + torch.Size([m])
    if not torch.is_tensor(phi) or phi.shape != expected:
        raise ValueError(
            f"feature map {feature_map!r} returned "
            f"{tuple(phi.shape) if torch.is_tensor(phi) else type(phi).__name__} for inputs of shape "
            f"{tuple(x.shape)}; expected {tuple(expected)} (batch_shape x n x num_features)"
        )
    if not isinstance(feature_map, (FeatureTable, _FunctionFeatureMap)):  # those check their own
        _check_finite_features(phi, x, f"feature map {feature_map!r}")
    return phi.to(dtype=x.dtype, device=x.device)


def _probe_num_features(fn: Callable[[Tensor], Tensor], input_dim: int | None) -> int:
    name = getattr(fn, "__name__", type(fn).__name__)
    if input_dim is None:
        raise ValueError(
            f"cannot tell how many features {name!r} returns: give num_features=m, or input_dim=d "
            "(the width of the inputs it receives) so that it can be called once on a 1 x d input, "
            "or pass an object with an attribute num_features (e.g. a FeatureTable)"
        )
    d = _positive_int(input_dim, "input_dim")
    probe = torch.full((1, d), 0.5, dtype=torch.float64)
    try:
        with torch.no_grad():
            out = fn(probe)
    except Exception as err:
        raise ValueError(
            f"calling feature function {name!r} on a 1 x {d} probe input (to count its features) raised "
            f"{type(err).__name__}: {err}; give num_features=m instead"
        ) from err
    if not torch.is_tensor(out) or out.dim() != 2 or out.shape[0] != 1 or out.shape[1] < 1:
        raise ValueError(
            f"feature function {name!r} returned {_shape_of(out)} for a 1 x {d} input; expected a "
            "tensor of shape (1, m) with m >= 1 (inputs batch_shape x n x d, outputs batch_shape x n x m)"
        )
    return int(out.shape[1])


def _check_finite_features(phi: Tensor, x: Tensor, what: str) -> None:
    if not phi.is_floating_point():
        return
    bad = ~torch.isfinite(phi)
    if not bool(bad.any()):
        return
    rows = bad.reshape(-1, phi.shape[-1]).any(-1)
    first = int(torch.nonzero(rows)[0])
    row = x.detach().reshape(-1, x.shape[-1])[first] if x.numel() else x
    raise ValueError(
        f"{what} returned non-finite features (NaN or inf) for {int(rows.sum())} of {rows.numel()} "
        f"input rows; features must be finite. First such input row: {row.tolist()}"
    )


# --------------------------------------------------------------------------------------------
# FeatureTable
# --------------------------------------------------------------------------------------------

_HASH_SEED = 20180601
_MAX_HASH_ATTEMPTS = 5


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _shape_of(x: Any) -> str:
    return str(tuple(x.shape)) if hasattr(x, "shape") else type(x).__name__


def _as_tensor(x: Any, name: str) -> Tensor:
    if torch.is_tensor(x):
        return x.detach()
    if isinstance(x, np.ndarray) or isinstance(x, (list, tuple)):
        return torch.as_tensor(np.asarray(x))
    raise TypeError(f"{name} must be a tensor or array, got {type(x).__name__}")


def _row_keys(rows: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """Hash of each row of ``rows`` (``n x d``): ``sum_j rows[:, j] * coeffs[j]`` in float64.

    The sum is accumulated one column at a time with elementwise ops, so the key of a row does
    not depend on how many rows are hashed together (a BLAS matvec may change its summation order
    with the problem size, which would break bitwise reproducibility of the keys).
    """
    key = rows[:, 0].astype(np.float64) * coeffs[0]
    for j in range(1, rows.shape[1]):
        key += rows[:, j].astype(np.float64, copy=False) * coeffs[j]
    return key


class _KeyIndex:
    """Sorted row keys of one (possibly rounded) copy of the grid, as numpy arrays.

    The lookup runs in numpy: it is single-threaded and has no thread-pool start-up cost
    (measured against torch in docs/kernels.md, "Exact lookup").
    """

    _BLOCK_ELEMENTS = 1 << 22  # query rows x d per block of the exact-equality check

    def __init__(self, rows: np.ndarray, what: str = "grid"):
        n, d = rows.shape
        self.rows = rows
        for attempt in range(_MAX_HASH_ATTEMPTS):
            rng = np.random.default_rng(_HASH_SEED + attempt)
            coeffs = rng.uniform(0.5, 1.5, size=d)
            keys = _row_keys(rows, coeffs)
            order = np.argsort(keys, kind="stable")
            sorted_keys = keys[order]
            ties = np.flatnonzero(sorted_keys[1:] == sorted_keys[:-1])
            if ties.size == 0:
                self.coeffs, self.sorted_keys, self.order = coeffs, sorted_keys, order
                return
            # equal keys: duplicate rows (an error) or, astronomically rarely, a collision
            involved = order[np.unique(np.concatenate([ties, ties + 1]))]
            uniq, counts = np.unique(rows[involved] + 0.0, axis=0, return_counts=True)  # +0.0: -0.0 == 0.0
            dup = counts > 1
            if dup.any():
                raise ValueError(
                    f"{what} has duplicate rows: {int(dup.sum())} distinct rows occur more than once "
                    f"({int((counts[dup] - 1).sum())} surplus rows); e.g. {uniq[dup][0].tolist()}"
                )
        raise ValueError(f"could not find collision-free row keys for the {what} after {_MAX_HASH_ATTEMPTS} attempts")

    def lookup(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate row index of each query row (``n x d``) and whether it matches exactly."""
        n, d = queries.shape
        cand = np.empty(n, dtype=np.int64)
        found = np.empty(n, dtype=bool)
        block = max(1, self._BLOCK_ELEMENTS // max(1, d))
        last = self.sorted_keys.shape[0] - 1
        for start in range(0, n, block):
            q = queries[start : start + block]
            keys = _row_keys(q, self.coeffs)
            pos = np.searchsorted(self.sorted_keys, keys, side="left")
            np.minimum(pos, last, out=pos)
            c = self.order[pos]
            cand[start : start + block] = c
            found[start : start + block] = (self.sorted_keys[pos] == keys) & (self.rows[c] == q).all(axis=1)
        return cand, found


class FeatureTable:
    """Features precomputed on a grid, looked up exactly.

    Args:
        grid: ``N x d`` BO inputs where ``phi`` was computed (stored as float64; here points of
            the unit cube).  Rows must be unique and finite.
        values: ``N x m`` features, ``values[i] = phi(grid[i])``; must be finite.

    ``table(X)`` with ``X`` of shape ``batch_shape x n x d`` returns ``batch_shape x n x m`` in
    ``X``'s dtype and device.  Every row of ``X`` must equal a grid row exactly, else a
    ``ValueError`` says how many rows are off the grid and shows the first.  A float64 query is
    compared with the float64 grid; a query in a lower precision (e.g. float32) is compared with
    the grid rounded to that precision.

    Lookup is vectorised: each row is hashed to a float64 key (a fixed random linear form summed
    column by column), the key is found by a binary search (``searchsorted``) among the sorted
    grid keys, and the matched grid row is then compared with the query row for exact equality,
    so a hash coincidence can never return a wrong row.  The table lives on the CPU and the
    lookup runs in numpy (see :class:`_KeyIndex`); results are moved to ``X``'s device.

    The table is not differentiable in ``X`` and is meant for discrete candidate sets.  Do not
    modify ``grid`` in place (it is checked and raises); ``values`` may be replaced only by
    building a new table (in-place changes of either are detected and raise ``RuntimeError``).
    """

    def __init__(self, grid: Any, values: Any):
        grid = _as_tensor(grid, "grid")
        values = _as_tensor(values, "values")
        if grid.dim() != 2:
            raise ValueError(f"grid must be 2-D (N x d), got shape {tuple(grid.shape)}")
        if values.dim() != 2:
            raise ValueError(f"values must be 2-D (N x m), got shape {tuple(values.shape)}")
        if grid.shape[0] == 0 or grid.shape[1] == 0:
            raise ValueError(f"grid must be non-empty, got shape {tuple(grid.shape)}")
        if values.shape[1] == 0:
            raise ValueError("values must have at least one column")
        if grid.shape[0] != values.shape[0]:
            raise ValueError(f"grid has {grid.shape[0]} rows but values has {values.shape[0]}; they must match")
        if not (grid.is_floating_point() or grid.dtype in (torch.int32, torch.int64)):
            raise TypeError(f"grid must be real-valued, got dtype {grid.dtype}")
        grid = grid.to(torch.float64).contiguous()
        if not values.is_floating_point():
            values = values.to(torch.float64)
        values = values.contiguous()

        bad_grid = ~torch.isfinite(grid)
        if bad_grid.any():
            raise ValueError(f"grid has {int(bad_grid.sum())} non-finite entries")
        _check_finite_values(values)

        self._grid = grid.cpu()
        self._values = values.cpu()
        self._grid_version = tensor_version(self._grid)
        self._values_version = tensor_version(self._values)
        self._values_np = self._values.numpy()
        # one key index per query precision; float64 built now (also detects duplicate rows)
        self._indices: dict[torch.dtype, _KeyIndex] = {torch.float64: _KeyIndex(self._grid.numpy())}

    # -- properties ---------------------------------------------------------------------------
    @property
    def grid(self) -> Tensor:
        """``N x d`` float64 grid (the stored tensor; do not modify in place)."""
        return self._grid

    @property
    def values(self) -> Tensor:
        """``N x m`` feature values (the stored tensor; do not modify in place)."""
        return self._values

    @property
    def num_features(self) -> int:
        """``m``, the number of feature columns."""
        return int(self._values.shape[1])

    @property
    def dim(self) -> int:
        """``d``, the input dimension."""
        return int(self._grid.shape[1])

    def __len__(self) -> int:
        return int(self._grid.shape[0])

    def __repr__(self) -> str:
        return f"FeatureTable(N={len(self)}, d={self.dim}, m={self.num_features}, dtype={self._values.dtype})"

    # -- lookup -------------------------------------------------------------------------------
    def _check_unmodified(self) -> None:
        if tensor_version(self._grid) != self._grid_version:
            raise RuntimeError("FeatureTable.grid was modified in place; build a new FeatureTable")
        if tensor_version(self._values) != self._values_version:
            raise RuntimeError("FeatureTable.values was modified in place; build a new FeatureTable")

    def _index_for(self, dtype: torch.dtype) -> tuple[_KeyIndex, torch.dtype]:
        """Key index for queries of ``dtype`` and the dtype the comparison runs in."""
        self._check_unmodified()
        if not dtype.is_floating_point or dtype == torch.float64:
            return self._indices[torch.float64], torch.float64
        if dtype not in self._indices:
            # the grid rounded to the query precision (held exactly in float32 for half types)
            rounded = self._grid.to(dtype).to(torch.float32).numpy()
            self._indices[dtype] = _KeyIndex(rounded, what=f"grid rounded to {dtype}")
        return self._indices[dtype], torch.float32

    def _grid_rows(self, X: Tensor) -> int | None:
        """First grid row if ``X`` is a view of consecutive rows of the stored grid itself (as the
        acquisition's blocks of the candidate grid are), else None: its index is then a range."""
        g = self._grid
        if X.dtype != g.dtype or X.device != g.device or X.numel() == 0 or X.shape[-1] != g.shape[-1]:
            return None
        if X.untyped_storage().data_ptr() != g.untyped_storage().data_ptr():
            return None
        d = self.dim
        if X.stride()[-1] != 1 or (X.shape[-2] > 1 and X.stride()[-2] != d):
            return None
        if any(size > 1 for size in X.shape[:-2]):
            return None
        offset = X.storage_offset() - g.storage_offset()
        if offset < 0 or offset % d or offset // d + X.shape[-2] > g.shape[0]:
            return None
        return offset // d

    def _lookup(self, X: Tensor) -> tuple[np.ndarray, np.ndarray]:
        if not torch.is_tensor(X):
            raise TypeError(f"X must be a tensor, got {type(X).__name__}")
        if X.dim() < 2 or X.shape[-1] != self.dim:
            raise ValueError(f"expected X of shape batch_shape x n x {self.dim}, got {tuple(X.shape)}")
        key_index, cmp_dtype = self._index_for(X.dtype)
        start = self._grid_rows(X)
        if start is not None:  # rows of the grid itself: no search needed
            n = X.shape[-2]
            return np.arange(start, start + n, dtype=np.int64), np.ones(n, dtype=bool)
        flat = X.detach().reshape(-1, self.dim).to(device="cpu", dtype=cmp_dtype).numpy()
        if flat.shape[0] == 0:
            return np.empty(0, dtype=np.int64), np.empty(0, dtype=bool)
        cand, found = key_index.lookup(flat)
        return cand, found

    def index(self, X: Tensor) -> Tensor:
        """Grid row index of every row of ``X`` (``batch_shape x n x d`` -> ``batch_shape x n``, long).

        Raises ``ValueError`` if any row of ``X`` is not exactly a grid row.
        """
        cand, found = self._lookup(X)
        if not found.all():
            missing = ~found
            flat = X.detach().reshape(-1, self.dim)
            first = flat[int(np.flatnonzero(missing)[0])]
            raise ValueError(
                f"{int(missing.sum())} of {found.shape[0]} query rows are not on the FeatureTable grid "
                f"(exact match required, query dtype {X.dtype}); first off-grid row: {first.tolist()}"
            )
        return torch.from_numpy(cand).reshape(X.shape[:-1]).to(X.device)

    def contains(self, X: Tensor) -> Tensor:
        """Boolean ``batch_shape x n``: which rows of ``X`` are grid rows (no error for the rest)."""
        _, found = self._lookup(X)
        return torch.from_numpy(found).reshape(X.shape[:-1]).to(X.device)

    def __call__(self, X: Tensor) -> Tensor:
        """``phi(X)``: ``batch_shape x n x d`` -> ``batch_shape x n x m`` in X's dtype/device."""
        idx = self.index(X)
        return self.lookup_values(idx, dtype=X.dtype if X.is_floating_point() else None, device=X.device)

    def lookup_values(
        self, idx: Tensor, dtype: torch.dtype | None = None, device: torch.device | None = None
    ) -> Tensor:
        """``values[idx]`` for an index tensor from :meth:`index` (``... -> ... x m``)."""
        self._check_unmodified()
        out = torch.from_numpy(self._values_np[idx.cpu().numpy()])
        return out.to(dtype=dtype or self._values.dtype, device=device or self._values.device)

    def subset(self, rows: Any) -> FeatureTable:
        """A new table with the selected rows (index tensor/list, slice or boolean mask)."""
        if isinstance(rows, (list, tuple, np.ndarray)):
            rows = torch.as_tensor(np.asarray(rows))
        if torch.is_tensor(rows) and rows.dtype != torch.bool:
            rows = rows.to(torch.long)
        return FeatureTable(self._grid[rows], self._values[rows])


def _check_finite_values(values: Tensor) -> None:
    bad = ~torch.isfinite(values)
    if not bad.any():
        return
    parts = []
    nan = torch.isnan(values).sum(dim=0)
    inf = torch.isinf(values).sum(dim=0)
    for j in range(values.shape[1]):
        if nan[j] > 0:
            parts.append(f"{int(nan[j])} NaN in column {j}")
        if inf[j] > 0:
            parts.append(f"{int(inf[j])} inf in column {j}")
    raise ValueError("values must be finite: " + ", ".join(parts))
