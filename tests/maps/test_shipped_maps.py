"""The shipped maps are current and their values are what the simulator produces."""

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from dogbo.maps import elites
from dogbo.maps import features as maps
from dogbo.sim import rollout
from dogbo.sim.controllers import registry
from dogbo.sim.robot import LEVELS

REPO = Path(__file__).resolve().parents[2]


SHIPPED_FEATURE_MAPS = sorted(
    tuple(p.stem.split("_", 1))
    for p in maps._robot.asset_path("maps").glob("*.parquet")
    if not p.name.startswith("elites_")
)


def test_the_figures_maps_are_shipped():
    figure3 = {("50d", "simple_gears"), ("50d", "no_boom")}  # Figure 3's under-modelled levels
    assert {("5d", lvl) for lvl in LEVELS} | {("9d", "hardware"), ("50d", "hardware")} | figure3 <= set(
        SHIPPED_FEATURE_MAPS
    )


@pytest.mark.parametrize("controller,level", SHIPPED_FEATURE_MAPS)
def test_shipped_map_matches_a_fresh_simulation(controller, level):
    fmap = maps.shipped_map(controller, level)  # raises if the simulator code changed since it was built
    space = registry.space(controller)
    grid_size = OmegaConf.load(REPO / "conf" / "controller" / f"{controller}.yaml").grid_size  # the figures' size
    assert fmap.grid.shape == (grid_size, space.dim) and fmap.meta["key"] == fmap.spec.key()
    rows = np.random.default_rng(7).choice(len(fmap), 12, replace=False)
    r = rollout.simulate(level, controller, fmap.x()[rows], duration_s=fmap.spec.episode_s, seeds=rows)
    np.testing.assert_array_equal(r.outcome.dog, fmap.dog[rows])
    np.testing.assert_array_equal(r.outcome.dog4, fmap.dog4[rows])
    np.testing.assert_array_equal(r.outcome.cost, fmap.cost[rows])
    # the map is the paper's kind: a walking cluster (thousands of walkers; 4.5 % of the 50-D
    # simple_gears map's 200,000 points) and a falling majority
    assert fmap.walking_fraction * len(fmap) >= 2000 and fmap.walking_fraction < 0.6


SHIPPED_BEHAVIOUR_MAPS = sorted(
    tuple(p.stem.removeprefix("elites_").split("_", 1)) for p in maps._robot.asset_path("maps").glob("elites_*.parquet")
)


@pytest.mark.parametrize("controller,level", SHIPPED_BEHAVIOUR_MAPS)
def test_shipped_behaviour_map_matches_a_fresh_simulation(controller, level):
    emap = elites.shipped_elites(controller, level)  # raises if the code changed since it was built
    grid_size = OmegaConf.load(REPO / "conf" / "controller" / f"{controller}.yaml").grid_size
    # IT&E's simulation budget is that of the feature map it is compared with
    assert emap.meta["key"] == emap.spec.key() and emap.spec.evaluations == grid_size
    rows = np.random.default_rng(7).choice(len(emap), 12, replace=False)
    again = elites.evaluate(emap.spec, emap.grid[rows], first_seed=0)
    assert again["valid"].all()
    np.testing.assert_array_equal(again["desc"], emap.descriptor[rows])
    np.testing.assert_array_equal(again["cost"], emap.cost[rows])
    assert np.array_equal(emap.descriptors.cell_of(emap.descriptor[rows]), emap.cell[rows])
    assert emap.coverage > 0.2  # MAP-Elites spread the gaits over the map


def test_the_ite_comparison_maps_are_shipped():
    # the 5-D IT&E comparison and Figure 3's IT&E row, with maps simulated on the cheaper levels
    assert {(c, lvl) for c in ("5d", "50d") for lvl in ("simple_gears", "no_boom")} <= set(SHIPPED_BEHAVIOUR_MAPS)
