"""Precomputed simulation over a controller's grid ("big simulation"): feature maps
(``features``: DoG, cost and status on a Sobol grid) and MAP-Elites behaviour maps (``elites``),
sharing one store (``store``: content keys, atomic files, shipped assets). Knows nothing of GPs.

The names a user needs are here::

    from dogbo import maps
    data = maps.shipped_map("5d", "hardware")            # a feature map, checked for staleness
    emap = maps.shipped_elites("5d", "no_boom")          # a behaviour map
    data = maps.map_for(maps.MapSpec("9d", "hardware", 100_000), "~/.cache/dogbo/maps")  # shipped, cached or built
"""

from dogbo.maps.elites import EliteMap, EliteSpec, build_elites, elites_for, load_elites, shipped_elites
from dogbo.maps.features import (
    FeatureMapData,
    MapSpec,
    build_map,
    export_map,
    load_map,
    map_for,
    shipped_map,
    sobol_grid,
)

__all__ = [
    "EliteMap",
    "EliteSpec",
    "FeatureMapData",
    "MapSpec",
    "build_elites",
    "build_map",
    "elites_for",
    "export_map",
    "load_elites",
    "load_map",
    "map_for",
    "shipped_elites",
    "shipped_map",
    "sobol_grid",
]
