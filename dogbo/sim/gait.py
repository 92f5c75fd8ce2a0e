"""Batch gait evaluation: Determinants-of-Gait (DoG) feature, walking cost, outcome.

All per-sample arrays are batch-first, ``(nsim, T)`` (feet: ``(nsim, T, 2)``,
left then right).  Everything is vectorised over simulations *and* steps: the
valid samples are addressed through flat indices into the ``nsim * T`` arrays
and per-step quantities come from ``ufunc.reduceat`` over step / window
segments.

Conventions
-----------
* A double-stance onset is a valid sample with both contacts true whose
  previous sample was not double stance; the (non-existent) sample before
  ``t = 0`` counts as "not double stance", so an episode starting in double
  stance has an onset at ``t = 0``.
* Step ``i`` covers samples ``[onset_i, onset_{i+1})``.  The interval after the
  last onset is incomplete and is not a step.
* Samples from the first non-finite value on (in any of com_x, com_z, com_vx,
  pitch, foot_z) are treated as invalid; such an episode is reported as
  diverged even if its ``diverged`` flag is false.
* An episode that is not diverged and did not survive to ``duration_s`` is a
  fall (status ``"fell"``, fall cost), whether or not its ``fell`` flag is set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CLEARANCE_M",
    "COM_HEIGHT_TOL_M",
    "TRUNK_PITCH_TOL_RAD",
    "WINDOW_S",
    "MIN_STEP_S",
    "DOG_FLOOR",
    "V_TARGET",
    "FALL_COST_BASE",
    "WALK_COST_THRESHOLD",
    "STATUS_WALKED",
    "STATUS_FELL",
    "STATUS_DIVERGED",
    "GaitSignals",
    "StepSegments",
    "StepFeatures",
    "GaitOutcome",
    "window_samples",
    "min_step_samples",
    "effective_n_valid",
    "segment_steps",
    "step_features",
    "dog_features",
    "walking_cost",
    "evaluate",
]

# --- DoG constants -----------------------------------------------------------
CLEARANCE_M = 0.10  # swing clearance: max |foot_z_L - foot_z_R| over a step must exceed this, m
COM_HEIGHT_TOL_M = 0.025  # CoM height kept: |mean z(start win) - mean z(end win)| below this, m
TRUNK_PITCH_TOL_RAD = 0.01  # trunk kept: |mean pitch(start win) - mean pitch(end win)| below this, rad
WINDOW_S = 0.020  # length of the start / end averaging windows, s
MIN_STEP_S = 0.050  # steps shorter than this contribute only progress, s
DOG_FLOOR = -10.0  # DoG of diverged episodes is clipped to >= this

# --- cost constants ----------------------------------------------------------
V_TARGET = 1.0  # target mean forward speed per step, m/s
FALL_COST_BASE = 100.0  # fall cost = FALL_COST_BASE - distance covered, m
WALK_COST_THRESHOLD = 50.0  # a cost below this means "walked"

# --- status strings ----------------------------------------------------------
STATUS_WALKED = "walked"
STATUS_FELL = "fell"
STATUS_DIVERGED = "diverged"

_SIGNAL_2D = ("com_x", "com_z", "com_vx", "pitch")


def window_samples(dt: float) -> int:
    """Averaging-window length in samples: ``round(WINDOW_S / dt)``, at least 1."""
    return max(1, int(round(WINDOW_S / dt)))


def min_step_samples(dt: float) -> int:
    """Minimum step length (samples) for the three indicators: ``round(MIN_STEP_S / dt)``, at least 1."""
    return max(1, int(round(MIN_STEP_S / dt)))


@dataclass
class GaitSignals:
    """Recorded signals of a batch of ``nsim`` episodes of ``T`` samples each.

    Samples ``t >= n_valid[i]`` of episode ``i`` are padding and are never read
    for their values (they may be NaN).
    """

    dt: float  # sample period, s
    duration_s: float  # nominal episode length, s
    com_x: np.ndarray  # (nsim, T) forward CoM position, m
    com_z: np.ndarray  # (nsim, T) CoM height, m
    com_vx: np.ndarray  # (nsim, T) forward CoM velocity, m/s
    pitch: np.ndarray  # (nsim, T) torso pitch, rad
    foot_z: np.ndarray  # (nsim, T, 2) foot heights (left, right), m
    contact: np.ndarray  # (nsim, T, 2) bool ground contact (left, right)
    n_valid: np.ndarray  # (nsim,) int, number of valid samples
    fell: np.ndarray  # (nsim,) bool, episode ended by a fall
    diverged: np.ndarray  # (nsim,) bool, numerically unstable (counts as a fall)

    def __post_init__(self) -> None:
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"dt: expected a positive sample period, got {self.dt!r}")
        if not np.isfinite(self.duration_s) or self.duration_s <= 0:
            raise ValueError(f"duration_s: expected a positive duration, got {self.duration_s!r}")
        self.dt = float(self.dt)
        self.duration_s = float(self.duration_s)

        self.com_x = np.asarray(self.com_x)
        if self.com_x.ndim != 2:
            raise ValueError(f"com_x: expected shape (nsim, T), got {self.com_x.shape}")
        nsim, T = self.com_x.shape
        for name in _SIGNAL_2D:
            arr = np.asarray(getattr(self, name))
            if arr.shape != (nsim, T):
                raise ValueError(f"{name}: expected shape (nsim, T) = {(nsim, T)}, got {arr.shape}")
            if not np.issubdtype(arr.dtype, np.floating):
                arr = arr.astype(np.float64)
            setattr(self, name, arr)
        for name in ("foot_z", "contact"):
            arr = np.asarray(getattr(self, name))
            if arr.shape != (nsim, T, 2):
                raise ValueError(f"{name}: expected shape (nsim, T, 2) = {(nsim, T, 2)}, got {arr.shape}")
            setattr(self, name, arr)
        if not np.issubdtype(self.foot_z.dtype, np.floating):
            self.foot_z = self.foot_z.astype(np.float64)
        if self.contact.dtype != np.bool_:
            self.contact = self.contact != 0

        n_valid = np.asarray(self.n_valid)
        if n_valid.shape != (nsim,):
            raise ValueError(f"n_valid: expected shape (nsim,) = {(nsim,)}, got {n_valid.shape}")
        if nsim and not np.issubdtype(n_valid.dtype, np.integer):
            if not np.all(np.isfinite(n_valid)) or np.any(n_valid != np.round(n_valid)):
                raise ValueError("n_valid: expected integer sample counts")
        n_valid = n_valid.astype(np.int64)
        if np.any(n_valid < 0):
            raise ValueError("n_valid: expected non-negative sample counts")
        self.n_valid = n_valid
        for name in ("fell", "diverged"):
            arr = np.asarray(getattr(self, name))
            if arr.shape != (nsim,):
                raise ValueError(f"{name}: expected shape (nsim,) = {(nsim,)}, got {arr.shape}")
            setattr(self, name, arr.astype(bool))

    @property
    def nsim(self) -> int:
        """Number of episodes."""
        return int(self.com_x.shape[0])

    @property
    def n_samples(self) -> int:
        """Samples per episode, ``T``."""
        return int(self.com_x.shape[1])


@dataclass
class StepSegments:
    """Complete steps of a batch, one entry per step, ordered by (sim, start).

    ``start`` / ``stop`` are sample indices within the episode; the step
    covers ``[start, stop)``.
    """

    sim: np.ndarray  # (n_steps_total,) int, episode index
    start: np.ndarray  # (n_steps_total,) int, first sample (double-stance onset)
    stop: np.ndarray  # (n_steps_total,) int, one past the last sample (next onset)
    nsim: int
    n_samples: int

    @property
    def length(self) -> np.ndarray:
        """(n_steps_total,) step length in samples."""
        return self.stop - self.start

    def counts(self) -> np.ndarray:
        """(nsim,) number of complete steps per episode."""
        return np.bincount(self.sim, minlength=self.nsim).astype(np.int64)


@dataclass
class StepFeatures:
    """Per-step raw measurements plus per-episode validity of a batch."""

    steps: StepSegments
    clearance_m: np.ndarray  # (n_steps_total,) max |foot_z_L - foot_z_R| over the step, m
    com_dz_m: np.ndarray  # (n_steps_total,) |mean com_z start window - end window|, m
    pitch_d_rad: np.ndarray  # (n_steps_total,) |mean pitch start window - end window|, rad
    progress: np.ndarray  # (n_steps_total,) mean com_vx over the step, m/s
    long_enough: np.ndarray  # (n_steps_total,) bool, length >= min_step_samples(dt)
    n_valid: np.ndarray  # (nsim,) effective valid samples (after non-finite truncation)
    nonfinite: np.ndarray  # (nsim,) bool, a non-finite value was found among the valid samples

    @property
    def clearance_ok(self) -> np.ndarray:
        """(n_steps_total,) swing-clearance indicator (False for short steps)."""
        return self.long_enough & (self.clearance_m > CLEARANCE_M)

    @property
    def height_ok(self) -> np.ndarray:
        """(n_steps_total,) CoM-height-kept indicator (False for short steps)."""
        return self.long_enough & (self.com_dz_m < COM_HEIGHT_TOL_M)

    @property
    def trunk_ok(self) -> np.ndarray:
        """(n_steps_total,) trunk-kept indicator (False for short steps)."""
        return self.long_enough & (self.pitch_d_rad < TRUNK_PITCH_TOL_RAD)


@dataclass
class GaitOutcome:
    """Per-episode results, every field ``(nsim,)`` except ``dog4`` ``(nsim, 4)``."""

    status: np.ndarray  # str: "walked" | "fell" | "diverged"
    distance_m: np.ndarray  # com_x at last valid sample - com_x at first sample, m
    duration_s: np.ndarray  # t_end = n_valid * dt capped at the nominal duration, s
    n_steps: np.ndarray  # int, complete steps
    dog: np.ndarray  # DoG feature
    dog4: np.ndarray  # (nsim, 4) [clearance, com height, trunk, progress] terms, sum == dog
    cost: np.ndarray  # walking cost (fall: 100 - distance; walk: sum (V_TARGET - progress)^2)
    mean_speed: np.ndarray  # distance / duration, m/s (0 if duration is 0)

    @property
    def walked(self) -> np.ndarray:
        """(nsim,) bool, status == "walked" (survived, no fall, no divergence)."""
        return self.status == STATUS_WALKED

    @property
    def below_cost_threshold(self) -> np.ndarray:
        """(nsim,) bool, cost < WALK_COST_THRESHOLD."""
        return self.cost < WALK_COST_THRESHOLD

    def to_records(self) -> list[dict[str, Any]]:
        """One plain-Python dict per episode (dog4 as a list of 4 floats)."""
        return [
            {
                "status": str(self.status[i]),
                "distance_m": float(self.distance_m[i]),
                "duration_s": float(self.duration_s[i]),
                "n_steps": int(self.n_steps[i]),
                "dog": float(self.dog[i]),
                "dog4": [float(v) for v in self.dog4[i]],
                "cost": float(self.cost[i]),
                "mean_speed": float(self.mean_speed[i]),
            }
            for i in range(len(self.status))
        ]


# --- helpers -----------------------------------------------------------------


def _segment_reduce(ufunc: np.ufunc, x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``ufunc.reduce(x[a_k:b_k])`` for every k (flat 1-D ``x``; requires a_k < b_k), in float64."""
    if a.size == 0:
        return np.zeros(0, dtype=np.float64)
    idx = np.empty(2 * a.size, dtype=np.intp)
    idx[0::2] = a
    idx[1::2] = b
    if idx.max() >= x.size:  # reduceat indices must be < len(x)
        x = np.concatenate([x, np.zeros(1, dtype=x.dtype)])
    # Odd-indexed results reduce the gaps between segments (may hold padding garbage): discarded.
    with np.errstate(invalid="ignore", over="ignore"):
        return ufunc.reduceat(x, idx, dtype=np.float64)[0::2]


