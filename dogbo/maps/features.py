"""Feature maps ("big simulation"): DoG, cost and status of a controller on a Sobol grid.

A map is the table BO looks its features up in (SPEC §6): ``N`` scrambled Sobol points of the
controller's unit cube, each simulated once for ``episode_s`` seconds on one fidelity level from the
common start state, with its DoG feature, DoG 4-vector, walking cost and status.

Maps are cached by content: :meth:`MapSpec.key` hashes everything declared to determine the numbers
(the spec, the compiled model of the level, the controller's parameter box, the simulator's and the
controller's version constants, the MuJoCo version; :mod:`dogbo.maps.store`), so a changed model or
simulator never reuses a stale map.
:func:`build_map` simulates in shards written one by one, so a killed build resumes where it
stopped. Layout of ``cache_dir/<key>/``::

    shard_00000.npz ...   one per ``shard_size`` grid rows (kept after assembly; small)
    meta.json             spec, key, fingerprint, timings, walking fraction
    map.parquet           the assembled map, written last: its presence means "complete"

This module knows nothing of GPs or torch.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import datetime as _dt
import hashlib
import json
import logging
import math
import multiprocessing
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.stats import qmc
from tqdm.auto import tqdm

from dogbo.maps import store
from dogbo.sim import gait, rollout
from dogbo.sim import robot as _robot
from dogbo.sim.controllers import registry

log = logging.getLogger("dogbo.maps.features")

MAP_FORMAT = 1  # layout of shards, parquet and meta; part of the key
MAP_FILE = "map.parquet"
META_FILE = "meta.json"
_PARQUET_META_KEY = b"dogbo.map"


def sobol_grid(dim: int, n: int, seed: int = 0) -> np.ndarray:
    """``n x dim`` scrambled Sobol points of the unit cube (float64)."""
    with warnings.catch_warnings():
        # n is rarely a power of 2 (20,000, 100,000): the balance warning is expected
        warnings.filterwarnings("ignore", message=".*balance properties.*", category=UserWarning)
        return qmc.Sobol(d=dim, scramble=True, seed=seed).random(n).astype(np.float64)


# --- the spec ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MapSpec:
    """What a feature map is of. Everything else that determines it is in :meth:`fingerprint`.

    ``shard_size`` and ``nthread`` of :func:`build_map` are not part of it: a simulation's result
    does not depend on the batch it runs in, nor on the thread count (tested).
    """

    controller: str
    level: str
    grid_size: int
    episode_s: float = rollout.MAP_EPISODE_S
    seed: int = 0  # Sobol scramble seed

    def __post_init__(self) -> None:
        registry.space(self.controller)  # ValueError naming the implemented controllers
        _robot.check_level(self.level)
        for name in ("grid_size", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not float(v).is_integer():
                raise ValueError(f"MapSpec.{name} must be an integer; got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.grid_size < 1:
            raise ValueError(f"MapSpec.grid_size must be >= 1; got {self.grid_size}")
        if self.seed < 0:
            raise ValueError(f"MapSpec.seed must be >= 0; got {self.seed}")
        episode_s = float(self.episode_s)
        if not math.isfinite(episode_s) or episode_s <= 0:
            raise ValueError(f"MapSpec.episode_s must be positive; got {self.episode_s!r}")
        object.__setattr__(self, "episode_s", episode_s)  # 5 and 5.0 give the same key

    @property
    def space(self):
        return registry.space(self.controller)

    @property
    def dim(self) -> int:
        return self.space.dim

    def grid(self) -> np.ndarray:
        """The map's points on the unit cube, ``grid_size x dim`` float64."""
        return sobol_grid(self.dim, self.grid_size, self.seed)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MapSpec:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def fingerprint(self) -> dict[str, Any]:
        """Everything hashed into :meth:`key`, as plain JSON data."""
        return {
            "format": MAP_FORMAT,
            "spec": self.to_dict(),
            **store.simulation_fingerprint(self.controller, self.level),
        }

    def key(self) -> str:
        """Content hash (first 16 hex digits of a sha256) of :meth:`fingerprint`."""
        return store.key_of(self.fingerprint())

    def describe(self) -> str:
        return (
            f"{self.controller} on {self.level}, {self.grid_size} points, "
            f"{self.episode_s:g} s episodes, Sobol seed {self.seed}"
        )


