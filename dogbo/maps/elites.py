"""MAP-Elites behaviour maps in simulation: the first half of Intelligent Trial and Error (IT&E).

MAP-Elites (Mouret & Clune 2015; Cully et al. 2015) fills a grid over behaviour-descriptor space
(:mod:`dogbo.sim.behaviour`) with the best controller found for each cell. Here every generation is one
batched simulation: ``init`` uniform random controllers first, then generations of ``batch_size``
offspring made by the iso+line variation of Vassiliades & Mouret (2018) from uniformly chosen
elites. An offspring enters its cell if the cell is empty or it walks at a lower cost (the
objective is −cost of a ``episode_s`` episode, the same 5 s cost the feature maps store); an
episode with no descriptor (fewer than two complete steps) enters no cell.

The archive and the variation operator are those of `pyribs <https://pyribs.org>`_
(``GridArchive``, ``IsoLineEmitter``). They fit the batched design as they are: ``ask`` gives a
whole generation, ``add`` takes a whole batch. pyribs' ``Scheduler`` is not used: it would hand
every offspring to the archive, and those without a descriptor must not enter.

Maps are cached by content like the feature maps (:mod:`dogbo.maps.store`): the key hashes the spec,
the model of the level, the controller's box, the simulator's, the controller's and this module's
version constants (:data:`ELITES_VERSION`, the descriptor included), and the MuJoCo and pyribs
versions. After every generation the archive, the variation operator's
random state and the history are written atomically to ``state.pkl``, so a killed build resumes
at the generation it was in and ends with the same map as an uninterrupted one. Layout of
``cache_dir/<key>/``::

    state.pkl        archive + generator state after the last finished generation
    meta.json        spec, key, fingerprint, history (coverage, best cost per generation), timings
    elites.parquet   one row per filled cell, written last: its presence means "complete"

This module knows nothing of GPs or torch.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import logging
import math
import pickle
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from dogbo.maps import store
from dogbo.sim import behaviour, rollout
from dogbo.sim import robot as _robot
from dogbo.sim.controllers import registry

log = logging.getLogger("dogbo.maps.elites")

ELITES_FORMAT = 1
ELITES_FILE = "elites.parquet"
META_FILE = "meta.json"
STATE_FILE = "state.pkl"
SHIPPED_PREFIX = "elites_"  # assets/maps/elites_<controller>_<level>.parquet
#: bump when a change of this module or of :mod:`dogbo.sim.behaviour` changes a behaviour map
ELITES_VERSION = 1


def _ribs_version() -> str:
    try:
        return metadata.version("ribs")
    except metadata.PackageNotFoundError:
        return "not installed"


@dataclasses.dataclass(frozen=True)
class EliteSpec:
    """What a behaviour map is of and how MAP-Elites searches for it.

    ``evaluations`` is the simulation budget (default 20,000 five-second episodes: the budget of
    the 5-D feature map); ``init`` of them are uniform random; ``iso_sigma`` / ``line_sigma`` are
    the iso+line variation's spreads on the unit cube.
    """

    controller: str
    level: str
    evaluations: int = 20_000
    init: int = 2_000
    batch_size: int = 500
    episode_s: float = rollout.MAP_EPISODE_S
    seed: int = 0
    ranges: tuple = behaviour.DEFAULT_RANGES
    bins: tuple = behaviour.DEFAULT_BINS
    iso_sigma: float = 0.01
    line_sigma: float = 0.2

    def __post_init__(self) -> None:
        registry.space(self.controller)
        _robot.check_level(self.level)
        for name in ("evaluations", "init", "batch_size", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not float(v).is_integer():
                raise ValueError(f"EliteSpec.{name} must be an integer; got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.batch_size < 1 or self.init < 1 or self.seed < 0:
            raise ValueError(
                f"EliteSpec needs batch_size >= 1, init >= 1, seed >= 0; got "
                f"{self.batch_size}, {self.init}, {self.seed}"
            )
        if self.evaluations < self.init:
            raise ValueError(f"EliteSpec.evaluations ({self.evaluations}) must be at least init ({self.init})")
        for name in ("episode_s", "iso_sigma", "line_sigma"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0 or (name == "episode_s" and v == 0):
                what = "positive" if name == "episode_s" else "non-negative"
                raise ValueError(f"EliteSpec.{name} must be a finite {what} number; got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        space = behaviour.DescriptorSpace(ranges=self.ranges, bins=self.bins)  # validates
        object.__setattr__(self, "ranges", space.ranges)
        object.__setattr__(self, "bins", space.bins)

    @property
    def space(self):
        return registry.space(self.controller)

    @property
    def descriptors(self) -> behaviour.DescriptorSpace:
        return behaviour.DescriptorSpace(ranges=self.ranges, bins=self.bins)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["ranges"] = [list(r) for r in self.ranges]
        d["bins"] = list(self.bins)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EliteSpec:
        names = {f.name for f in dataclasses.fields(cls)}
        d = {k: v for k, v in d.items() if k in names}
        if "ranges" in d:
            d["ranges"] = tuple(tuple(r) for r in d["ranges"])
        if "bins" in d:
            d["bins"] = tuple(d["bins"])
        return cls(**d)

    def fingerprint(self) -> dict[str, Any]:
        return {
            "format": ELITES_FORMAT,
            "spec": self.to_dict(),
            "descriptor": behaviour.NAMES,
            **store.simulation_fingerprint(self.controller, self.level),
            "elites_version": ELITES_VERSION,
            "ribs": _ribs_version(),
        }

    def key(self) -> str:
        return store.key_of(json.loads(json.dumps(self.fingerprint(), default=list)))

    def describe(self) -> str:
        return (
            f"MAP-Elites of {self.controller} on {self.level}, {self.evaluations} evaluations of "
            f"{self.episode_s:g} s, {self.descriptors.ncells} cells, seed {self.seed}"
        )


# --- the data ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class EliteMap:
    """A behaviour map in memory: one row per filled cell.

    cell: ``M`` flat cell index; grid: ``M x d`` elite controllers on the unit cube;
    descriptor: ``M x 3`` their behaviour descriptors in physical units (:mod:`dogbo.sim.behaviour`);
    cost: ``M`` simulated cost; dog: ``M`` DoG; status: ``M`` str; found_at: ``M`` evaluation index.
    """

    cell: np.ndarray
    grid: np.ndarray
    descriptor: np.ndarray
    cost: np.ndarray
    dog: np.ndarray
    status: np.ndarray
    found_at: np.ndarray
    meta: dict
    path: Path | None = None

    def __post_init__(self) -> None:
        m = len(self.cell)
        d = len(self.meta.get("free", [])) or (self.grid.shape[1] if self.grid.ndim == 2 else 0)
        shapes = {
            "grid": (m, d),
            "descriptor": (m, len(behaviour.NAMES)),
            "cost": (m,),
            "dog": (m,),
            "status": (m,),
            "found_at": (m,),
        }
        where = f" in {self.path}" if self.path else ""
        for name, shape in shapes.items():
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise ValueError(f"behaviour map column {name!r} has shape {a.shape}, expected {shape}{where}")
        for name in ("grid", "descriptor", "cost"):
            store.check_finite(name, np.asarray(getattr(self, name), float), where)
        if m and (self.grid.min() < 0 or self.grid.max() > 1):
            raise ValueError(f"behaviour map controllers must lie in the unit cube{where}")
        if len(np.unique(self.cell)) != m:
            raise ValueError(f"behaviour map has two elites in one cell{where}")

    def __len__(self) -> int:
        return len(self.cell)

    @property
    def controller(self) -> str:
        return self.meta["spec"]["controller"]

    @property
    def level(self) -> str:
        return self.meta["spec"]["level"]

    @property
    def key(self) -> str | None:
        return self.meta.get("key")

    @property
    def spec(self) -> EliteSpec:
        return EliteSpec.from_dict(self.meta["spec"])

    @property
    def descriptors(self) -> behaviour.DescriptorSpace:
        return behaviour.DescriptorSpace(
            ranges=tuple(tuple(r) for r in self.meta["spec"]["ranges"]), bins=tuple(self.meta["spec"]["bins"])
        )

    @property
    def coverage(self) -> float:
        return len(self) / self.descriptors.ncells

    def normalised_descriptor(self) -> np.ndarray:
        """``M x 3`` descriptors scaled to [0, 1] by the map's ranges (the space IT&E's GP is on)."""
        return self.descriptors.normalise(self.descriptor)

    def check_for(self, controller: str) -> EliteMap:
        """Raise unless this map is for ``controller`` and has at least two elites to choose from."""
        where = f" ({self.path})" if self.path else ""
        if self.controller != controller:
            raise ValueError(f"this behaviour map{where} is of controller {self.controller!r}, not {controller!r}")
        space = registry.space(controller)
        if self.grid.shape[1] != space.dim:
            raise ValueError(
                f"behaviour map{where} has {self.grid.shape[1]}-D controllers, "
                f"controller {controller!r} has {space.dim} parameters"
            )
        if len(self) == 0:
            raise ValueError(f"behaviour map{where} is empty: no simulated controller produced a gait descriptor")
        if len(self) == 1:
            raise ValueError(
                f"behaviour map{where} has a single filled cell: its descriptor ranges "
                f"{self.meta['spec']['ranges']} do not tell the gaits apart"
            )
        return self

    def to_frame(self) -> pd.DataFrame:
        cols: dict[str, Any] = {"cell": self.cell.astype(np.int64)}
        for j in range(self.grid.shape[1]):
            cols[f"u_{j}"] = self.grid[:, j]
        for j, name in enumerate(behaviour.NAMES):
            cols[f"desc_{name}"] = self.descriptor[:, j]
        cols.update(cost=self.cost, dog=self.dog, status=self.status.astype(str), found_at=self.found_at)
        return pd.DataFrame(cols)

    @classmethod
    def from_frame(cls, df: pd.DataFrame, meta: dict, path: Path | None = None) -> EliteMap:
        d = int(meta.get("dim", 0))
        need = [
            "cell",
            *(f"u_{j}" for j in range(d)),
            *(f"desc_{n}" for n in behaviour.NAMES),
            "cost",
            "dog",
            "status",
            "found_at",
        ]
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise ValueError(f"behaviour map{f' {path}' if path else ''} lacks columns {missing}")
        return cls(
            cell=df["cell"].to_numpy(np.int64),
            grid=df[[f"u_{j}" for j in range(d)]].to_numpy(float),
            descriptor=df[[f"desc_{n}" for n in behaviour.NAMES]].to_numpy(float),
            cost=df["cost"].to_numpy(float),
            dog=df["dog"].to_numpy(float),
            status=df["status"].to_numpy(str),
            found_at=df["found_at"].to_numpy(np.int64),
            meta=meta,
            path=path,
        )


def load_elites(path_or_dir: str | Path) -> EliteMap:
    """Load a behaviour map: a ``cache_dir/<key>/`` directory or an exported ``.parquet`` file
    with its ``.json`` meta data beside it."""
    p = Path(path_or_dir)
    file = p / ELITES_FILE if p.is_dir() else p
    if not file.is_file():
        raise FileNotFoundError(f"no behaviour map at {file}")
    meta_file = file.with_suffix(".json") if file.with_suffix(".json").is_file() else file.parent / META_FILE
    if not meta_file.is_file():
        raise ValueError(f"{file} has no meta data ({file.with_suffix('.json').name} or {META_FILE})")
    meta = json.loads(meta_file.read_text())
    if meta.get("kind") != "elites":
        raise ValueError(f"{meta_file} does not describe a behaviour (MAP-Elites) map")
    return EliteMap.from_frame(pd.read_parquet(file), meta, path=file)


def export_elites(data: EliteMap, dest_dir: str | Path, name: str | None = None) -> Path:
    """Write ``dest_dir/<name>.parquet`` + ``.json`` (default ``elites_<controller>_<level>``)."""
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    name = name or f"{SHIPPED_PREFIX}{data.controller}_{data.level}"
    store.atomic_write(dest / f"{name}.json", lambda f: f.write(store.json_bytes(data.meta)))
    store.atomic_write(dest / f"{name}.parquet", lambda f: data.to_frame().to_parquet(f, index=False))
    return dest / f"{name}.parquet"


def rebuild_command(spec: EliteSpec, export: str | None = None) -> str:
    cmd = (
        f"dogbo-elites controller={spec.controller} simulator={spec.level} "
        f"evaluations={spec.evaluations} seed={spec.seed}"
    )
    return cmd + (f" export={export}" if export else "")


def stale_reasons(meta: dict[str, Any], spec: EliteSpec | None = None) -> list[str]:
    """What changed between a map's stored fingerprint and today's (empty: it is current)."""
    spec = spec or EliteSpec.from_dict(meta["spec"])
    now = json.loads(json.dumps(spec.fingerprint(), default=list))
    return store.stale_reasons(meta.get("fingerprint") or {}, now)


def shipped_elites(controller: str, level: str, maps_dir: str | Path | None = None) -> EliteMap:
    """The behaviour map shipped as ``assets/maps/elites_<controller>_<level>.parquet``, checked
    for staleness like :func:`dogbo.maps.features.shipped_map`."""
    registry.space(controller)
    _robot.check_level(level)
    name = f"{SHIPPED_PREFIX}{controller}_{level}.parquet"
    path = Path(maps_dir) / name if maps_dir is not None else store.shipped_path(name)
    if path is None or not path.is_file():
        raise FileNotFoundError(
            f"no shipped behaviour map {store.SHIPPED_MAPS_DIR}/{name}; build it with "
            f"`dogbo-elites controller={controller} simulator={level} export=assets/maps`"
        )
    data = load_elites(path)
    if data.level != level:
        raise ValueError(f"{path} is a behaviour map of level {data.level!r}, not {level!r}")
    data.check_for(controller)
    spec = data.spec
    if data.key != spec.key():
        why = "; ".join(stale_reasons(data.meta, spec)) or "its key differs"
        raise ValueError(
            f"shipped behaviour map {path} is stale: {why} changed since it was built. "
            f"Rebuild it with `{rebuild_command(spec, export=str(path.parent))}`"
        )
    return data


# --- building ------------------------------------------------------------------------------------


def evaluate(spec: EliteSpec, u: np.ndarray, first_seed: int, nthread: int = 2) -> dict[str, np.ndarray]:
    """Simulate unit-cube controllers ``n x d`` on the spec's level: descriptor, validity, cost, DoG."""
    r = rollout.simulate(
        spec.level,
        spec.controller,
        spec.space.from_unit(u),
        duration_s=spec.episode_s,
        seeds=range(first_seed, first_seed + len(u)),
        nthread=nthread,
    )
    desc, valid = behaviour.describe(r.signals, r.outcome)
    return {
        "desc": desc,
        "valid": valid,
        "cost": np.asarray(r.outcome.cost, float),
        "dog": np.asarray(r.outcome.dog, float),
        "status": np.array([store.STATUSES.index(s) for s in r.outcome.status], np.int8),
    }


