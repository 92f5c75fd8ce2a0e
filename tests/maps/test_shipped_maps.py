"""The shipped 5-D maps are current and their values are what the simulator produces."""

import numpy as np
import pytest

from dogbo.maps import elites
from dogbo.maps import features as maps
from dogbo.sim import rollout
from dogbo.sim.robot import LEVELS


@pytest.mark.parametrize("level", LEVELS)
def test_shipped_map_matches_a_fresh_simulation(level):
    fmap = maps.shipped_map("5d", level)  # raises if the simulator code changed since it was built
    assert fmap.grid.shape == (20000, 5) and fmap.meta["key"] == fmap.spec.key()
    rows = np.random.default_rng(7).choice(len(fmap), 12, replace=False)
    r = rollout.simulate(level, "5d", fmap.x()[rows], duration_s=fmap.spec.episode_s, seeds=rows)
    np.testing.assert_array_equal(r.outcome.dog, fmap.dog[rows])
    np.testing.assert_array_equal(r.outcome.dog4, fmap.dog4[rows])
    np.testing.assert_array_equal(r.outcome.cost, fmap.cost[rows])
    # the map is the paper's kind: a walking cluster and a falling one
    assert 0.05 < fmap.walking_fraction < 0.6


SHIPPED_ELITE_LEVELS = [
    lvl for lvl in LEVELS if (maps._robot.asset_path("maps").joinpath(f"elites_5d_{lvl}.parquet")).is_file()
]


@pytest.mark.parametrize("level", SHIPPED_ELITE_LEVELS)
def test_shipped_behaviour_map_matches_a_fresh_simulation(level):
    emap = elites.shipped_elites("5d", level)  # raises if the code changed since it was built
    assert emap.meta["key"] == emap.spec.key() and emap.spec.evaluations == 20000
    rows = np.random.default_rng(7).choice(len(emap), 12, replace=False)
    again = elites.evaluate(emap.spec, emap.grid[rows], first_seed=0)
    assert again["valid"].all()
    np.testing.assert_array_equal(again["desc"], emap.descriptor[rows])
    np.testing.assert_array_equal(again["cost"], emap.cost[rows])
    assert np.array_equal(emap.descriptors.cell_of(emap.descriptor[rows]), emap.cell[rows])
    assert emap.coverage > 0.2  # MAP-Elites spread the gaits over the map


def test_the_ite_comparison_levels_are_shipped():
    assert {"simple_gears", "no_boom"} <= set(SHIPPED_ELITE_LEVELS)
