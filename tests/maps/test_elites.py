"""MAP-Elites behaviour maps: descriptor, archive invariants, resuming, caching, bad input."""

import copy

import numpy as np
import pytest
from scipy.stats import qmc

from dogbo.maps import elites
from dogbo.sim import behaviour, rollout

TINY = elites.EliteSpec("5d", "simple_gears", evaluations=360, init=120, batch_size=120, episode_s=1.5)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny build with a snapshot of the archive after every generation."""
    snaps = []
    save = elites._save_state

    def spy(path, state):
        snaps.append(copy.deepcopy(elites.archive_table(state["archive"])))
        save(path, state)

    elites._save_state = spy
    try:
        data = elites.build_elites(TINY, tmp_path_factory.mktemp("el"), nthread=2, progress=False)
    finally:
        elites._save_state = save
    return data, snaps


def test_descriptor_space_cells_and_validation():
    space = behaviour.DescriptorSpace(ranges=((0, 1), (0, 2), (0, 4)), bins=(2, 2, 2))
    assert space.ncells == 8
    cells = space.cell_of(np.array([[0.1, 0.1, 0.1], [0.9, 1.9, 3.9], [5.0, -1.0, 2.5]]))
    assert cells.tolist() == [0, 7, 4 + 0 + 1]  # out-of-range values go to the edge cell
    with pytest.raises(ValueError, match="lo < hi"):
        behaviour.DescriptorSpace(ranges=((0, 1), (2, 2), (0, 1)))
    with pytest.raises(ValueError, match="3 positive integers"):
        behaviour.DescriptorSpace(bins=(10, 0, 10))
    with pytest.raises(ValueError, match="3 \\(lo, hi\\) pairs"):
        behaviour.DescriptorSpace(ranges=((0, 1), (0, 1)))


def test_descriptor_follows_the_step_time_and_the_placement_gain():
    space = elites.EliteSpec("5d", "hardware").space
    assert space.free[:2] == ("k_placement", "t_step_s")
    x = space.from_unit(qmc.Sobol(5, seed=0).random(256))
    r = rollout.simulate("hardware", "5d", x, duration_s=5.0, nthread=1)
    desc, valid = behaviour.describe(r.signals, r.outcome)
    walk = valid & r.outcome.walked
    assert walk.sum() >= 20
    # over the walkers: longer commanded steps, longer step period; more placement gain, faster
    assert np.corrcoef(desc[walk, 0], x[walk, 1])[0, 1] > 0.3
    assert np.corrcoef(desc[walk, 1], x[walk, 0])[0, 1] > 0.5
    assert np.allclose(desc[valid, 1], r.outcome.mean_speed[valid])


def test_a_cell_only_improves_and_coverage_grows(tiny_run):
    data, snaps = tiny_run
    assert len(snaps) == 3 and len(data) > 10
    for before, after in zip(snaps, snaps[1:]):
        prev = dict(zip(before["index"], before["objective"]))
        now = dict(zip(after["index"], after["objective"]))
        assert set(prev) <= set(now)  # coverage never shrinks ...
        assert all(now[c] >= prev[c] for c in prev)  # ... and an elite is only ever replaced by a better one
    assert len(snaps[-1]["index"]) > len(snaps[0]["index"])  # mutation found new cells
    coverage = [h["filled"] for h in data.meta["history"]]
    assert coverage == sorted(coverage) and coverage[-1] == len(data)


def test_stored_elites_are_their_own(tiny_run):
    data, _ = tiny_run
    rng = np.random.default_rng(0)
    pick = rng.choice(len(data), 8, replace=False)
    again = elites.evaluate(TINY, data.grid[pick], first_seed=0, nthread=1)
    assert again["valid"].all()
    np.testing.assert_allclose(again["desc"], data.descriptor[pick], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(again["cost"], data.cost[pick], rtol=1e-9, atol=1e-12)
    assert np.array_equal(data.descriptors.cell_of(data.descriptor[pick]), data.cell[pick])
    assert np.all(data.found_at < TINY.evaluations)


def test_killed_build_resumes_to_the_same_map(tiny_run, tmp_path, monkeypatch):
    data, _ = tiny_run
    real = elites.evaluate
    calls = []

    def dies_on_third(*a, **k):
        if len(calls) == 2:
            raise KeyboardInterrupt("killed")
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(elites, "evaluate", dies_on_third)
    with pytest.raises(KeyboardInterrupt):
        elites.build_elites(TINY, tmp_path, nthread=1, progress=False)
    assert (tmp_path / TINY.key() / elites.STATE_FILE).is_file()
    assert not (tmp_path / TINY.key() / elites.ELITES_FILE).exists()
    monkeypatch.setattr(elites, "evaluate", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    resumed = elites.build_elites(TINY, tmp_path, nthread=1, progress=False)
    assert len(calls) == 3  # two generations before the kill, one after
    for f in ("cell", "grid", "descriptor", "cost", "status", "found_at"):
        assert np.array_equal(getattr(resumed, f), getattr(data, f)), f
    # complete: the next call loads it without simulating
    monkeypatch.setattr(elites, "evaluate", lambda *a, **k: pytest.fail("simulated a cached map"))
    cached = elites.build_elites(TINY, tmp_path, nthread=1, progress=False)
    assert np.array_equal(cached.grid, data.grid)


def test_elites_for_takes_a_shipped_map_of_the_same_key_else_builds(tiny_run, tmp_path, monkeypatch):
    data, _ = tiny_run
    elites.export_elites(data, tmp_path / "maps")
    monkeypatch.setattr(elites.store, "shipped_path", lambda name: tmp_path / "maps" / name)
    real_evaluate = elites.evaluate
    monkeypatch.setattr(elites, "evaluate", lambda *a, **k: pytest.fail("simulated a shipped map"))
    got = elites.elites_for(TINY, tmp_path / "cache", nthread=1, progress=False)
    assert got.path == tmp_path / "maps" / "elites_5d_simple_gears.parquet"
    assert np.array_equal(got.grid, data.grid) and np.array_equal(got.cost, data.cost)
    # a shipped map of another spec is not taken: the other spec is run into the cache
    calls = []
    monkeypatch.setattr(elites, "evaluate", lambda *a, **k: (calls.append(1), real_evaluate(*a, **k))[1])
    other = elites.EliteSpec("5d", "simple_gears", evaluations=240, init=120, batch_size=120, episode_s=1.5)
    built = elites.elites_for(other, tmp_path / "cache", nthread=1, progress=False)
    assert calls and built.path.parent.parent == tmp_path / "cache" and built.key == other.key()
    # a sidecar that does not parse is not fatal: the map is built instead
    (tmp_path / "maps" / "elites_5d_simple_gears.json").write_text("{")
    n = len(calls)
    fresh = elites.elites_for(TINY, tmp_path / "cache2", nthread=1, progress=False)
    assert len(calls) > n and np.array_equal(fresh.grid, data.grid)


def test_key_changes_with_what_determines_the_map():
    keys = {
        TINY.key(),
        elites.EliteSpec("5d", "no_boom", 360, 120, 120, 1.5).key(),
        elites.EliteSpec("5d", "simple_gears", 360, 120, 120, 1.5, bins=(5, 10, 10)).key(),
        elites.EliteSpec("5d", "simple_gears", 360, 120, 120, 1.5, seed=1).key(),
    }
    assert len(keys) == 4


def test_export_load_and_checks(tiny_run, tmp_path):
    data, _ = tiny_run
    path = elites.export_elites(data, tmp_path)
    back = elites.load_elites(path)
    assert np.array_equal(back.grid, data.grid) and back.key == data.key
    assert elites.shipped_elites("5d", "simple_gears", maps_dir=tmp_path).key == data.key
    with pytest.raises(ValueError, match="controller '5d', not '9d'"):
        back.check_for("9d")
    empty = elites.EliteMap(
        cell=data.cell[:0],
        grid=data.grid[:0],
        descriptor=data.descriptor[:0],
        cost=data.cost[:0],
        dog=data.dog[:0],
        status=data.status[:0],
        found_at=data.found_at[:0],
        meta=data.meta,
    )
    with pytest.raises(ValueError, match="empty"):
        empty.check_for("5d")
    with pytest.raises(FileNotFoundError, match="dogbo-elites controller=5d simulator=no_boom"):
        elites.shipped_elites("5d", "no_boom", maps_dir=tmp_path)


@pytest.mark.parametrize(
    "ranges,bins",
    [
        (((10.0, 11.0), (10.0, 11.0), (10.0, 11.0)), behaviour.DEFAULT_BINS),  # every gait in the corner cell
        (behaviour.DEFAULT_RANGES, (1, 1, 1)),
    ],
)
def test_ranges_that_put_every_gait_in_one_cell_fail_after_one_generation(tmp_path, monkeypatch, ranges, bins):
    spec = elites.EliteSpec(
        "5d", "simple_gears", evaluations=240, init=120, batch_size=60, episode_s=1.5, ranges=ranges, bins=bins
    )
    calls = []
    real = elites.evaluate
    monkeypatch.setattr(elites, "evaluate", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    with pytest.raises(ValueError, match="falls into one cell"):
        elites.build_elites(spec, tmp_path, nthread=1, progress=False)
    assert len(calls) == 1


def test_bad_spec_is_refused():
    with pytest.raises(ValueError, match="at least init"):
        elites.EliteSpec("5d", "hardware", evaluations=10, init=100)
    with pytest.raises(ValueError, match="unknown|allowed|level"):
        elites.EliteSpec("5d", "moon")
    with pytest.raises(ValueError, match="controller|allowed|unknown"):
        elites.EliteSpec("7d", "hardware")