def _new_state(spec: EliteSpec) -> dict[str, Any]:
    from ribs.archives import GridArchive

    archive = GridArchive(
        solution_dim=spec.space.dim,
        dims=list(spec.bins),
        ranges=list(spec.ranges),
        seed=spec.seed,
        extra_fields={
            "cost": ((), np.float64),
            "dog": ((), np.float64),
            "status": ((), np.int8),
            "found_at": ((), np.int64),
        },
    )
    return {
        "key": spec.key(),
        "evaluations": 0,
        "generation": 0,
        "archive": archive,
        "emitter": None,
        "rng": np.random.default_rng(spec.seed),
        "history": [],
        "sim_wall_s": 0.0,
    }


def _offspring(spec: EliteSpec, state: dict[str, Any], n: int) -> np.ndarray:
    if state["evaluations"] < spec.init:
        return state["rng"].random((min(n, spec.init - state["evaluations"]), spec.space.dim))
    if state["emitter"] is None:
        from ribs.emitters import IsoLineEmitter

        state["emitter"] = IsoLineEmitter(
            state["archive"],
            iso_sigma=spec.iso_sigma,
            line_sigma=spec.line_sigma,
            bounds=[(0.0, 1.0)] * spec.space.dim,
            batch_size=spec.batch_size,
            x0=np.full(spec.space.dim, 0.5),
            seed=spec.seed + 1,
        )
    return np.clip(state["emitter"].ask()[:n], 0.0, 1.0)


