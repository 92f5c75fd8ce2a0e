"""Behaviour descriptor of a gait, for the MAP-Elites map of Intelligent Trial and Error (IT&E).

Cully et al. (2015) describe a hexapod gait by the duty factor of each leg. For this biped a duty
factor says little: it follows the step period almost one to one. Three quantities that the
controller's parameters move describe the gait instead:

========================  ======  ===============  ============================================
descriptor                unit    default range    what drives it (5-D box, Pearson r)
========================  ======  ===============  ============================================
``step_period``           s       0.15 – 0.55      ``k_placement`` (−0.61), ``t_step_s`` (0.51)
``speed``                 m/s     0.40 – 1.10      ``k_placement`` (0.74)
``torso_pitch``           rad     0.00 – 0.20      ``kpt`` (0.79)
========================  ======  ===============  ============================================

(The 159 walkers of 1,024 random 5-D controllers on ``hardware``, 5 s from rest; the ranges hold
their 5th to 95th percentiles: step period 0.19–0.34 s, speed 0.52–0.91 m/s, pitch 0.02–0.12 rad.)

* ``step_period``: mean length of the complete steps (double-stance onset to onset), s.
* ``speed``: distance covered over the time survived, m/s (:attr:`gait.GaitOutcome.mean_speed`).
* ``torso_pitch``: mean torso pitch over the valid samples, rad.

Step length is left out: it is ``speed × step_period``. An episode with fewer than
:data:`MIN_STEPS` complete steps has no descriptor (it never stepped) and enters no cell. Values
outside a range fall into the edge cell.

This module knows nothing of GPs or of MAP-Elites; it turns batched trajectories into numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dogbo.sim import gait

NAMES = ("step_period", "speed", "torso_pitch")
UNITS = ("s", "m/s", "rad")
DEFAULT_RANGES = ((0.15, 0.55), (0.40, 1.10), (0.00, 0.20))
DEFAULT_BINS = (10, 10, 10)
MIN_STEPS = 2  # complete steps an episode needs for a descriptor


@dataclasses.dataclass(frozen=True)
class DescriptorSpace:
    """Ranges and bins of the behaviour map: ``len(NAMES)`` dimensions, ``prod(bins)`` cells."""

    ranges: tuple[tuple[float, float], ...] = DEFAULT_RANGES
    bins: tuple[int, ...] = DEFAULT_BINS

    def __post_init__(self) -> None:
        k = len(NAMES)
        ranges = tuple(tuple(float(v) for v in r) for r in self.ranges)
        bins = tuple(self.bins)
        if len(ranges) != k or any(len(r) != 2 for r in ranges):
            raise ValueError(
                f"descriptor ranges must be {k} (lo, hi) pairs for {', '.join(NAMES)}; got {self.ranges!r}"
            )
        for name, (lo, hi) in zip(NAMES, ranges):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ValueError(f"descriptor range of {name!r} must be finite with lo < hi; got ({lo}, {hi})")
        if len(bins) != k or any(isinstance(b, bool) or not float(b).is_integer() or b < 1 for b in bins):
            raise ValueError(f"descriptor bins must be {k} positive integers; got {self.bins!r}")
        object.__setattr__(self, "ranges", ranges)
        object.__setattr__(self, "bins", tuple(int(b) for b in bins))

    @property
    def dim(self) -> int:
        return len(NAMES)

    @property
    def ncells(self) -> int:
        return int(np.prod(self.bins))

    @property
    def lower(self) -> np.ndarray:
        return np.array([r[0] for r in self.ranges])

    @property
    def upper(self) -> np.ndarray:
        return np.array([r[1] for r in self.ranges])

    def normalise(self, desc: np.ndarray) -> np.ndarray:
        """Descriptors ``... x 3`` in physical units to ``[0, 1]`` per dimension (clipped)."""
        return np.clip((np.asarray(desc, float) - self.lower) / (self.upper - self.lower), 0.0, 1.0)

    def cell_of(self, desc: np.ndarray) -> np.ndarray:
        """Flat cell index (C order over ``bins``) of each descriptor row ``n x 3``."""
        u = self.normalise(desc)
        b = np.asarray(self.bins)
        ijk = np.minimum((u * b).astype(np.int64), b - 1)
        return np.ravel_multi_index(tuple(ijk.T), self.bins)

    def to_dict(self) -> dict:
        return {
            "names": list(NAMES),
            "units": list(UNITS),
            "ranges": [list(r) for r in self.ranges],
            "bins": list(self.bins),
        }

    @classmethod
    def from_dict(cls, d: dict) -> DescriptorSpace:
        if list(d.get("names", NAMES)) != list(NAMES):
            raise ValueError(f"descriptor names {d.get('names')} differ from this version's {list(NAMES)}")
        return cls(ranges=tuple(tuple(r) for r in d["ranges"]), bins=tuple(d["bins"]))


def describe(signals: gait.GaitSignals, outcome: gait.GaitOutcome | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Behaviour descriptors of a batch of episodes.

    Args:
      signals: recorded signals of ``nsim`` episodes (:class:`gait.GaitSignals`).
      outcome: their :func:`gait.evaluate` result (computed if not given).

    Returns:
      desc: ``nsim x 3`` float64 ``[step_period s, speed m/s, torso_pitch rad]`` (NaN where invalid);
      valid: ``nsim`` bool, at least :data:`MIN_STEPS` complete steps and finite values.
    """
    if outcome is None:
        outcome = gait.evaluate(signals)
    nv, _ = gait.effective_n_valid(signals)
    steps = gait.segment_steps(signals.contact, nv)
    n = signals.nsim
    count = np.bincount(steps.sim, minlength=n)
    period = np.bincount(steps.sim, weights=steps.length * signals.dt, minlength=n) / np.maximum(count, 1)
    valid_t = np.arange(signals.n_samples)[None, :] < nv[:, None]
    pitch = np.where(valid_t, signals.pitch, 0.0).sum(1) / np.maximum(nv, 1)
    desc = np.stack([period, np.asarray(outcome.mean_speed, float), pitch], axis=-1)
    valid = (count >= MIN_STEPS) & np.isfinite(desc).all(-1)
    desc[~valid] = np.nan
    return desc, valid


def check_spread(space: DescriptorSpace, desc: np.ndarray, what: str = "the initial controllers") -> None:
    """Raise if the valid descriptors ``n x 3`` occupy a single cell: the ranges cannot tell gaits apart."""
    desc = np.asarray(desc, float)
    ok = np.isfinite(desc).all(-1)
    if ok.sum() < 2:
        return
    cells = np.unique(space.cell_of(desc[ok]))
    if cells.size == 1:
        lo, hi = np.nanmin(desc[ok], 0), np.nanmax(desc[ok], 0)
        seen = ", ".join(f"{nm} {a:.3g}–{b:.3g} {u}" for nm, u, a, b in zip(NAMES, UNITS, lo, hi))
        raise ValueError(
            f"every one of {int(ok.sum())} gaits of {what} falls into one cell of the behaviour map "
            f"(ranges {dict(zip(NAMES, space.ranges))}, bins {space.bins}); their descriptors span "
            f"{seen}: choose ranges that cover these values"
        )
