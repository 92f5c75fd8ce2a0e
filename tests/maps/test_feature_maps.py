import dataclasses
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import qmc

import dogbo.sim
from dogbo.maps import features as maps
from dogbo.maps import store
from dogbo.sim import rollout
from dogbo.sim.controllers import reactive, registry

REPO = Path(__file__).resolve().parents[2]
TINY = maps.MapSpec("5d", "hardware", grid_size=24, episode_s=1.0)
SIMULATE = rollout.simulate


def same(a: maps.FeatureMapData, b: maps.FeatureMapData) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f)) for f in ("grid", "dog", "dog4", "cost", "status", "fall_reason")
    )


class CountingSimulate:
    """Stands in for rollout.simulate; records the seeds of each call; optionally dies on call ``kill_at``."""

    def __init__(self, kill_at: int | None = None):
        self.calls: list[list[int]] = []
        self.kill_at = kill_at

    def __call__(self, *args, seeds=None, **kwargs):
        if self.kill_at is not None and len(self.calls) == self.kill_at:
            raise KeyboardInterrupt("killed")
        self.calls.append(list(seeds))
        return SIMULATE(*args, seeds=seeds, **kwargs)


@pytest.fixture(scope="module")
def ref(tmp_path_factory) -> maps.FeatureMapData:
    return maps.build_map(TINY, tmp_path_factory.mktemp("ref"), shard_size=24, nthread=1, progress=False)


# --- key -----------------------------------------------------------------------------------------


def test_key_changes_with_every_spec_field():
    variants = [TINY] + [
        dataclasses.replace(TINY, **{k: v})
        for k, v in (("controller", "9d"), ("level", "no_boom"), ("grid_size", 25), ("episode_s", 2.0), ("seed", 1))
    ]
    keys = [v.key() for v in variants]
    assert len(set(keys)) == len(keys)
    assert all(len(k) == 16 and int(k, 16) >= 0 for k in keys)
    assert maps.MapSpec("5d", "hardware", 24, episode_s=1).key() == TINY.key()  # 1 == 1.0


def test_key_changes_with_versions_model_params_and_mujoco(monkeypatch):
    base = TINY.key()
    with monkeypatch.context() as m:
        m.setattr(dogbo.sim, "SIMULATOR_VERSION", dogbo.sim.SIMULATOR_VERSION + 1)
        assert TINY.key() != base
    with monkeypatch.context() as m:
        m.setattr(reactive, "VERSION", reactive.VERSION + 1)
        assert TINY.key() != base
    with monkeypatch.context() as m:
        m.setattr(store, "model_hash", lambda level: "0" * 64)
        assert TINY.key() != base
    with monkeypatch.context() as m:
        sp = registry.space("5d")
        m.setitem(registry.CONTROLLERS, "5d", dataclasses.replace(sp, upper=sp.upper * 1.01))
        assert TINY.key() != base
    with monkeypatch.context() as m:
        m.setattr(store.mujoco, "__version__", "0.0.0")
        assert TINY.key() != base
    assert TINY.key() == base


def test_a_controllers_version_enters_only_its_own_keys(monkeypatch):
    vnmc_key, base = maps.MapSpec("50d", "hardware", 4, episode_s=1.0).key(), TINY.key()
    monkeypatch.setattr(reactive, "VERSION", reactive.VERSION + 1)
    assert TINY.key() != base
    assert maps.MapSpec("50d", "hardware", 4, episode_s=1.0).key() == vnmc_key


def test_a_controller_without_a_declared_version_is_refused(monkeypatch):
    monkeypatch.delattr(reactive, "VERSION")
    with pytest.raises(RuntimeError, match="declares no integer VERSION"):
        TINY.key()


def test_key_is_stable_across_processes():
    code = "from dogbo.maps import features as maps; print(maps.MapSpec('5d', 'hardware', 24, episode_s=1.0).key())"
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO), "PYTHONHASHSEED": "123"},
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == TINY.key()