def effective_n_valid(signals: GaitSignals) -> tuple[np.ndarray, np.ndarray]:
    """Valid-sample counts after truncation at the first non-finite value.

    Returns ``(n_valid, nonfinite)``, both ``(nsim,)``: the count capped at T
    and at the first non-finite sample of any signal, and whether such a
    sample was found inside the nominal valid range.
    """
    nsim, T = signals.nsim, signals.n_samples
    nv = np.minimum(signals.n_valid, T)
    if nsim == 0 or T == 0:
        return nv.astype(np.int64), np.zeros(nsim, dtype=bool)
    bad = ~np.isfinite(signals.com_x)
    for name in ("com_z", "com_vx", "pitch"):
        bad |= ~np.isfinite(getattr(signals, name))
    bad |= ~np.isfinite(signals.foot_z).all(axis=-1)
    first_bad = np.where(bad.any(axis=1), bad.argmax(axis=1), T)
    nonfinite = first_bad < nv
    return np.minimum(nv, first_bad).astype(np.int64), nonfinite


def segment_steps(contact: np.ndarray, n_valid: np.ndarray) -> StepSegments:
    """Cut complete steps at double-stance onsets.

    contact: (nsim, T, 2) bool; n_valid: (nsim,) valid samples per episode.
    A step is ``[onset_i, onset_{i+1})`` with both onsets valid.
    """
    contact = np.asarray(contact, dtype=bool)
    nsim, T = contact.shape[:2]
    nv = np.clip(np.asarray(n_valid, dtype=np.int64), 0, T)
    valid = np.arange(T)[None, :] < nv[:, None]
    ds = contact[..., 0] & contact[..., 1] & valid
    onset = ds.copy()
    onset[:, 1:] &= ~ds[:, :-1]
    flat = np.flatnonzero(onset)
    sim = flat // T if T else flat
    same = sim[:-1] == sim[1:]
    s_sim = sim[:-1][same]
    start = flat[:-1][same] - s_sim * T
    stop = flat[1:][same] - s_sim * T
    return StepSegments(
        sim=s_sim.astype(np.int64), start=start.astype(np.int64), stop=stop.astype(np.int64), nsim=nsim, n_samples=T
    )