def _save_state(path: Path, state: dict[str, Any]) -> None:
    store.atomic_write(path, lambda f: pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL))


def _load_state(path: Path, key: str) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as f:
            state = pickle.load(f)
    except Exception as err:  # truncated or from another pyribs: start over rather than trust it
        log.warning("unreadable MAP-Elites state %s (%s): starting again", path, err)
        return None
    if state.get("key") != key:
        log.warning("MAP-Elites state %s belongs to another spec: starting again", path)
        return None
    return state


def archive_table(archive) -> dict[str, np.ndarray]:
    """The filled cells of a pyribs archive, sorted by cell index."""
    d = archive.data()
    order = np.argsort(d["index"])
    return {k: np.asarray(v)[order] for k, v in d.items()}


def elites_for(spec: EliteSpec, cache_dir: str | Path, nthread: int = 2, progress: bool = True) -> EliteMap:
    """The behaviour map of ``spec``: the cache's if ``cache_dir`` holds it, else the shipped one
    (``assets/maps/elites_<controller>_<level>``) if it has ``spec``'s key and loads here, else run
    into ``cache_dir`` (:func:`build_elites`)."""
    key = spec.key()
    if not (Path(cache_dir).expanduser() / key / ELITES_FILE).is_file():
        name = f"{SHIPPED_PREFIX}{spec.controller}_{spec.level}.parquet"
        shipped = store.shipped_of_key(name, key, load_elites, "behaviour map")
        if shipped is not None:
            return shipped
    return build_elites(spec, cache_dir, nthread=nthread, progress=progress)


