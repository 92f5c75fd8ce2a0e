"""Named, bounded controller parameters and the map to and from BO's unit cube."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np


@dataclasses.dataclass(frozen=True)
class ParamSpace:
    """A box of named parameters in physical units.

    ``free`` are the parameters BO searches (in this order); the others stay at ``fixed``.
    Arrays of parameters are ``nsim x d`` with ``d = len(free)``.
    """

    controller: str
    names: tuple[str, ...]  # all parameters of the controller, in its own order
    units: tuple[str, ...]
    lower: np.ndarray  # (len(names),)
    upper: np.ndarray
    nominal: np.ndarray
    free: tuple[str, ...]

    @property
    def dim(self) -> int:
        return len(self.free)

    @property
    def free_index(self) -> np.ndarray:
        return np.array([self.names.index(n) for n in self.free])

    @property
    def bounds(self) -> np.ndarray:
        """``2 x d`` array of (lower, upper) of the free parameters."""
        i = self.free_index
        return np.stack([self.lower[i], self.upper[i]])

    def nominal_free(self) -> np.ndarray:
        return self.nominal[self.free_index].copy()

    def check(self, x: np.ndarray | Sequence[float], tol: float = 1e-9) -> np.ndarray:
        """Validate free parameters, ``nsim x d`` (or ``d``), in physical units; return 2-D float64."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(
                f"{self.controller} controller takes {self.dim} parameters "
                f"({', '.join(self.free)}); got an array of shape {x.shape}"
            )
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{self.controller} parameters contain NaN or inf")
        lo, hi = self.bounds
        span = hi - lo
        bad = (x < lo - tol * span) | (x > hi + tol * span)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise ValueError(
                f"parameter {self.free[col]} = {x[row, col]:g} (row {row}) is outside its bounds "
                f"[{lo[col]:g}, {hi[col]:g}]; allowed: {self.describe()}"
            )
        return np.clip(x, lo, hi)

    def full(self, x: np.ndarray) -> np.ndarray:
        """Expand free parameters ``nsim x d`` to all parameters ``nsim x len(names)``."""
        x = self.check(x)
        out = np.tile(self.nominal, (x.shape[0], 1))
        out[:, self.free_index] = x
        return out

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """Physical units -> unit cube, ``nsim x d``."""
        lo, hi = self.bounds
        return (self.check(x) - lo) / (hi - lo)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Unit cube -> physical units, ``nsim x d``."""
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = u[None]
        if u.ndim != 2 or u.shape[1] != self.dim:
            raise ValueError(f"expected unit-cube points of shape (n, {self.dim}); got {u.shape}")
        if not np.all(np.isfinite(u)) or u.min() < 0 or u.max() > 1:
            raise ValueError("unit-cube points must be finite and lie in [0, 1]")
        lo, hi = self.bounds
        return lo + u * (hi - lo)

    def describe(self) -> str:
        lo, hi = self.bounds
        return ", ".join(f"{n} in [{a:g}, {b:g}]" for n, a, b in zip(self.free, lo, hi))