def test_bad_spec():
    with pytest.raises(ValueError, match="unknown controller '7d'; allowed: 5d, 9d, 50d"):
        maps.MapSpec("7d", "hardware", 10)
    with pytest.raises(ValueError, match="hardware"):
        maps.MapSpec("5d", "moon", 10)
    for kw in ({"grid_size": 0}, {"grid_size": 2.5}, {"episode_s": 0.0}, {"episode_s": float("nan")}, {"seed": -1}):
        with pytest.raises(ValueError, match="MapSpec"):
            maps.MapSpec(**{"controller": "5d", "level": "hardware", "grid_size": 10, **kw})


def test_grid_is_scrambled_sobol_on_the_unit_cube():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no power-of-2 warning escapes
        g = TINY.grid()
    assert g.shape == (24, 5) and g.dtype == np.float64
    assert g.min() >= 0 and g.max() < 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.array_equal(g, qmc.Sobol(5, scramble=True, seed=0).random(24))
    assert not np.array_equal(g, dataclasses.replace(TINY, seed=1).grid())


# --- building ------------------------------------------------------------------------------------


def test_build_writes_the_map_and_its_meta(ref):
    d = ref.path.parent
    assert d.name == TINY.key() and ref.key == TINY.key()
    assert sorted(p.name for p in d.iterdir()) == ["map.parquet", "meta.json", "shard_00000.npz"]
    df = pd.read_parquet(ref.path)
    assert list(df.columns[:11]) == [*(f"u_{k}" for k in range(5)), "dog", *(f"dog4_{k}" for k in range(4)), "cost"]
    assert "status" in df.columns and len(df) == 24
    meta = json.loads((d / "meta.json").read_text())
    assert meta["spec"] == TINY.to_dict() and meta["key"] == TINY.key()
    assert meta["fingerprint"]["simulator_version"] == dogbo.sim.SIMULATOR_VERSION
    assert meta["fingerprint"]["controller_version"] == reactive.VERSION
    assert meta["sim_steps"] > 0 and meta["wall_s"] > 0 and meta["created"]
    assert meta["walking_fraction"] == pytest.approx(ref.walked.mean())
    assert 0 < meta["walking_fraction"] < 1  # this grid has walkers and fallers
    # it is the simulation of the grid, seeds = row indices
    r = rollout.simulate("hardware", "5d", ref.x()[:3], duration_s=1.0, seeds=range(3), nthread=1)
    assert np.array_equal(r.outcome.dog, ref.dog[:3]) and np.array_equal(r.outcome.cost, ref.cost[:3])
    assert np.allclose(ref.dog4.sum(1), ref.dog)


def test_same_spec_same_map_whatever_the_shards_and_threads(ref, tmp_path, monkeypatch):
    other = maps.build_map(TINY, tmp_path, shard_size=5, nthread=2, progress=False)
    assert same(other, ref)
    assert len(list((tmp_path / TINY.key()).glob("shard_*.npz"))) == 5
    # a complete map is loaded, not simulated
    monkeypatch.setattr(rollout, "simulate", CountingSimulate(kill_at=0))
    again = maps.build_map(TINY, tmp_path, progress=False)
    assert same(again, ref) and again.meta["created"] == other.meta["created"]


def test_worker_processes_give_the_same_map(ref, tmp_path):
    """Shards simulated in two spawned processes: the same values, every shard written."""
    other = maps.build_map(TINY, tmp_path, shard_size=6, nthread=1, workers=2, progress=False)
    assert same(other, ref) and other.meta["workers"] == 2
    assert len(list((tmp_path / TINY.key()).glob("shard_*.npz"))) == 4
    with pytest.raises(ValueError, match="workers"):
        maps.build_map(TINY, tmp_path / "x", workers=0, progress=False)


