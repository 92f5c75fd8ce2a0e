"""What feature kernels share with their copies, and the features each kernel object caches.

GPyTorch deep-copies a kernel in ``Kernel.__getitem__`` / ``expand_batch`` (and BoTorch copies
models, e.g. for fantasies).  A feature kernel's feature map -- possibly a 200k-row
:class:`~dogbo.gp.features.FeatureTable` -- and the adjusted kernel's mismatch GP must not be
copied or sliced then, so they live in a :class:`SharedState` whose deep copy is itself.  Every
change of that state bumps its ``generation``; each kernel object's :class:`FeatureCache` compares
the generation (its *stamp*) and drops its entries when it moved on.

This module imports only torch (and :mod:`dogbo.gp.compat`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from dogbo.gp.compat import tensor_version

__all__ = ["CACHE_SIZE", "FeatureCache", "SharedState", "compute_once_per_batch"]

#: Entries of the per-kernel feature cache.
CACHE_SIZE = 4


class SharedState:
    """State shared by reference between a kernel and its deep copies.

    ``copy.deepcopy`` (and ``copy.copy``) return the object itself, so ``Kernel.__getitem__`` /
    ``expand_batch`` and BoTorch's model copies never duplicate or slice what it holds.
    ``generation`` counts changes; per-kernel feature caches compare it to know when they are
    stale.  Not a module, buffer or parameter: ``fit_gpytorch_mll``, ``.to()`` and ``state_dict``
    never see it.
    """

    def __init__(self, feature_map):
        self.feature_map = feature_map
        self.generation = 0

    def __deepcopy__(self, memo: dict) -> SharedState:
        return self

    def __copy__(self) -> SharedState:
        return self

    def bump(self) -> None:
        """Mark a change: every cache stamped with an older generation is stale."""
        self.generation += 1

    def set_feature_map(self, feature_map) -> None:
        """Use another feature map (seen by every kernel sharing this state)."""
        self.feature_map = feature_map
        self.bump()


class FeatureCache:
    """Small LRU of ``input tensor -> features`` of one kernel object; deep copies start empty.

    Three kinds of hit, see :meth:`get`: the same tensor object unchanged; a cached input equal
    to the leading rows of the query (ExactGP evaluates the kernel on ``cat([train, test])`` in
    eval mode), of which only the rest is computed; and a query constant along batch dimensions
    (GPyTorch's expanded train inputs), computed once.  Relies on the features being row-wise.
    """

    def __init__(self, size: int = CACHE_SIZE):
        self.size = size
        self._entries: list[tuple[Tensor, int, Tensor]] = []  # (x, version of x, phi), newest last
        self._stamp: tuple | None = None
        self._stamp_refs: tuple = ()
        self.hits = 0
        self.prefix_hits = 0
        self.misses = 0

    def __deepcopy__(self, memo: dict) -> FeatureCache:
        return FeatureCache(self.size)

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
        """``compute(x)`` (``... x n x d -> ... x n x m``), from the cache where possible.

        ``stamp`` identifies the state the features depend on (a change empties the cache);
        ``refs`` are objects whose ``id`` is part of the stamp, kept alive with it.  Inputs that
        require grad and inference tensors bypass the cache; results with a graph are not stored.
        """
        self._check_stamp(stamp, refs)
        if x.requires_grad or x.is_inference() or self.size <= 0:
            return compute(x)
        ver = tensor_version(x)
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
                or tensor_version(ex) != ever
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
                rest = compute_once_per_batch(x[..., best_c:, :], compute)
                head = ephi.expand(*rest.shape[:-2], *ephi.shape[-2:])
                phi = torch.cat([head, rest], dim=-2)
            self.prefix_hits += 1
        else:
            phi = compute_once_per_batch(x, compute)
            self.misses += 1
        if not phi.requires_grad:
            self._entries.append((x, ver, phi))
            while len(self._entries) > self.size:
                self._entries.pop(0)
        return phi


def compute_once_per_batch(x: Tensor, compute: Callable[[Tensor], Tensor]) -> Tensor:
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