# --- the data ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class FeatureMapData:
    """A feature map in memory; validated on construction.

    ``grid`` is on the unit cube (``N x d`` float64, BO's space); :meth:`x` maps it to physical
    units. ``status`` is ``walked | fell | diverged``; ``fall_reason`` as :func:`rollout.simulate`.
    """

    grid: np.ndarray
    dog: np.ndarray
    dog4: np.ndarray
    cost: np.ndarray
    status: np.ndarray
    fall_reason: np.ndarray
    meta: dict[str, Any]
    path: Path | None = None  # where it was loaded from

    def __post_init__(self) -> None:
        where = f" in {self.path}" if self.path is not None else ""
        grid = np.asarray(self.grid, dtype=np.float64)
        if grid.ndim != 2 or grid.shape[0] < 1:
            raise ValueError(f"map grid must be N x d with N >= 1; got shape {grid.shape}{where}")
        n = grid.shape[0]
        cols = {"dog": (n,), "dog4": (n, 4), "cost": (n,)}
        arrays = {}
        for name, shape in cols.items():
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"map column {name!r} has shape {a.shape}, expected {shape}{where}")
            arrays[name] = a
        status = np.asarray(self.status).astype(str)
        fall_reason = np.asarray(self.fall_reason).astype(str)
        for name, a in (("status", status), ("fall_reason", fall_reason)):
            if a.shape != (n,):
                raise ValueError(f"map column {name!r} has shape {a.shape}, expected {(n,)}{where}")
        store.check_finite("dog", arrays["dog"], where)
        store.check_finite("cost", arrays["cost"], where)
        for k in range(4):
            store.check_finite(f"dog4_{k}", arrays["dog4"][:, k], where)
        for k in range(grid.shape[1]):
            col = grid[:, k]
            store.check_finite(f"u_{k}", col, where)
            if col.min() < 0 or col.max() > 1:
                raise ValueError(f"map column 'u_{k}' leaves the unit cube [0, 1]{where}")
        bad = ~np.isin(status, store.STATUSES)
        if bad.any():
            raise ValueError(
                f"map column 'status' has unknown value {str(status[bad][0])!r} "
                f"(allowed: {', '.join(store.STATUSES)}){where}"
            )
        if not isinstance(self.meta, dict) or "spec" not in self.meta:
            raise ValueError(f"map meta data lacks its spec{where}")
        spec = self.meta["spec"]
        for name in ("controller", "level", "grid_size"):
            if name not in spec:
                raise ValueError(f"map meta data lacks spec.{name}{where}")
        if int(spec["grid_size"]) != n:
            raise ValueError(f"map has {n} rows but its meta data says grid_size={spec['grid_size']}{where}")
        # normalised dtypes; left writable (torch.as_tensor warns on read-only arrays)
        for name, a in (("grid", grid), *arrays.items(), ("status", status), ("fall_reason", fall_reason)):
            object.__setattr__(self, name, a)

    # --- views
    def __len__(self) -> int:
        return self.grid.shape[0]

    @property
    def dim(self) -> int:
        return self.grid.shape[1]

    @property
    def controller(self) -> str:
        return str(self.meta["spec"]["controller"])

    @property
    def level(self) -> str:
        return str(self.meta["spec"]["level"])

    @property
    def key(self) -> str | None:
        return self.meta.get("key")

    @property
    def spec(self) -> MapSpec:
        return MapSpec.from_dict(self.meta["spec"])

    @property
    def walked(self) -> np.ndarray:
        return self.status == gait.STATUS_WALKED

    @property
    def walking_fraction(self) -> float:
        return float(self.walked.mean())

    def x(self) -> np.ndarray:
        """The grid in physical units of the controller's free parameters."""
        return registry.space(self.controller).from_unit(self.grid)

    def check_for(self, controller: str, grid_size: int | None = None) -> FeatureMapData:
        """Raise ``ValueError`` unless this map is of ``controller`` (and has ``grid_size`` rows)."""
        space = registry.space(controller)
        where = f" ({self.path})" if self.path is not None else ""
        if self.controller != controller:
            raise ValueError(
                f"this feature map is of the {self.controller!r} controller, not "
                f"{controller!r}{where}; build one with `dogbo-map controller={controller}`"
            )
        if self.dim != space.dim:
            raise ValueError(
                f"this feature map has {self.dim} grid dimensions but the {controller} "
                f"controller has {space.dim} ({', '.join(space.free)}){where}"
            )
        if grid_size is not None and len(self) != int(grid_size):
            raise ValueError(
                f"this feature map has {len(self)} points, not {grid_size}{where}; "
                f"build one with `dogbo-map controller={controller} grid_size={grid_size}`"
            )
        return self

    def grid_sha256(self) -> str:
        """sha256 of the grid's float64 bytes: what a compact export checks its regenerated grid by."""
        return _grid_sha256(self.grid)

    def to_frame(self, grid: bool = True) -> pd.DataFrame:
        """The map as a table: ``u_0..u_(d-1)`` (unless ``grid=False``), ``dog``, ``dog4_0..3``,
        ``cost``, ``status``, ``fall_reason``."""
        cols: dict[str, Any] = {f"u_{k}": self.grid[:, k] for k in range(self.dim)} if grid else {}
        cols["dog"] = self.dog
        cols.update({f"dog4_{k}": self.dog4[:, k] for k in range(4)})
        cols["cost"] = self.cost
        cols["status"] = pd.Categorical(self.status, categories=list(store.STATUSES))
        cols["fall_reason"] = pd.Categorical(self.fall_reason)
        return pd.DataFrame(cols)

    @classmethod
    def from_frame(cls, df: pd.DataFrame, meta: dict[str, Any], path: Path | None = None) -> FeatureMapData:
        """A map from its table. A table without grid columns (a compact export) gets the Sobol grid
        of its spec back, checked against the ``grid_sha256`` of its meta data."""
        where = f" in {path}" if path is not None else ""
        ucols = sorted((c for c in df.columns if c.startswith("u_")), key=lambda c: int(c[2:]))
        if ucols and ucols != [f"u_{k}" for k in range(len(ucols))]:
            raise ValueError(f"map grid columns must be u_0..u_(d-1); got {ucols}{where}")
        if ucols:
            grid = df[ucols].to_numpy(np.float64)
        else:
            grid = _regenerated_grid(meta, len(df), where)
        need = ["dog", *(f"dog4_{k}" for k in range(4)), "cost", "status"]
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise ValueError(f"map lacks column(s) {', '.join(missing)}{where}")
        fall = df["fall_reason"].astype(str).to_numpy() if "fall_reason" in df.columns else np.full(len(df), "")
        return cls(
            grid=grid,
            dog=df["dog"].to_numpy(np.float64),
            dog4=df[[f"dog4_{k}" for k in range(4)]].to_numpy(np.float64),
            cost=df["cost"].to_numpy(np.float64),
            status=df["status"].astype(str).to_numpy(),
            fall_reason=fall,
            meta=meta,
            path=path,
        )


