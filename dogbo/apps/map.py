"""``dogbo-map``: build (or find in the cache) a controller's feature map on a fidelity level."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from dogbo.apps import _schema
from dogbo.apps._conf import config_dir, run_app
from dogbo.maps import features as maps

log = logging.getLogger("dogbo.map")


def run(cfg: DictConfig, out: Path | None = None) -> maps.FeatureMapData:
    spec = maps.MapSpec(
        controller=str(cfg.controller.name),
        level=str(cfg.simulator.level),
        grid_size=cfg.grid_size,
        episode_s=cfg.episode_s,
        seed=cfg.seed,
    )
    cache_dir = Path(to_absolute_path(str(cfg.cache_dir)))
    key = spec.key()
    cached = (cache_dir / key / maps.MAP_FILE).is_file()
    log.info("feature map of %s; key %s; cache %s", spec.describe(), key, cache_dir)
    t0 = time.perf_counter()
    data = maps.build_map(
        spec,
        cache_dir,
        shard_size=cfg.shard_size,
        nthread=cfg.nthread,
        progress=cfg.progress,
        workers=cfg.get("workers", 1),
    )
    wall = time.perf_counter() - t0
    meta = data.meta
    if cached:
        log.info("found in the cache in %.1f s (built %s in %.1f s)", wall, meta["created"], meta["wall_s"])
    else:
        log.info(
            "built in %.1f s wall time (simulation %.1f s over all shards, %d MuJoCo steps)",
            wall,
            meta["sim_wall_s"],
            meta["sim_steps"],
        )
    log.info("%s: %d points, walking fraction %.3f", data.path, len(data), data.walking_fraction)
    summary = {
        "key": data.key,
        "map": str(data.path),
        "spec": spec.to_dict(),
        "cached": cached,
        "wall_s": wall,
        "build_wall_s": meta["wall_s"],
        "sim_wall_s": meta["sim_wall_s"],
        "walking_fraction": data.walking_fraction,
    }
    if cfg.export:
        dest = maps.export_map(data, to_absolute_path(str(cfg.export)))
        log.info("exported to %s (+ %s)", dest, dest.with_suffix(".json").name)
        summary["exported"] = str(dest)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "map.json").write_text(json.dumps(summary, indent=2) + "\n")
    return data


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="map")
def hydra_main(cfg: DictConfig) -> None:
    run(cfg, Path(HydraConfig.get().runtime.output_dir))


def main() -> None:
    """``dogbo-map``; a bad override or config value is one line on stderr (exit status 2)."""
    run_app("dogbo-map", hydra_main, _schema.MapConf)


if __name__ == "__main__":
    main()