def test_killed_build_resumes_missing_shards_only(ref, tmp_path, monkeypatch):
    killer = CountingSimulate(kill_at=2)
    monkeypatch.setattr(rollout, "simulate", killer)
    with pytest.raises(KeyboardInterrupt):
        maps.build_map(TINY, tmp_path, shard_size=7, nthread=1, progress=False)
    d = tmp_path / TINY.key()
    assert sorted(p.name for p in d.iterdir()) == ["shard_00000.npz", "shard_00001.npz"]  # no tmp files
    counter = CountingSimulate()
    monkeypatch.setattr(rollout, "simulate", counter)
    resumed = maps.build_map(TINY, tmp_path, shard_size=7, nthread=1, progress=False)
    assert counter.calls == [list(range(14, 21)), list(range(21, 24))]
    assert same(resumed, ref)
    assert resumed.meta["shards_simulated_now"] == 2 and resumed.meta["sim_steps"] == ref.meta["sim_steps"]
    # lose one shard and the map: only that shard is simulated again
    (d / "shard_00001.npz").unlink()
    (d / "map.parquet").unlink()
    counter.calls.clear()
    assert same(maps.build_map(TINY, tmp_path, shard_size=7, nthread=1, progress=False), ref)
    assert counter.calls == [list(range(7, 14))]
    # a truncated shard and shards of another shard size are simulated again, not trusted
    (d / "map.parquet").unlink()
    (d / "shard_00003.npz").write_bytes(b"PK\x03\x04 truncated")
    counter.calls.clear()
    assert same(maps.build_map(TINY, tmp_path, shard_size=7, nthread=1, progress=False), ref)
    assert counter.calls == [list(range(21, 24))]
    (d / "map.parquet").unlink()
    counter.calls.clear()
    assert same(maps.build_map(TINY, tmp_path, shard_size=12, nthread=1, progress=False), ref)
    assert counter.calls == [list(range(0, 12)), list(range(12, 24))]


# --- loading and validation ----------------------------------------------------------------------


def _write(tmp_path: Path, df: pd.DataFrame, meta: dict) -> Path:
    path = tmp_path / "m.parquet"
    df.to_parquet(path, index=False)
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


@pytest.mark.parametrize("column", ["dog", "cost", "dog4_2", "u_1"])
def test_load_rejects_nan(ref, tmp_path, column):
    df = ref.to_frame()
    df.loc[[3, 7], column] = np.nan
    with pytest.raises(ValueError, match=f"'{column}' has 2 NaN.*rows 3, 7"):
        maps.load_map(_write(tmp_path, df, ref.meta))


def test_load_rejects_bad_shapes_and_values(ref, tmp_path):
    with pytest.raises(ValueError, match="'dog4' has shape"):
        dataclasses.replace(ref, dog4=ref.dog4[:, :3])
    with pytest.raises(ValueError, match="'cost' has shape"):
        dataclasses.replace(ref, cost=ref.cost[:-1])
    with pytest.raises(ValueError, match="unit cube"):
        dataclasses.replace(ref, grid=ref.grid * 2)
    with pytest.raises(ValueError, match="'status' has unknown value 'flew'"):
        dataclasses.replace(ref, status=np.where(ref.walked, "flew", ref.status))
    with pytest.raises(ValueError, match="grid_size=25"):
        dataclasses.replace(ref, meta={**ref.meta, "spec": {**ref.meta["spec"], "grid_size": 25}})
    with pytest.raises(ValueError, match="lacks column.*cost"):
        maps.load_map(_write(tmp_path, ref.to_frame().drop(columns="cost"), ref.meta))
    with pytest.raises(FileNotFoundError):
        maps.load_map(tmp_path / "nothing")


def test_check_for_controller_and_size(ref, tmp_path):
    assert ref.check_for("5d") is ref and ref.check_for("5d", grid_size=24) is ref
    with pytest.raises(ValueError, match="'5d' controller, not '9d'"):
        ref.check_for("9d")
    with pytest.raises(ValueError, match="24 points, not 25"):
        ref.check_for("5d", grid_size=25)
    with pytest.raises(ValueError, match="'5d' controller, not '50d'"):
        ref.check_for("50d")
    # meta data that claims another controller than the grid has columns for
    meta = {**ref.meta, "spec": {**ref.meta["spec"], "controller": "9d"}}
    loaded = maps.load_map(_write(tmp_path, ref.to_frame(), meta))
    with pytest.raises(ValueError, match="5 grid dimensions but the 9d controller has 9"):
        loaded.check_for("9d")