def _grid_sha256(grid: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(grid, dtype=np.float64).tobytes()).hexdigest()


def _regenerated_grid(meta: dict[str, Any], n: int, where: str) -> np.ndarray:
    """The Sobol grid of a compact map's spec, checked against the sha256 its export recorded."""
    try:
        spec = MapSpec.from_dict(meta["spec"])
    except (KeyError, TypeError, ValueError) as err:
        why = f"map has no grid columns u_0..u_(d-1) and no valid spec to regenerate them ({err}){where}"
        raise ValueError(why) from err
    expected = meta.get("grid_sha256")
    if expected is None:
        raise ValueError(f"map has no grid columns u_0..u_(d-1) and no grid_sha256 to check a regenerated grid{where}")
    if spec.grid_size != n:
        raise ValueError(f"map has {n} rows but its meta data says grid_size={spec.grid_size}{where}")
    grid = spec.grid()
    got = _grid_sha256(grid)
    if got != expected:
        raise ValueError(
            f"the Sobol grid regenerated from the map's spec ({spec.describe()}) differs from the one it was "
            f"built on (sha256 {got[:12]}… vs {expected[:12]}…; another scipy version?){where}: rebuild it with "
            f"`{rebuild_command(spec)}`"
        )
    return grid


# --- files ---------------------------------------------------------------------------------------


def _file_meta(data: FeatureMapData, grid: bool) -> dict[str, Any]:
    """The meta data a map file carries: without grid columns, the grid's sha256 instead."""
    meta = dict(data.meta)
    if not grid:
        meta["grid_sha256"] = data.grid_sha256()
        meta["columns"] = [c for c in meta.get("columns", []) if not c.startswith("u_")]
    return meta


