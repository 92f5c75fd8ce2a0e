"""Per-trial journal of a setting's hardware evaluations: a killed setting resumes where it stopped.

The lockstep engine is deterministic for a given configuration (same seeds, same picks), so a
restarted setting proposes the same points again. :class:`TrialJournal` wraps the setting's
``evaluate``: each evaluated trial (the points, the run seeds and the outcome) is appended to a
file, written atomically; after a restart, a call whose points and seeds are bitwise those of the
journal's next entry returns the journalled outcome instead of simulating it again. The first call
that differs (the code or the configuration changed) drops the rest of the journal and evaluates
from there on. Only the hardware simulation is skipped: fits and acquisitions are recomputed, so
the resumed table equals an uninterrupted run's, except the timing columns.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
import torch

from dogbo.bo.engine import Evaluate
from dogbo.bo.methods.base import TrialResult

log = logging.getLogger("dogbo.results.journal")


class TrialJournal:
    """The evaluated trials of one setting, in ``path`` (a ``torch.save`` file).

    ``key`` names what the outcomes depend on (the setting and its map); a journal written under
    another key is ignored and replaced.
    """

    def __init__(self, path: str | os.PathLike, key: str):
        self.path, self.key = Path(path), key
        self.entries: list[dict] = []
        self.replayed = 0
        self._next = 0
        self._base_s, self._clock = 0.0, time.perf_counter()  # spent_s = _base_s + (now - _clock)
        if self.path.exists():
            try:
                stored = torch.load(self.path, weights_only=True)
            except Exception as err:  # unreadable: start afresh (the results are recomputed, not lost)
                log.warning("ignoring unreadable trial journal %s (%s)", self.path, err)
                return
            if not isinstance(stored, dict) or stored.get("key") != key:
                log.warning("ignoring trial journal %s: written for another setting or map", self.path)
                return
            self.entries = list(stored["entries"])

    def __len__(self) -> int:
        return len(self.entries)

    def spent_s(self) -> float:
        """Wall seconds the setting has cost so far: before the last replayed trial as journalled
        (by the earlier runs), since then on this run's clock."""
        return self._base_s + (time.perf_counter() - self._clock)

    def _write(self) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            torch.save({"key": self.key, "entries": self.entries}, fh)
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(self.path)

    def wrap(self, evaluate: Evaluate) -> Evaluate:
        """``evaluate`` with the journal: replays journalled trials, journals new ones."""

        def journalled(X: torch.Tensor, seeds: np.ndarray) -> TrialResult:
            k = self._next
            self._next += 1
            seeds = np.asarray(seeds)
            if k < len(self.entries):
                e = self.entries[k]
                if torch.equal(e["X"], X) and np.array_equal(e["seeds"].numpy(), seeds):
                    self.replayed += 1
                    if "spent_s" in e:  # journals written before it was kept: this run's clock only
                        self._base_s, self._clock = float(e["spent_s"]), time.perf_counter()
                    return TrialResult(
                        cost=e["cost"].clone(),
                        walked=e["walked"].clone(),
                        phi_hw=None if e["phi_hw"] is None else e["phi_hw"].clone(),
                    )
                log.warning(
                    "trial %d of %s differs from its journal: the journal's remaining %d trials are dropped",
                    k + 1,
                    self.path.name,
                    len(self.entries) - k,
                )
                del self.entries[k:]
            result = evaluate(X, seeds)
            self.entries.append(
                {
                    "X": X.detach().clone(),
                    "seeds": torch.as_tensor(seeds.copy()),
                    "cost": result.cost.detach().clone(),
                    "walked": result.walked.detach().clone(),
                    "phi_hw": None if result.phi_hw is None else result.phi_hw.detach().clone(),
                    "spent_s": self.spent_s(),
                }
            )
            self._write()
            return result

        return journalled

    def discard(self) -> None:
        """Remove the file (the setting's results are stored)."""
        self.path.unlink(missing_ok=True)
