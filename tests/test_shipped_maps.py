"""The shipped 5-D maps are current and their values are what the simulator produces."""

import numpy as np
import pytest

from dogbo import maps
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