def _write_parquet(data: FeatureMapData, path: Path, grid: bool = True) -> None:
    meta = _file_meta(data, grid)
    table = pa.Table.from_pandas(data.to_frame(grid=grid), preserve_index=False)
    schema_meta = dict(table.schema.metadata or {})
    schema_meta[_PARQUET_META_KEY] = json.dumps(meta, sort_keys=True).encode()
    table = table.replace_schema_metadata(schema_meta)
    store.atomic_write(path, lambda f: pq.write_table(table, f))


def load_map(path_or_dir: str | Path) -> FeatureMapData:
    """Load and validate a map: a ``cache_dir/<key>/`` directory or a ``.parquet`` file.

    The meta data comes from the sibling ``<stem>.json`` (exported maps) or ``meta.json`` (cache),
    else from the copy inside the parquet file; if both exist their keys must agree.
    """
    p = Path(path_or_dir)
    file = p / MAP_FILE if p.is_dir() else p
    if not file.is_file():
        raise FileNotFoundError(f"no feature map at {file}")
    table = pq.read_table(file)
    embedded = (table.schema.metadata or {}).get(_PARQUET_META_KEY)
    embedded_meta = json.loads(embedded) if embedded is not None else None
    meta = None
    for cand in (file.with_suffix(".json"), file.parent / META_FILE):
        if cand.is_file():
            meta = json.loads(cand.read_text())
            if embedded_meta is not None and meta.get("key") != embedded_meta.get("key"):
                raise ValueError(
                    f"{cand} (key {meta.get('key')}) does not belong to {file} (key {embedded_meta.get('key')})"
                )
            break
    if meta is None:
        meta = embedded_meta
    if meta is None:
        raise ValueError(
            f"{file} has no meta data (no {file.with_suffix('.json').name} or {META_FILE} next to it, none inside)"
        )
    return FeatureMapData.from_frame(table.to_pandas(), meta, path=file)


def export_map(data: FeatureMapData, dest_dir: str | Path, name: str | None = None, grid: bool | None = None) -> Path:
    """Write ``dest_dir/<name>.parquet`` and ``<name>.json`` (default name ``<controller>_<level>``).

    ``dest_dir=assets/maps`` makes it a shipped map (:func:`shipped_map`). ``grid=None`` (default)
    leaves the grid columns out when the grid is its spec's Sobol grid (the 200,000-point 50-D
    map: 6.5 MB instead of about 90 MB); :func:`load_map` regenerates it and checks it by its sha256.
    Returns the parquet path.
    """
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    name = name or f"{data.controller}_{data.level}"
    if grid is None:
        grid = not np.array_equal(data.grid, data.spec.grid())
    meta = _file_meta(data, grid)
    store.atomic_write(dest / f"{name}.json", lambda f: f.write(store.json_bytes(meta)))
    _write_parquet(data, dest / f"{name}.parquet", grid=grid)
    return dest / f"{name}.parquet"


def rebuild_command(spec: MapSpec, export: str | None = None) -> str:
    cmd = (
        f"dogbo-map controller={spec.controller} simulator={spec.level} grid_size={spec.grid_size} "
        f"episode_s={spec.episode_s:g} seed={spec.seed}"
    )
    return cmd + (f" export={export}" if export else "")


def stale_reasons(meta: dict[str, Any], spec: MapSpec | None = None) -> list[str]:
    """What changed between a map's stored fingerprint and today's (empty: it is current)."""
    spec = spec or MapSpec.from_dict(meta["spec"])
    out = store.stale_reasons(meta.get("fingerprint") or {}, spec.fingerprint())
    if not out and meta.get("key") != spec.key():
        out.append(f"the key ({meta.get('key')} -> {spec.key()})")
    return out


def shipped_map(
    controller: str, level: str, grid_size: int | None = None, maps_dir: str | Path | None = None
) -> FeatureMapData:
    """The map shipped as ``assets/maps/<controller>_<level>.parquet`` (+ ``.json``), checked.

    Raises ``FileNotFoundError`` if there is none and ``ValueError`` if it was built by other code,
    another model or MuJoCo version (its key differs from today's ``MapSpec(...).key()``): a stale
    map is never used; the message gives the ``dogbo-map`` command that rebuilds it.
    """
    registry.space(controller)
    _robot.check_level(level)
    name = f"{controller}_{level}.parquet"
    path = Path(maps_dir) / name if maps_dir is not None else store.shipped_path(name)
    if path is None or not path.is_file():
        hint = f"dogbo-map controller={controller} simulator={level} export=assets/maps"
        raise FileNotFoundError(f"no shipped feature map {store.SHIPPED_MAPS_DIR}/{name}; build it with `{hint}`")
    data = load_map(path)
    data.check_for(controller, grid_size)
    if data.level != level:
        raise ValueError(f"{path} is a map of level {data.level!r}, not {level!r}")
    spec = data.spec
    if data.key != spec.key():
        why = "; ".join(stale_reasons(data.meta, spec))
        raise ValueError(
            f"shipped feature map {path} is stale: {why or 'its key differs'} changed since it was "
            f"built (key {data.key}, now {spec.key()}). Rebuild it with "
            f"`{rebuild_command(spec, export=str(path.parent))}`"
        )
    return data


