"""``dogbo-elites``: build (or find in the cache) a MAP-Elites behaviour map for IT&E."""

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
from dogbo.maps import elites
from dogbo.sim import behaviour

log = logging.getLogger("dogbo.maps.elites")


def _per_descriptor(cfg: DictConfig, what: str) -> tuple:
    """``descriptor.<what>`` as a tuple in :data:`behaviour.NAMES` order; unknown names fail."""
    given = dict(cfg.descriptor[what])
    unknown = sorted(set(given) - set(behaviour.NAMES))
    missing = [n for n in behaviour.NAMES if n not in given]
    if unknown or missing:
        raise ValueError(
            f"descriptor.{what} must name exactly {', '.join(behaviour.NAMES)}; unknown {unknown}, missing {missing}"
        )
    return tuple(tuple(given[n]) if what == "ranges" else given[n] for n in behaviour.NAMES)


def spec_of(cfg: DictConfig) -> elites.EliteSpec:
    return elites.EliteSpec(
        controller=str(cfg.controller.name),
        level=str(cfg.simulator.level),
        evaluations=cfg.evaluations,
        init=cfg.init,
        batch_size=cfg.batch_size,
        episode_s=cfg.episode_s,
        seed=cfg.seed,
        ranges=_per_descriptor(cfg, "ranges"),
        bins=_per_descriptor(cfg, "bins"),
        iso_sigma=cfg.iso_sigma,
        line_sigma=cfg.line_sigma,
    )


def run(cfg: DictConfig, out: Path | None = None) -> elites.EliteMap:
    spec = spec_of(cfg)
    cache_dir = Path(to_absolute_path(str(cfg.cache_dir)))
    log.info("%s; key %s; cache %s", spec.describe(), spec.key(), cache_dir)
    t0 = time.perf_counter()
    data = elites.build_elites(spec, cache_dir, nthread=cfg.nthread, progress=cfg.progress)
    wall = time.perf_counter() - t0
    meta = data.meta
    log.info(
        "%s: %d of %d cells filled (%.0f %% of the elites walk), best cost %.3f; %.1f s here, simulation %.1f s in all",
        data.path,
        len(data),
        meta["cells"],
        100 * meta["walking_elites"],
        float(data.cost.min()) if len(data) else float("nan"),
        wall,
        meta["sim_wall_s"],
    )
    summary = {
        "key": data.key,
        "map": str(data.path),
        "spec": spec.to_dict(),
        "filled": len(data),
        "coverage": data.coverage,
        "walking_elites": meta["walking_elites"],
        "wall_s": wall,
        "sim_wall_s": meta["sim_wall_s"],
    }
    if cfg.export:
        dest = elites.export_elites(data, to_absolute_path(str(cfg.export)))
        log.info("exported to %s (+ %s)", dest, dest.with_suffix(".json").name)
        summary["exported"] = str(dest)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "elites.json").write_text(json.dumps(summary, indent=2) + "\n")
        _plot(data, out / "elites.png")
    return data


def _plot(data: elites.EliteMap, path: Path) -> None:
    """Elites' simulated cost over (step period, speed), and coverage per generation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    sc = ax[0].scatter(data.descriptor[:, 0], data.descriptor[:, 1], c=data.cost.clip(max=60), s=10, cmap="viridis_r")
    fig.colorbar(sc, ax=ax[0], label="simulated cost (clipped at 60)")
    ax[0].set_xlabel(f"{behaviour.NAMES[0]} ({behaviour.UNITS[0]})")
    ax[0].set_ylabel(f"{behaviour.NAMES[1]} ({behaviour.UNITS[1]})")
    ax[0].set_title(f"{len(data)} elites, {data.controller} on {data.level}")
    h = data.meta["history"]
    ax[1].plot([r["evaluations"] for r in h], [r["filled"] for r in h])
    ax[1].set_xlabel("evaluations")
    ax[1].set_ylabel("filled cells")
    fig.savefig(path, dpi=100)
    plt.close(fig)


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="elites")
def hydra_main(cfg: DictConfig) -> None:
    run(cfg, Path(HydraConfig.get().runtime.output_dir))


def main() -> None:
    """``dogbo-elites``; a bad override or config value is one line on stderr (exit status 2)."""
    run_app("dogbo-elites", hydra_main, _schema.ElitesConf)


if __name__ == "__main__":
    main()
