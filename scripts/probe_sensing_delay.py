"""What-if probe: how sensing delays on the ``hardware`` level would change its 5-D map.

The ``hardware`` level's controller sees the state of the tick it acts on (no sensing delay):
its drive train differs from ``simple_gears`` only by gear friction, a 2 ms command delay and the
motor's torque-speed envelope, which the spring-torque loop mostly cancels (docs/simulation.md:
the two levels' 5-D DoG maps correlate at 0.99, the reference's at 0.84). This probe measures
what two kinds of sensing delay would do, before anyone changes the level (which would make
every feature map, behaviour map and BO result stale):

* ``gait``: the gait controller (foot placement, stance forces, swing) sees the whole state
  ``k`` ticks late;
* ``loop``: the spring-torque loop sees the spring deflection and its rate ``k`` ticks late
  (the rotor angles are used by the torque loop only, so a state whose rotor angles are
  ``link now + deflection then`` is exactly a delayed deflection).

The delays are applied by wrapping the controller the simulator builds, so the simulator's code
(and the shipped maps' keys) stay as they are; ``--gains`` sets the torque loop's gains (on every
level) for the run, to see whether a slower loop tolerates more delay. For each setting it simulates
the same Sobol points of the 5-D box for 5 s on ``hardware`` and prints the walking fraction, the DoG distribution and
the correlation with ``simple_gears`` on the same points.

    python scripts/probe_sensing_delay.py --n 1024 --out docs/results/sensing_delay_probe.json
    python scripts/probe_sensing_delay.py --gains 20:0.26 --settings 0:0 0:1 0:2 0:3
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import pearsonr, spearmanr

from dogbo.maps.features import sobol_grid
from dogbo.sim import rollout
from dogbo.sim.controllers import legs, registry
from dogbo.sim.gait import WALK_COST_THRESHOLD

#: (gait delay, loop delay) in ticks of 1 ms
SETTINGS = ((0, 0), (2, 0), (5, 0), (10, 0), (20, 0), (0, 1), (0, 2), (0, 3), (5, 1))


class DelayedSensing:
    """A batched controller that sees the state ``gait`` ticks late, and the spring deflections
    ``loop`` ticks late; everything else is delegated to the wrapped controller."""

    def __init__(self, inner, gait: int, loop: int):
        self.inner, self.gait, self.loop = inner, gait, loop
        self.history: collections.deque = collections.deque(maxlen=max(gait, loop) + 1)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def select(self, keep: np.ndarray) -> None:
        self.inner.select(keep)
        self.history = collections.deque(
            (rollout._select_state(s, keep) for s in self.history), maxlen=self.history.maxlen
        )

    def _back(self, k: int):
        return self.history[max(0, len(self.history) - 1 - k)]

    def control(self, state):
        self.history.append(state)
        seen = self._back(self.gait)
        then = self._back(self.loop)
        # spring A = rotor A - thigh; spring B = rotor B - (thigh + knee)
        link_a, link_ad = seen.thigh, seen.thighd
        link_b, link_bd = seen.thigh + seen.knee, seen.thighd + seen.kneed
        seen = dataclasses.replace(
            seen,
            rotor_a=link_a + (then.rotor_a - then.thigh),
            rotor_ad=link_ad + (then.rotor_ad - then.thighd),
            rotor_b=link_b + (then.rotor_b - then.thigh - then.knee),
            rotor_bd=link_bd + (then.rotor_bd - then.thighd - then.kneed),
        )
        return self.inner.control(seen)


def simulate(
    level: str,
    X: np.ndarray,
    gait: int = 0,
    loop: int = 0,
    episode_s: float = 5.0,
    nthread: int = 2,
    gains: tuple[float, float] | None = None,
):
    """Episodes of the 5-D controller on ``level`` (``X``: ``n x 5``) with sensing delays in ticks;
    ``gains``: the spring-torque loop's (K_P, K_D) instead of the controller's."""
    make = registry.make
    kp_kd = legs.TORQUE_LOOP_KP, legs.TORQUE_LOOP_KD

    def delayed(name, robot, params):
        c = make(name, robot, params)
        return DelayedSensing(c, gait, loop) if (gait or loop) else c

    rollout.registry.make = delayed
    if gains is not None:
        legs.TORQUE_LOOP_KP, legs.TORQUE_LOOP_KD = gains
    try:
        return rollout.simulate(level, "5d", X, duration_s=episode_s, nthread=nthread).outcome
    finally:
        rollout.registry.make = make
        legs.TORQUE_LOOP_KP, legs.TORQUE_LOOP_KD = kp_kd


def _pair(ap: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    try:
        gait, loop = (int(v) for v in text.split(":"))
    except ValueError:
        ap.error(f"--settings takes GAIT:LOOP pairs of whole milliseconds, e.g. 0:1; got {text!r}")
    if gait < 0 or loop < 0:
        ap.error(f"delays must be >= 0 ms; got {text!r}")
    return gait, loop


def _check_tick(ap: argparse.ArgumentParser) -> None:
    """The delays are counted in control ticks; say so if a tick is not the 1 ms they assume."""
    dt = rollout.get_robot("hardware").dt
    if abs(dt - 1e-3) > 1e-12:
        ap.error(f"the delays are whole 1 ms ticks, but the hardware model's step is {dt * 1e3:g} ms")


def _gains(ap: argparse.ArgumentParser, text: str) -> tuple[float, float]:
    try:
        kp, kd = (float(v) for v in text.split(":"))
    except ValueError:
        ap.error(f"--gains takes KP:KD, e.g. 20:0.26; got {text!r}")
    if not (kp >= 0 and kd >= 0):
        ap.error(f"torque-loop gains must be >= 0; got {text!r}")
    return kp, kd


def summary(dog: np.ndarray, cost: np.ndarray, ref_dog: np.ndarray) -> dict:
    return {
        "walk_fraction": float(np.mean(cost < WALK_COST_THRESHOLD)),
        "dog_above_10": float(np.mean(dog > 10)),
        "dog_median": float(np.median(dog)),
        "dog_max": float(np.max(dog)),
        "pearson_vs_simple_gears": float(pearsonr(dog, ref_dog)[0]),
        "spearman_vs_simple_gears": float(spearmanr(dog, ref_dog)[0]),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1024, help="Sobol points of the 5-D box (>= 16)")
    ap.add_argument("--episode", type=float, default=5.0, help="episode length, s (maps: 5)")
    ap.add_argument(
        "--settings",
        nargs="+",
        default=None,
        metavar="GAIT:LOOP",
        help="delay pairs in ms (ticks), e.g. 0:1 5:0 (default: the study's nine)",
    )
    ap.add_argument(
        "--gains",
        default=None,
        metavar="KP:KD",
        help="spring-torque loop gains for every level (default: the controller's "
        f"{legs.TORQUE_LOOP_KP:g}:{legs.TORQUE_LOOP_KD:g})",
    )
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.n < 16:
        ap.error(f"--n must be at least 16; got {args.n}")
    if args.nthread < 1:
        ap.error(f"--nthread must be at least 1; got {args.nthread}")
    if not args.episode > 0:
        ap.error(f"--episode must be positive; got {args.episode}")
    settings = SETTINGS if args.settings is None else tuple(_pair(ap, s) for s in args.settings)
    _check_tick(ap)
    gains = None if args.gains is None else _gains(ap, args.gains)
    X = registry.space("5d").from_unit(sobol_grid(5, args.n, seed=0))
    ref = simulate("simple_gears", X, episode_s=args.episode, nthread=args.nthread, gains=gains)
    rows = [{"level": "simple_gears", "gait_delay_ms": 0, "loop_delay_ms": 0, **summary(ref.dog, ref.cost, ref.dog)}]
    for gait, loop in settings:
        t0 = time.perf_counter()
        out = simulate("hardware", X, gait, loop, args.episode, args.nthread, gains)
        rows.append(
            {
                "level": "hardware",
                "gait_delay_ms": gait,
                "loop_delay_ms": loop,
                **summary(out.dog, out.cost, ref.dog),
                "wall_s": time.perf_counter() - t0,
            }
        )
    kp, kd = gains or (legs.TORQUE_LOOP_KP, legs.TORQUE_LOOP_KD)
    print(f"{args.n} Sobol points of the 5-D box, {args.episode:g} s episodes, torque loop K_P {kp:g}, K_D {kd:g}")
    print("level          gait ms  loop ms  walks  DoG>10  median  Pearson/Spearman vs simple_gears")
    for r in rows:
        print(
            f"{r['level']:<14} {r['gait_delay_ms']:>7}  {r['loop_delay_ms']:>7}  {r['walk_fraction']:5.1%}"
            f"  {r['dog_above_10']:6.1%}  {r['dog_median']:6.1f}  "
            f"{r['pearson_vs_simple_gears']:.3f} / {r['spearman_vs_simple_gears']:.3f}"
        )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(
            json.dumps(
                {"n": args.n, "episode_s": args.episode, "torque_loop_kp": kp, "torque_loop_kd": kd, "rows": rows},
                indent=1,
            )
            + "\n"
        )
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