def build_elites(spec: EliteSpec, cache_dir: str | Path, nthread: int = 2, progress: bool = True) -> EliteMap:
    """Run (or resume, or load) MAP-Elites for ``spec`` under ``cache_dir/<key>/``.

    Raises ``ValueError`` after the first generation if no controller produced a descriptor or all
    of them fall into one cell (the descriptor ranges cannot tell the gaits apart).
    """
    t0 = time.perf_counter()
    key = spec.key()
    out_dir = Path(cache_dir).expanduser() / key
    if (out_dir / ELITES_FILE).is_file():
        log.info("behaviour map %s (%s) is cached: %s", key, spec.describe(), out_dir / ELITES_FILE)
        return load_elites(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    state = _load_state(out_dir / STATE_FILE, key) or _new_state(spec)
    archive = state["archive"]
    with tqdm(
        total=spec.evaluations,
        initial=state["evaluations"],
        unit="sim",
        disable=not progress,
        desc=f"MAP-Elites {spec.controller}/{spec.level}",
        smoothing=0.1,
    ) as bar:
        while state["evaluations"] < spec.evaluations:
            u = _offspring(spec, state, min(spec.batch_size, spec.evaluations - state["evaluations"]))
            t1 = time.perf_counter()
            res = evaluate(spec, u, state["evaluations"], nthread)
            state["sim_wall_s"] += time.perf_counter() - t1
            ok = res["valid"]
            if state["generation"] == 0:
                if not ok.any():
                    raise ValueError(
                        f"none of the {len(u)} initial controllers of {spec.describe()} "
                        f"made {behaviour.MIN_STEPS} complete steps: no gait to describe"
                    )
                behaviour.check_spread(spec.descriptors, res["desc"][ok], f"the initial {len(u)} controllers")
            found = state["evaluations"] + np.flatnonzero(ok)
            if ok.any():
                archive.add(
                    u[ok],
                    -res["cost"][ok],
                    res["desc"][ok],
                    cost=res["cost"][ok],
                    dog=res["dog"][ok],
                    status=res["status"][ok],
                    found_at=found,
                )
            state["evaluations"] += len(u)
            state["generation"] += 1
            stats = archive.stats
            state["history"].append(
                {
                    "generation": state["generation"],
                    "evaluations": state["evaluations"],
                    "filled": int(stats.num_elites),
                    "coverage": float(stats.coverage),
                    "best_cost": float(-stats.obj_max) if stats.num_elites else None,
                    "valid": int(ok.sum()),
                }
            )
            _save_state(out_dir / STATE_FILE, state)
            bar.update(len(u))
            bar.set_postfix(cells=int(stats.num_elites), best=f"{-stats.obj_max:.2f}")
    t = archive_table(archive)
    filled = len(t["index"])
    walking = float(np.mean(t["status"] == 0)) if filled else 0.0
    meta = {
        "kind": "elites",
        "format": ELITES_FORMAT,
        "key": key,
        "spec": spec.to_dict(),
        "fingerprint": json.loads(json.dumps(spec.fingerprint(), default=list)),
        "dim": spec.space.dim,
        "free": list(spec.space.free),
        "descriptor": spec.descriptors.to_dict(),
        "filled": filled,
        "cells": spec.descriptors.ncells,
        "coverage": filled / spec.descriptors.ncells,
        "walking_elites": walking,
        "history": state["history"],
        "sim_wall_s": state["sim_wall_s"],
        "wall_s": time.perf_counter() - t0,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    data = EliteMap(
        cell=t["index"].astype(np.int64),
        grid=t["solution"],
        descriptor=t["measures"],
        cost=t["cost"],
        dog=t["dog"],
        status=np.array(store.STATUSES)[t["status"]],
        found_at=t["found_at"],
        meta=meta,
        path=out_dir / ELITES_FILE,
    )
    store.atomic_write(out_dir / META_FILE, lambda f: f.write(store.json_bytes(meta)))
    store.atomic_write(out_dir / ELITES_FILE, lambda f: data.to_frame().to_parquet(f, index=False))
    log.info(
        "behaviour map %s: %d of %d cells filled (%.0f %% walk) in %.1f s",
        key,
        filled,
        spec.descriptors.ncells,
        100 * walking,
        meta["wall_s"],
    )
    return data