def map_for(spec: MapSpec, cache_dir: str | Path, nthread: int = 2, progress: bool = True) -> FeatureMapData:
    """The map of ``spec``: the cache's if ``cache_dir`` holds it, else the shipped one if it has
    ``spec``'s key and loads here, else simulated into ``cache_dir`` (:func:`build_map`)."""
    key = spec.key()
    if not (Path(cache_dir).expanduser() / key / MAP_FILE).is_file():
        shipped = store.shipped_of_key(f"{spec.controller}_{spec.level}.parquet", key, load_map, "feature map")
        if shipped is not None:
            return shipped
    return build_map(spec, cache_dir, nthread=nthread, progress=progress)


# --- building ------------------------------------------------------------------------------------


def shard_path(map_dir: Path, index: int) -> Path:
    return map_dir / f"shard_{index:05d}.npz"


def _read_shard(path: Path, start: int, stop: int, grid: np.ndarray) -> dict[str, np.ndarray] | None:
    """A shard's arrays if it holds exactly rows ``start:stop`` of this grid, else None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            s = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:  # truncated, foreign: redo
        log.warning("unreadable shard %s (%s): simulating it again", path.name, err)
        return None
    if (
        int(s.get("start", -1)) != start
        or int(s.get("stop", -1)) != stop
        or not np.array_equal(s.get("grid"), grid[start:stop])
    ):
        log.warning("shard %s holds other rows (another shard_size?): simulating it again", path.name)
        return None
    return s


def _simulate_shard(spec: MapSpec, rows: np.ndarray, start: int, stop: int, nthread: int) -> dict:
    """Simulate grid rows ``start:stop`` (``rows``, unit cube) into a shard's arrays."""
    x = spec.space.from_unit(rows)
    r = rollout.simulate(
        spec.level, spec.controller, x, duration_s=spec.episode_s, seeds=range(start, stop), nthread=nthread
    )
    o = r.outcome
    return {
        "start": np.int64(start),
        "stop": np.int64(stop),
        "grid": rows,
        "dog": np.asarray(o.dog, np.float64),
        "dog4": np.asarray(o.dog4, np.float64),
        "cost": np.asarray(o.cost, np.float64),
        "status": np.array([store.STATUSES.index(s) for s in o.status], np.int8),
        "fall_reason": np.asarray(r.fall_reason).astype(str),
        "sim_steps": np.int64(r.sim_steps),
        "wall_s": np.float64(r.wall_s),
    }