def test_load_directory_file_and_embedded_meta(ref, tmp_path):
    assert same(maps.load_map(ref.path.parent), ref) and same(maps.load_map(ref.path), ref)
    dest = maps.export_map(ref, tmp_path / "maps")
    assert dest == tmp_path / "maps" / "5d_hardware.parquet" and dest.with_suffix(".json").is_file()
    loaded = maps.load_map(dest)
    assert same(loaded, ref) and {k: v for k, v in loaded.meta.items() if k not in ("columns", "grid_sha256")} == {
        k: v for k, v in ref.meta.items() if k != "columns"
    }
    dest.with_suffix(".json").write_text(json.dumps({**ref.meta, "key": "0123456789abcdef"}))
    with pytest.raises(ValueError, match="does not belong"):
        maps.load_map(dest)
    dest.with_suffix(".json").unlink()  # the copy of the meta data inside the parquet file
    assert maps.load_map(dest).key == ref.key


def test_export_leaves_out_a_sobol_grid_and_loading_regenerates_it(ref, tmp_path):
    import pyarrow.parquet as pq

    compact = maps.export_map(ref, tmp_path / "compact")
    full = maps.export_map(ref, tmp_path / "full", grid=True)
    assert not any(c.startswith("u_") for c in pq.read_schema(compact).names)
    assert [c for c in pq.read_schema(full).names if c.startswith("u_")] == [f"u_{k}" for k in range(5)]
    meta = json.loads(compact.with_suffix(".json").read_text())
    assert meta["grid_sha256"] == ref.grid_sha256() and "u_0" not in meta["columns"]
    assert same(maps.load_map(compact), ref) and same(maps.load_map(full), ref)
    # a grid that is not the spec's Sobol grid is kept whatever is asked
    moved = dataclasses.replace(ref, grid=ref.grid[::-1].copy())
    assert "u_0" in pq.read_schema(maps.export_map(moved, tmp_path / "moved")).names
    # a regenerated grid that differs from the built one (another scipy?) is refused, with the rebuild
    compact.with_suffix(".json").unlink()  # the meta data inside the parquet file decides
    table = pq.read_table(compact)
    tampered = {**json.loads(table.schema.metadata[b"dogbo.map"]), "grid_sha256": "0" * 64}
    pq.write_table(table.replace_schema_metadata({b"dogbo.map": json.dumps(tampered).encode()}), compact)
    with pytest.raises(ValueError, match="regenerated from the map's spec .* differs.*dogbo-map controller=5d"):
        maps.load_map(compact)
    del tampered["grid_sha256"]
    pq.write_table(table.replace_schema_metadata({b"dogbo.map": json.dumps(tampered).encode()}), compact)
    with pytest.raises(ValueError, match="no grid columns u_0..u_.d-1. and no grid_sha256"):
        maps.load_map(compact)


def test_map_for_takes_a_shipped_map_of_the_same_key_else_builds(ref, tmp_path, monkeypatch):
    maps.export_map(ref, tmp_path / "maps")
    monkeypatch.setattr(maps.store, "shipped_path", lambda name: tmp_path / "maps" / name)
    calls = CountingSimulate()
    monkeypatch.setattr(rollout, "simulate", calls)
    got = maps.map_for(TINY, tmp_path / "cache", nthread=1, progress=False)
    assert same(got, ref) and got.path == tmp_path / "maps" / "5d_hardware.parquet" and calls.calls == []
    other = dataclasses.replace(TINY, grid_size=8)  # the shipped map is of another spec: simulate it
    built = maps.map_for(other, tmp_path / "cache", nthread=1, progress=False)
    assert len(built) == 8 and calls.calls and built.path.parent.parent == tmp_path / "cache"
    # a shipped map this machine cannot use (its grid regenerates differently) is built instead
    side = tmp_path / "maps" / "5d_hardware.json"
    side.write_text(json.dumps({**json.loads(side.read_text()), "grid_sha256": "0" * 64}))
    n_calls = len(calls.calls)
    again = maps.map_for(TINY, tmp_path / "cache", nthread=1, progress=False)
    assert same(again, ref) and again.path.parent.parent == tmp_path / "cache" and len(calls.calls) > n_calls
    # ... and so is one whose sidecar is not JSON
    side.write_text("{")
    n_calls = len(calls.calls)
    fresh = maps.map_for(TINY, tmp_path / "cache2", nthread=1, progress=False)
    assert same(fresh, ref) and fresh.path.parent.parent == tmp_path / "cache2" and len(calls.calls) > n_calls