def step_features(signals: GaitSignals) -> StepFeatures:
    """Segment the batch into steps and measure clearance, CoM/trunk change and progress per step."""
    nv, nonfinite = effective_n_valid(signals)
    steps = segment_steps(signals.contact, nv)
    T = signals.n_samples
    off = steps.sim * T
    s = off + steps.start
    e = off + steps.stop
    length = steps.length
    w = np.minimum(window_samples(signals.dt), length)

    fz = signals.foot_z
    with np.errstate(invalid="ignore", over="ignore"):
        dfoot = np.abs(fz[..., 0] - fz[..., 1]).reshape(-1)
    clearance = _segment_reduce(np.maximum, dfoot, s, e)

    def window_change(x: np.ndarray) -> np.ndarray:
        flat = x.reshape(-1)
        head = _segment_reduce(np.add, flat, s, s + w) / np.maximum(w, 1)
        tail = _segment_reduce(np.add, flat, e - w, e) / np.maximum(w, 1)
        return np.abs(head - tail)

    com_dz = window_change(signals.com_z)
    pitch_d = window_change(signals.pitch)
    progress = _segment_reduce(np.add, signals.com_vx.reshape(-1), s, e) / np.maximum(length, 1)
    return StepFeatures(
        steps=steps,
        clearance_m=clearance,
        com_dz_m=com_dz,
        pitch_d_rad=pitch_d,
        progress=progress,
        long_enough=length >= min_step_samples(signals.dt),
        n_valid=nv,
        nonfinite=nonfinite,
    )