def _shards(spec: MapSpec, grid: np.ndarray, bounds: list[tuple[int, int]], ids: list[int], nthread: int, workers: int):
    """Yield ``(id, shard)`` as shards finish: in this process, or in ``workers`` processes."""
    if workers == 1 or len(bounds) <= 1:
        for i, (a, b) in zip(ids, bounds):
            yield i, _simulate_shard(spec, grid[a:b], a, b, nthread)
        return
    # spawn, not fork: the parent may hold threads (torch, MuJoCo's pool) that fork would copy
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(bounds)), mp_context=ctx) as pool:
        # each task carries only its own rows (the whole 200,000 x 50 grid would be pickled per shard)
        futures = {pool.submit(_simulate_shard, spec, grid[a:b], a, b, nthread): i for i, (a, b) in zip(ids, bounds)}
        try:
            for fut in concurrent.futures.as_completed(futures):
                yield futures[fut], fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def build_map(
    spec: MapSpec,
    cache_dir: str | Path,
    shard_size: int = 1000,
    nthread: int = 2,
    progress: bool = True,
    workers: int = 1,
) -> FeatureMapData:
    """Simulate (or load) the map of ``spec`` under ``cache_dir/<key>/``.

    If ``map.parquet`` exists for the key it is loaded without simulating. Otherwise the grid is
    simulated ``shard_size`` rows at a time (seeds = grid row indices), each shard written
    atomically and skipped if already there, so an interrupted build redoes only missing shards;
    then ``meta.json`` and ``map.parquet`` are written (atomically, the parquet last).

    ``workers`` > 1 simulates shards in that many processes, each with ``nthread`` MuJoCo threads
    (``workers=2, nthread=1`` on two cores keeps both busy while the numpy controller runs, which
    one process with two MuJoCo threads cannot). The values do not depend on it.
    """
    shard_size, nthread, workers = int(shard_size), int(nthread), int(workers)
    if shard_size < 1 or nthread < 1 or workers < 1:
        raise ValueError(f"shard_size, nthread and workers must be >= 1; got {shard_size}, {nthread}, {workers}")
    t0 = time.perf_counter()
    fingerprint = spec.fingerprint()
    key = spec.key()
    map_dir = Path(cache_dir).expanduser() / key
    if (map_dir / MAP_FILE).is_file():
        log.info("map %s (%s) is cached: %s", key, spec.describe(), map_dir / MAP_FILE)
        data = load_map(map_dir)
        if data.key != key:
            raise ValueError(f"{map_dir} holds a map with key {data.key}, not {key}: remove the directory")
        return data
    map_dir.mkdir(parents=True, exist_ok=True)
    grid = spec.grid()
    n = spec.grid_size
    bounds = [(s, min(s + shard_size, n)) for s in range(0, n, shard_size)]
    shards: list[dict | None] = [None] * len(bounds)
    for i, (a, b) in enumerate(bounds):
        if shard_path(map_dir, i).is_file():
            shards[i] = _read_shard(shard_path(map_dir, i), a, b, grid)
    done = sum(b - a for s, (a, b) in zip(shards, bounds) if s is not None)
    todo = [i for i, s in enumerate(shards) if s is None]
    log.info("map %s (%s): %d of %d shards to simulate in %s", key, spec.describe(), len(todo), len(bounds), map_dir)
    with tqdm(
        total=n,
        initial=done,
        unit="pt",
        desc=f"map {spec.controller}/{spec.level}",
        disable=not progress,
        smoothing=0.1,
    ) as bar:
        for i, s in _shards(spec, grid, [bounds[i] for i in todo], todo, nthread, workers):
            a, b = bounds[i]
            store.atomic_write(shard_path(map_dir, i), lambda f, s=s: np.savez(f, **s))
            shards[i] = s
            bar.update(b - a)
            bar.set_postfix(walk=f"{np.mean(s['status'] == 0):.0%}")
    cat = {k: np.concatenate([s[k] for s in shards]) for k in ("dog", "dog4", "cost", "status", "fall_reason")}
    status = np.array(store.STATUSES)[cat["status"]]
    walking = float(np.mean(status == gait.STATUS_WALKED))
    meta = {
        "format": MAP_FORMAT,
        "key": key,
        "spec": spec.to_dict(),
        "fingerprint": fingerprint,
        "dim": spec.dim,
        "free": list(spec.space.free),
        "columns": [
            *(f"u_{k}" for k in range(spec.dim)),
            "dog",
            *(f"dog4_{k}" for k in range(4)),
            "cost",
            "status",
            "fall_reason",
        ],
        "shard_size": shard_size,
        "nthread": nthread,
        "workers": workers,
        "shards": len(bounds),
        "shards_simulated_now": len(todo),
        "sim_steps": int(sum(int(s["sim_steps"]) for s in shards)),
        "sim_wall_s": float(sum(float(s["wall_s"]) for s in shards)),
        "wall_s": time.perf_counter() - t0,
        "walking_fraction": walking,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    data = FeatureMapData(
        grid=grid,
        dog=cat["dog"],
        dog4=cat["dog4"],
        cost=cat["cost"],
        status=status,
        fall_reason=cat["fall_reason"],
        meta=meta,
        path=map_dir / MAP_FILE,
    )
    store.atomic_write(map_dir / META_FILE, lambda f: f.write(store.json_bytes(meta)))
    _write_parquet(data, map_dir / MAP_FILE)
    log.info(
        "map %s: %d points in %.1f s (simulation %.1f s, %d steps), %.1f %% walk",
        key,
        n,
        meta["wall_s"],
        meta["sim_wall_s"],
        meta["sim_steps"],
        100 * walking,
    )
    return data