# --- shipped maps --------------------------------------------------------------------------------


def test_shipped_map_found_checked_and_stale(ref, tmp_path, monkeypatch):
    maps.export_map(ref, tmp_path / "maps")
    assert same(maps.shipped_map("5d", "hardware", maps_dir=tmp_path / "maps"), ref)
    # the default location is the package's assets/maps/
    looked, real = [], maps._robot.asset_path

    def asset_path(name="atrias.xml"):
        if not name.startswith("maps/"):
            return real(name)
        looked.append(name)
        return tmp_path / name

    monkeypatch.setattr(maps._robot, "asset_path", asset_path)
    assert same(maps.shipped_map("5d", "hardware"), ref) and looked == ["maps/5d_hardware.parquet"]
    with pytest.raises(FileNotFoundError, match="dogbo-map controller=5d simulator=no_boom"):
        maps.shipped_map("5d", "no_boom")
    with pytest.raises(ValueError, match="24 points, not 20000"):
        maps.shipped_map("5d", "hardware", grid_size=20000)
    monkeypatch.setattr(dogbo.sim, "SIMULATOR_VERSION", dogbo.sim.SIMULATOR_VERSION + 1)
    with pytest.raises(
        ValueError,
        match=r"stale: the simulator version .* Rebuild it with `dogbo-map "
        r"controller=5d simulator=hardware grid_size=24 episode_s=1",
    ):
        maps.shipped_map("5d", "hardware")


# --- the app -------------------------------------------------------------------------------------


def run_app(tmp_path, *overrides, multirun=False):
    """Run dogbo-map; its log goes to stdout, errors to stderr: both are in ``.stdout``."""
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "dogbo.apps.map",
            *(["-m"] if multirun else []),
            f"cache_dir={tmp_path / 'cache'}",
            "nthread=1",
            "progress=false",
            *overrides,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=300,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def test_app_builds_caches_and_exports(tmp_path):
    args = ("grid_size=16", "episode_s=0.5", f"hydra.run.dir={tmp_path / 'run'}")
    res = run_app(tmp_path, *args, f"export={tmp_path / 'exp'}")
    assert res.returncode == 0, res.stdout[-2000:]
    key = maps.MapSpec("5d", "hardware", 16, episode_s=0.5).key()
    data = maps.load_map(tmp_path / "cache" / key / "map.parquet")
    assert len(data) == 16 and data.controller == "5d" and data.level == "hardware"
    assert "walking fraction" in res.stdout and "built in" in res.stdout
    summary = json.loads((tmp_path / "run" / "map.json").read_text())
    assert summary["key"] == key and not summary["cached"]
    assert same(maps.load_map(tmp_path / "exp" / "5d_hardware.parquet"), data)
    res = run_app(tmp_path, *args)
    assert res.returncode == 0 and "found in the cache" in res.stdout, res.stdout[-2000:]


def test_app_multirun_over_levels(tmp_path):
    res = run_app(
        tmp_path,
        "simulator=hardware,simple_gears,no_boom",
        "grid_size=4",
        "episode_s=0.2",
        f"hydra.sweep.dir={tmp_path / 'multi'}",
        multirun=True,
    )
    assert res.returncode == 0, res.stdout[-2000:]
    levels = sorted(json.loads(p.read_text())["spec"]["level"] for p in (tmp_path / "multi").glob("*/map.json"))
    assert levels == ["hardware", "no_boom", "simple_gears"]
    assert len(list((tmp_path / "cache").glob("*/map.parquet"))) == 3


def test_app_bad_names(tmp_path):
    res = run_app(tmp_path, "controller=7d", f"hydra.run.dir={tmp_path / 'run'}")
    assert res.returncode != 0 and "Available options in 'controller'" in res.stdout
    res = run_app(tmp_path, "simulator=moon", f"hydra.run.dir={tmp_path / 'run'}")
    assert res.returncode != 0 and "Available options in 'simulator'" in res.stdout
    assert all(s in res.stdout for s in ("hardware", "simple_gears", "no_boom"))