def _t_end(signals: GaitSignals, nv: np.ndarray) -> np.ndarray:
    return np.minimum(nv * signals.dt, signals.duration_s)


def _survived(signals: GaitSignals, nv: np.ndarray) -> np.ndarray:
    return nv * signals.dt >= signals.duration_s - 0.5 * signals.dt


def _diverged(signals: GaitSignals, feats: StepFeatures) -> np.ndarray:
    return signals.diverged | feats.nonfinite


def _distance(signals: GaitSignals, nv: np.ndarray) -> np.ndarray:
    nsim = signals.nsim
    out = np.zeros(nsim, dtype=np.float64)
    has = nv > 0
    rows = np.flatnonzero(has)
    x = signals.com_x
    if rows.size == 0:
        return out
    out[rows] = x[rows, nv[rows] - 1].astype(np.float64) - x[rows, 0].astype(np.float64)
    return out


def dog_features(signals: GaitSignals, features: StepFeatures | None = None) -> tuple[np.ndarray, np.ndarray]:
    """DoG per episode.

    Returns ``(dog, dog4)``: ``dog`` (nsim,) and ``dog4`` (nsim, 4) =
    (t_end / T) * [sum clearance, sum CoM height kept, sum trunk kept, sum
    progress (m/s)], with ``dog4.sum(-1) == dog``.  For diverged episodes
    ``dog`` is clipped to >= DOG_FLOOR and the progress term absorbs the clip.
    """
    f = step_features(signals) if features is None else features
    nsim = signals.nsim
    sim = f.steps.sim
    terms = (
        np.stack(
            [
                np.bincount(sim, weights=f.clearance_ok.astype(np.float64), minlength=nsim),
                np.bincount(sim, weights=f.height_ok.astype(np.float64), minlength=nsim),
                np.bincount(sim, weights=f.trunk_ok.astype(np.float64), minlength=nsim),
                np.bincount(sim, weights=f.progress, minlength=nsim),
            ],
            axis=-1,
        )
        if nsim
        else np.zeros((0, 4))
    )
    scale = _t_end(signals, f.n_valid) / signals.duration_s
    with np.errstate(invalid="ignore", over="ignore"):
        dog4 = terms * scale[:, None]
        dog = dog4.sum(-1)
    clip = _diverged(signals, f) & ~(dog >= DOG_FLOOR)  # also catches NaN
    if np.any(clip):
        dog4[clip, 3] = DOG_FLOOR - dog4[clip, :3].sum(-1)
        dog[clip] = DOG_FLOOR
    return dog, dog4


