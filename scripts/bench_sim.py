"""Benchmark of batched closed-loop simulation against MuJoCo's open-loop ``mujoco.rollout``.

Measured side by side in one run, on the same model (``hardware``) and thread count:

* closed-loop throughput of a batched controller (``--controller``: the 5-D reactive controller, or
  the 50-D VNMC from its handover state) in simulation steps per second,
* open-loop ``mujoco.rollout`` throughput from the same start state, replaying the commands the
  controller sent (so contacts and joint motion are the same kind),
* their ratio (goals: at 1,024 simulations >= 0.7 for 5-D, >= 0.5 for the VNMC; at BO's batch sizes
  >= 0.5 at 50 simulations and >= 0.35 at 10),
* the projected wall time of the controller's map of 5 s episodes (5-D: 20,000 points, goal <= 10
  min; 50-D: 200,000 points, goal <= 60 min) from a Sobol sample simulated exactly as the map
  builder does, and the peak memory (goal <= 2 GB);
* with ``--workers N``: the same sample built by ``maps.build_map`` in one process with ``--nthread``
  MuJoCo threads and in N processes with one thread each, alternated ``--repeat`` times, and the
  map time projected from each.

    python scripts/bench_sim.py [--controller 5d|50d] [--nsim 1024] [--nthread 2] [--map-sample 2000]
                                [--workers 2]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
import warnings

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from scipy.stats import qmc

from dogbo.maps import features as maps
from dogbo.sim import rollout
from dogbo.sim.controllers import registry


def compare_workers(ctrl: str, level: str, args, map_size: int, goal_min: float) -> None:
    """Build the same Sobol sample as a map in one process and in ``args.workers``, alternately."""
    spec = maps.MapSpec(ctrl, level, grid_size=args.map_sample, episode_s=rollout.MAP_EPISODE_S)
    configs = [(1, args.nthread), (args.workers, 1)]
    walls: dict[tuple[int, int], list[float]] = {c: [] for c in configs}
    ref = None
    for rep in range(args.repeat):
        for workers, nthread in configs if rep % 2 == 0 else configs[::-1]:
            with tempfile.TemporaryDirectory() as cache:
                t0 = time.perf_counter()
                data = maps.build_map(
                    spec, cache, shard_size=args.chunk, nthread=nthread, workers=workers, progress=False
                )
                walls[(workers, nthread)].append(time.perf_counter() - t0)
            if ref is None:
                ref = data
            elif not (np.array_equal(ref.dog, data.dog) and np.array_equal(ref.cost, data.cost)):
                raise SystemExit("map values differ between worker configurations")
    for (workers, nthread), w in walls.items():
        med = float(np.median(w))
        print(
            f"map build, {workers} process(es) x {nthread} MuJoCo thread(s): {args.map_sample} points in "
            f"{', '.join(f'{x:.1f}' for x in w)} s (median {med:.1f}) -> projected {map_size}-point map "
            f"{med * map_size / args.map_sample / 60:.1f} min (goal <= {goal_min:g} min)"
        )
    a, b = (float(np.median(walls[c])) for c in configs)
    print(
        f"speed-up of {args.workers} processes x 1 thread over 1 process x {args.nthread} threads: "
        f"{a / b:.2f} (median of {args.repeat}, alternated; values identical)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", default="5d", choices=["5d", "9d", "50d"])
    ap.add_argument("--nsim", type=int, default=1024)
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated time per episode of the throughput test")
    ap.add_argument("--map-sample", type=int, default=2000, help="Sobol points simulated for the map projection")
    ap.add_argument(
        "--map-size",
        type=int,
        default=0,
        help="grid of the map to project (default: 5d 20,000, 9d 100,000, 50d 200,000)",
    )
    ap.add_argument("--chunk", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved closed/open throughput runs")
    ap.add_argument("--workers", type=int, default=0, help="also compare map builds in this many processes")
    ap.add_argument("--skip-throughput", action="store_true", help="only the map projections")
    args = ap.parse_args()

    level, ctrl = "hardware", args.controller  # the map builder's case
    map_size = args.map_size or {"5d": 20000, "9d": 100000, "50d": 200000}[ctrl]
    goals = {"5d": (0.7, 10.0), "9d": (0.7, 50.0), "50d": (0.5, 60.0)}[ctrl]
    robot = rollout.get_robot(level)
    m = robot.model
    space = registry.space(ctrl)
    x = np.tile(space.nominal_free(), (args.nsim, 1))  # all walk: the batch stays full

    # map projection: a Sobol sample of the 5-D box, 5 s episodes, in chunks as the map builder
    with warnings.catch_warnings():  # Sobol balance is best at powers of 2; any n is fine here
        warnings.simplefilter("ignore", UserWarning)
        u = qmc.Sobol(space.dim, scramble=True, seed=0).random(args.map_sample)
    xs = space.from_unit(u)
    t0, c0 = time.perf_counter(), time.process_time()
    steps = 0
    walked = 0
    for i in range(0, args.map_sample, args.chunk):
        r = rollout.simulate(
            robot, ctrl, xs[i : i + args.chunk], duration_s=rollout.MAP_EPISODE_S, nthread=args.nthread
        )
        steps += r.sim_steps
        walked += int(r.outcome.walked.sum())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    projected = wall * map_size / args.map_sample
    print(
        f"map sample: {args.map_sample} points in {wall:.1f} s ({steps / wall:,.0f} steps/s, "
        f"{walked / args.map_sample:.1%} walked)"
    )
    print(
        f"projected {map_size}-point {ctrl} map of 5 s episodes on {args.nthread} threads: "
        f"{projected / 60:.1f} min (goal <= {goals[1]:g} min)"
    )
    # on a shared machine the wall time also counts other processes; the CPU time (all threads)
    # does not: a free 2-core machine needs between cpu/2 (all parallel) and cpu (all serial)
    print(
        f"map sample CPU time (all threads): {cpu:.1f} s -> projected {map_size}-point map: "
        f"{cpu * map_size / args.map_sample / 60:.1f} CPU-min, i.e. {cpu * map_size / args.map_sample / 120:.1f}-"
        f"{cpu * map_size / args.map_sample / 60:.1f} min on {args.nthread} free threads"
    )
    print(f"peak memory (process RSS): {peak_gb:.2f} GB (goal <= 2 GB)")

    if args.workers:
        compare_workers(ctrl, level, args, map_size, goals[1])
    if args.skip_throughput:
        return

    # warm-up (imports, first-call costs)
    rollout.simulate(robot, ctrl, x[:8], duration_s=0.05, nthread=args.nthread)

    # the commands of one closed-loop episode, replayed open loop in every simulation
    rec = rollout.simulate(robot, ctrl, x[:1], duration_s=args.seconds, nthread=1, keep_ctrl=True)
    controls = rec.ctrl[:1]
    start = registry.make(ctrl, robot, x[:1])  # the VNMC starts from its handover state
    q0, v0 = start.start_state() if hasattr(start, "start_state") else rollout.initial_state(robot)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q0, v0
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    s0 = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, s0, spec)
    datas = [mujoco.MjData(m) for _ in range(args.nthread)]
    nstep = controls.shape[1]
    # outputs preallocated once and reused: the timing covers simulation, not page faults
    chunk = min(args.nsim, 256)
    init = np.tile(s0, (chunk, 1))
    state = np.empty((chunk, nstep, s0.size))
    sens = np.empty((chunk, nstep, m.nsensordata))
    mj_rollout.rollout(m, datas, init, controls, nstep=nstep, state=state, sensordata=sens)  # warm-up

    def closed_loop() -> float:
        t0 = time.perf_counter()
        r = rollout.simulate(robot, ctrl, x, duration_s=args.seconds, nthread=args.nthread)
        return r.sim_steps / (time.perf_counter() - t0)

    def open_loop() -> float:
        t0 = time.perf_counter()
        n = 0
        for _ in range(0, args.nsim, chunk):
            mj_rollout.rollout(m, datas, init, controls, nstep=nstep, state=state, sensordata=sens)
            n += chunk * nstep
        return n / (time.perf_counter() - t0)

    print(f"model {level}, controller {ctrl}, {args.nsim} simulations x {nstep} steps, {args.nthread} threads")
    ratios = []
    for rep in range(args.repeat):  # interleaved, so both see the same machine load
        c, o = closed_loop(), open_loop()
        ratios.append(c / o)
        print(
            f"  run {rep + 1}: closed-loop batched (dogbo) {c:10,.0f} steps/s | open-loop mujoco.rollout "
            f"{o:10,.0f} steps/s | ratio {c / o:.3f}"
        )
    goal = goals[0] if args.nsim >= 1000 else (0.5 if args.nsim >= 50 else 0.35)
    med = float(np.median(ratios))
    print(f"ratio closed / open (median of {args.repeat}): {med:.3f}   (goal >= {goal:g} at {args.nsim} simulations)")


if __name__ == "__main__":
    main()
