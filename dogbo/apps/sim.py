"""``dogbo-sim``: run a controller on a fidelity level; write its outcome and gait pictures."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering; set before mujoco is imported

import hydra  # noqa: E402
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from dogbo.apps import _schema
from dogbo.apps._conf import config_dir, run_app
from dogbo.sim import rollout, viz
from dogbo.sim.controllers import registry

log = logging.getLogger("dogbo.sim")


def run(cfg: DictConfig, out: Path) -> dict:
    controller = str(cfg.controller.name)
    space = registry.space(controller)
    x = space.nominal_free() if cfg.params is None else np.asarray(list(cfg.params), dtype=float)
    robot = rollout.get_robot(cfg.level)
    log.info("simulating %s controller on %s for %.1f s", controller, cfg.level, cfg.duration_s)
    r = rollout.simulate(
        robot,
        controller,
        x[None],
        duration_s=cfg.duration_s,
        perturbation=cfg.perturbation,
        seeds=[cfg.seed],
        nthread=cfg.nthread,
        keep_qpos_every=50,
    )
    record = r.outcome.to_records()[0]
    record.update(
        level=cfg.level,
        controller=controller,
        perturbation=cfg.perturbation,
        seed=cfg.seed,
        fall_reason=str(r.fall_reason[0]),
        params=dict(zip(space.free, map(float, x))),
        wall_s=r.wall_s,
    )
    record = json.loads(json.dumps(record, default=lambda v: v.item() if hasattr(v, "item") else str(v)))
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "outcome.json.tmp"
    tmp.write_text(json.dumps(record, indent=2))
    tmp.replace(out / "outcome.json")
    title = (
        f"{controller} on {cfg.level}: {record['status']}, {record['distance_m']:.1f} m in "
        f"{record['duration_s']:.1f} s, DoG {record['dog']:.1f}, cost {record['cost']:.2f}"
    )
    viz.plot_gait(r.signals, 0, out / "gait.png", title=title)
    if cfg.render:
        viz.robot_strip(robot, r.qpos[0], out / "robot.png")
    log.info("%s", title)
    log.info("wrote %s", out)
    return record


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="sim")
def hydra_main(cfg: DictConfig) -> None:
    run(cfg, Path(HydraConfig.get().runtime.output_dir))


def main() -> None:
    """``dogbo-sim``; a bad override or config value is one line on stderr (exit status 2)."""
    run_app("dogbo-sim", hydra_main, _schema.SimConf)


if __name__ == "__main__":
    main()
