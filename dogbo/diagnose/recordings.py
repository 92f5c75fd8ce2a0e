"""Recordings of a real system: loading, validation and the train / held-out split.

A recording is one trajectory in one CSV or Parquet file with the columns ``time`` (s, strictly
increasing, uniform step), ``qpos_0 … qpos_{nq-1}``, ``qvel_0 … qvel_{nv-1}`` and
``ctrl_0 … ctrl_{nu-1}`` in the model's own ordering, where ``ctrl`` is what the controller
commanded at that sample (held until the next sample).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd

MIN_SAMPLES = 50  # a recording needs at least this many samples
UNIFORM_RTOL = 1e-3  # allowed relative jitter of the time step


class RecordingError(ValueError):
    """A recording file that cannot be used; the message names the file and what is wrong."""


@dataclasses.dataclass
class Recording:
    """One trajectory: ``time (T,)``, ``qpos (T x nq)``, ``qvel (T x nv)``, ``ctrl (T x nu)``."""

    name: str
    time: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray

    @property
    def dt(self) -> float:
        """Recording step, s."""
        return float((self.time[-1] - self.time[0]) / (len(self.time) - 1))

    @property
    def duration_s(self) -> float:
        return float(self.time[-1] - self.time[0])

    def __len__(self) -> int:
        return len(self.time)

    def to_frame(self) -> pd.DataFrame:
        cols = {"time": self.time}
        for prefix, arr in (("qpos", self.qpos), ("qvel", self.qvel), ("ctrl", self.ctrl)):
            for i in range(arr.shape[1]):
                cols[f"{prefix}_{i}"] = arr[:, i]
        return pd.DataFrame(cols)


def expected_columns(model: mujoco.MjModel) -> list[str]:
    """The columns a recording of ``model`` must have, in order."""
    return (
        ["time"]
        + [f"qpos_{i}" for i in range(model.nq)]
        + [f"qvel_{i}" for i in range(model.nv)]
        + [f"ctrl_{i}" for i in range(model.nu)]
    )


def _read_frame(path: Path) -> pd.DataFrame:
    if not path.exists():
        raise RecordingError(f"{path}: no such recording file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".parquet":
            return pd.read_parquet(path)
        if suffix == ".csv":
            return pd.read_csv(path)
    except Exception as err:  # noqa: BLE001 - any reader failure is an unreadable file
        raise RecordingError(f"{path}: unreadable {suffix[1:]} file ({type(err).__name__}: {err})") from err
    raise RecordingError(f"{path}: unknown recording format {suffix!r}; allowed: .csv, .parquet")


def load_recording(path: str | os.PathLike, model: mujoco.MjModel) -> Recording:
    """Read and validate one recording of ``model``; raise :class:`RecordingError` if unusable."""
    path = Path(path)
    frame = _read_frame(path)
    want = expected_columns(model)
    have = [str(c) for c in frame.columns]
    missing = [c for c in want if c not in have]
    extra = [c for c in have if c not in want]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing column(s) {', '.join(missing[:6])}{' …' if len(missing) > 6 else ''}")
        if extra:
            parts.append(f"unexpected column(s) {', '.join(extra[:6])}{' …' if len(extra) > 6 else ''}")
        raise RecordingError(
            f"{path}: {'; '.join(parts)}; the model (nq={model.nq}, nv={model.nv}, "
            f"nu={model.nu}) expects time, qpos_0..qpos_{model.nq - 1}, "
            f"qvel_0..qvel_{model.nv - 1}, ctrl_0..ctrl_{model.nu - 1}"
        )
    for col in want:
        if not pd.api.types.is_numeric_dtype(frame[col]):
            raise RecordingError(f"{path}: column {col} is not numeric (dtype {frame[col].dtype})")
        values = frame[col].to_numpy(np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            raise RecordingError(
                f"{path}: column {col} has {int(bad.sum())} NaN/inf value(s), first at "
                f"row {int(np.argmax(bad))}; expected finite numbers"
            )
    if len(frame) < MIN_SAMPLES:
        raise RecordingError(f"{path}: {len(frame)} samples; a recording needs at least {MIN_SAMPLES}")
    t = frame["time"].to_numpy(np.float64)
    dt = np.diff(t)
    if (dt <= 0).any():
        row = int(np.argmax(dt <= 0)) + 1
        raise RecordingError(
            f"{path}: column time is not strictly increasing (row {row}: "
            f"{t[row - 1]!r} -> {t[row]!r}); expected strictly increasing seconds"
        )
    step = (t[-1] - t[0]) / (len(t) - 1)
    worst = float(np.max(np.abs(dt - step)) / step)
    if worst > UNIFORM_RTOL:
        row = int(np.argmax(np.abs(dt - step))) + 1
        raise RecordingError(
            f"{path}: column time is not uniformly sampled (step {dt[row - 1]:.6g} s at row "
            f"{row} vs mean {step:.6g} s, {100 * worst:.2g} % off; allowed "
            f"{100 * UNIFORM_RTOL:.2g} %)"
        )
    block = frame[want].to_numpy(np.float64)
    nq, nv = model.nq, model.nv
    return Recording(
        name=path.name,
        time=t,
        qpos=block[:, 1 : 1 + nq],
        qvel=block[:, 1 + nq : 1 + nq + nv],
        ctrl=block[:, 1 + nq + nv :],
    )


def load_recordings(paths: Sequence[str | os.PathLike], model: mujoco.MjModel) -> list[Recording]:
    """Load several recordings; they must share one recording step."""
    if not paths:
        raise RecordingError("no recordings given")
    recs = [load_recording(p, model) for p in paths]
    step = recs[0].dt
    for rec in recs[1:]:
        if abs(rec.dt - step) > UNIFORM_RTOL * step:
            raise RecordingError(
                f"{rec.name}: recording step {rec.dt:.6g} s differs from "
                f"{recs[0].name}'s {step:.6g} s; all recordings need the same step"
            )
    return recs


def write_recording(path: str | os.PathLike, rec: Recording) -> Path:
    """Write a recording as CSV or Parquet (by suffix), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        frame = rec.to_frame()
        if path.suffix.lower() == ".parquet":
            frame.to_parquet(tmp, index=False)
        else:
            frame.to_csv(tmp, index=False, float_format="%.10g")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def split_by_trajectory(recs: list[Recording], heldout_share: float = 0.34) -> tuple[list[Recording], list[Recording]]:
    """Split whole trajectories (never samples) into train and held-out sets.

    With one recording there is nothing to hold out: raise, asking for ``--heldout`` or more files.
    """
    if len(recs) < 2:
        raise RecordingError(
            f"only {len(recs)} recording: give at least two (split by trajectory) or "
            "pass held-out recordings explicitly"
        )
    nheld = max(1, int(round(heldout_share * len(recs))))
    nheld = min(nheld, len(recs) - 1)
    return recs[:-nheld], recs[-nheld:]
