"""The reference's published 5-D landscape, and how far a dogbo level is from it.

``assets/reference/atrias_5d.npz`` holds data published with the method's reference code (the
public MATLAB/Simulink repository of the method's first author, ``akshararai/BO_For_ATRIAS``):
its 20,000-point 5-D Sobol grid in the unit cube of the 5-D box (``xgrid`` of ``grid_5d.mat``),
the box (``xLimitLow5d.mat``, ``xLimitHigh5d.mat``) and the DoG of every grid point simulated 5 s
on its most detailed ATRIAS model (``scores_1d`` of ``atrias_originalscore_1_5d.mat``).

:func:`compare_landscape` simulates ``n`` of those exact points on a dogbo level (5 s,
unperturbed) and measures how the two landscapes agree: share walking (DoG > 10), Cohen's κ of the
walking labels, the AUROC of dogbo's DoG for the reference's walkers, the Spearman correlation,
and the walking share in six equal bins of ``T_step`` and of ``k_placement``.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
from scipy.stats import rankdata, spearmanr

from dogbo.sim import rollout
from dogbo.sim.controllers import registry
from dogbo.sim.robot import asset_path

WALKING_DOG = 10.0
REFERENCE_FILE = "reference/atrias_5d.npz"
N_BINS = 6


@dataclasses.dataclass(frozen=True)
class ReferenceMap:
    """The reference's 5-D map: ``unit_grid`` ``20000 x 5`` in the box's unit cube, ``dog`` ``(20000,)``."""

    unit_grid: np.ndarray
    dog: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


@cache
def reference_map() -> ReferenceMap:
    """The shipped reference map (checked against dogbo's 5-D box)."""
    with np.load(asset_path(REFERENCE_FILE)) as z:
        ref = ReferenceMap(z["unit_grid"], z["dog"], z["lower"], z["upper"])
    lo, hi = registry.space("5d").bounds
    if not (np.allclose(ref.lower, lo) and np.allclose(ref.upper, hi)):
        raise RuntimeError(f"the reference's 5-D box {ref.lower}..{ref.upper} is not dogbo's {lo}..{hi}")
    return ref


def _auroc(score: np.ndarray, positive: np.ndarray) -> float:
    npos, nneg = int(positive.sum()), int((~positive).sum())
    if npos == 0 or nneg == 0:
        return float("nan")
    rk = rankdata(score)
    return float((rk[positive].sum() - npos * (npos + 1) / 2) / (npos * nneg))


def _kappa(a: np.ndarray, b: np.ndarray) -> float:
    agree = float((a == b).mean())
    chance = a.mean() * b.mean() + (1 - a.mean()) * (1 - b.mean())
    return float((agree - chance) / (1 - chance)) if chance < 1 else float("nan")


def _bin_shares(walk: np.ndarray, bins: np.ndarray) -> list[float]:
    nan = float("nan")
    return [round(float(walk[bins == i].mean()), 3) if (bins == i).any() else nan for i in range(1, N_BINS + 1)]


def compare_landscape(level: str = "hardware", n: int = 2000, seed: int = 0, nthread: int = 2) -> dict:
    """Simulate ``n`` reference grid points on ``level`` and compare the landscapes.

    The points are ``numpy.random.default_rng(seed).choice(20000, n, replace=False)`` of the
    reference grid. Returns a JSON-ready dict: ``n``, ``level``, ``walk_frac_ref``,
    ``walk_frac_ours``, ``agreement``, ``cohen_kappa``, ``auroc_ours_for_ref_walkers``,
    ``spearman``, and ``{t_step,k_placement}_bins_{ref,ours}`` (walking share per sixth of the
    parameter's range).
    """
    ref_map = reference_map()
    total = ref_map.dog.shape[0]
    if not 2 <= int(n) <= total:
        raise ValueError(f"n must be between 2 and {total} reference points; got {n}")
    pick = np.random.default_rng(seed).choice(total, int(n), replace=False)
    u, ref = ref_map.unit_grid[pick], ref_map.dog[pick]
    x = registry.space("5d").from_unit(u)
    r = rollout.simulate(level, "5d", x, duration_s=rollout.MAP_EPISODE_S, seeds=range(len(x)), nthread=nthread)
    ours = np.asarray(r.outcome.dog, dtype=np.float64)
    rw, ow = ref > WALKING_DOG, ours > WALKING_DOG
    rho = spearmanr(ours, ref)[0] if np.ptp(ours) > 0 else float("nan")
    out = {
        "n": int(n),
        "level": level,
        "walk_frac_ref": round(float(rw.mean()), 4),
        "walk_frac_ours": round(float(ow.mean()), 4),
        "agreement": round(float((rw == ow).mean()), 4),
        "cohen_kappa": round(_kappa(rw, ow), 4),
        "auroc_ours_for_ref_walkers": round(_auroc(ours, rw), 4),
        "spearman": round(float(rho), 4),
    }
    edges = np.linspace(0, 1, N_BINS + 1)
    names = registry.space("5d").free
    for name in ("t_step_s", "k_placement"):
        col = names.index(name)
        b = np.clip(np.digitize(u[:, col], edges), 1, N_BINS)
        key = name.removesuffix("_s")
        out[f"{key}_bins_ref"] = _bin_shares(rw, b)
        out[f"{key}_bins_ours"] = _bin_shares(ow, b)
    return out


def format_table(result: dict) -> str:
    """The comparison as a Markdown table, reference beside dogbo."""
    pct = lambda v: " / ".join(f"{100 * x:.0f}" for x in v)  # noqa: E731
    r = result
    rows = [
        ("share with DoG > 10", f"{100 * r['walk_frac_ref']:.1f} %", f"{100 * r['walk_frac_ours']:.1f} %"),
        ("walking share by sixths of T_step (0.1 → 0.7 s), %", pct(r["t_step_bins_ref"]), pct(r["t_step_bins_ours"])),
        ("walking share by sixths of k_placement, %", pct(r["k_placement_bins_ref"]), pct(r["k_placement_bins_ours"])),
        ("agreement of the walking labels (Cohen's κ)", "–", f"{result['cohen_kappa']:.2f}"),
        ("AUROC of dogbo's DoG for the reference's walkers", "–", f"{result['auroc_ours_for_ref_walkers']:.3f}"),
        ("Spearman of the two DoG maps", "–", f"{result['spearman']:.2f}"),
    ]
    head = f"| {result['n']} reference points, 5 s, `{result['level']}` | reference | dogbo |\n|---|---|---|\n"
    return head + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows)