def walking_cost(signals: GaitSignals, features: StepFeatures | None = None) -> np.ndarray:
    """(nsim,) walking cost.

    Fall (fell, diverged, or ended before ``duration_s``): ``FALL_COST_BASE -
    distance_m``.  Walk: ``sum_i (V_TARGET - progress_i)^2`` over all complete
    steps (short ones included).
    """
    f = step_features(signals) if features is None else features
    nsim = signals.nsim
    with np.errstate(invalid="ignore", over="ignore"):
        walk = np.bincount(f.steps.sim, weights=(V_TARGET - f.progress) ** 2, minlength=nsim)
    fall = FALL_COST_BASE - _distance(signals, f.n_valid)
    walked = _walked(signals, f)
    return np.where(walked, walk, fall)


def _walked(signals: GaitSignals, f: StepFeatures) -> np.ndarray:
    return ~signals.fell & ~_diverged(signals, f) & _survived(signals, f.n_valid)


def evaluate(signals: GaitSignals) -> GaitOutcome:
    """Full per-episode outcome (status, distance, duration, steps, DoG, cost, speed)."""
    f = step_features(signals)
    dog, dog4 = dog_features(signals, f)
    cost = walking_cost(signals, f)
    diverged = _diverged(signals, f)
    walked = _walked(signals, f)
    status = np.where(diverged, STATUS_DIVERGED, np.where(walked, STATUS_WALKED, STATUS_FELL))
    status = status.astype(f"<U{max(len(STATUS_WALKED), len(STATUS_FELL), len(STATUS_DIVERGED))}")
    distance = _distance(signals, f.n_valid)
    duration = _t_end(signals, f.n_valid)
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.where(duration > 0, distance / np.where(duration > 0, duration, 1.0), 0.0)
    return GaitOutcome(
        status=status,
        distance_m=distance,
        duration_s=duration,
        n_steps=f.steps.counts(),
        dog=dog,
        dog4=dog4,
        cost=cost,
        mean_speed=speed,
    )
