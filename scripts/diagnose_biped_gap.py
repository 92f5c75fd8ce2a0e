"""The biped's own gap: diagnose the cheaper simulator against recordings of the `hardware` level.

    python scripts/diagnose_biped_gap.py [--simulator simple_gears] [--out docs/results/diagnosis/biped_gap]

Four 6-s walks of the 5-D reactive controller (parameters within 10 % of nominal) on `hardware`
are recorded at the 1 kHz control rate: qpos, qvel (exactly ``(q_t - q_{t-1})/h``, which is how
MuJoCo's implicit-fast integrator relates them) and the motor commands as sent, with sensor
noise (1e-4 rad, 1e-2 rad/s) added. `dogbo diagnose` then sees only the simulator's MJCF and the
files. What `hardware` adds over `simple_gears` (dogbo/sim/robot.py): gear Coulomb friction and
viscous damping on the four rotor joints, a breakaway torque applied as a velocity-dependent
generalised force and the DC-motor torque-speed envelope; the simulator is given without the
levels' common 1 ms command delay (the diagnosis takes no history buffers), so that delay is part
of the gap too.
The envelope clips the command before it is logged, so it is not in these recordings.

With ``--simulator no_boom`` the recordings are written in the planar model's coordinates, as a
motion-capture system would give them: ``root_x`` the hip's arc length on the boom circle
(``R·yaw``), ``root_z`` its height change (``−R·sin(boom pitch)``), the torso pitch and every leg
joint as recorded; velocities are the differences of these positions. What the boom adds — its
mass and inertia carried along x and z, the counterweight, the roll it imposes — has no planar
counterpart, so the diagnosis can only locate it (or mis-name it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dogbo.diagnose import Recording, benchmark, diagnose, write_recording
from dogbo.sim.controllers import registry
from dogbo.sim.robot import BOOM_RADIUS_M, build_robot
from dogbo.sim.rollout import simulate


def record_hardware(out: Path, simulator: str, n: int = 4, duration_s: float = 6.0, seed: int = 0) -> list[Path]:
    space = registry.space("5d")
    rng = np.random.default_rng(seed)
    lo, hi = space.bounds
    x = np.clip(space.nominal_free()[None] * rng.uniform(0.9, 1.1, (n, space.dim)), lo, hi)
    ro = simulate("hardware", "5d", x, duration_s=duration_s, keep_qpos_every=1, keep_ctrl=True)
    to_model = coordinates(simulator)
    dt = 0.001
    files = []
    for i in range(n):
        q = ro.qpos[i]
        ok = np.isfinite(q).all(1)
        end = int(ok.sum()) if not ok.all() else len(q)
        q = to_model(q[:end])
        # row j: the state after j + 1 steps and the command computed from it (tick j + 1)
        rows = min(len(q) - 1, ro.ctrl.shape[1] - 1)
        v = (np.diff(q, axis=0) / dt)[:rows]
        u = ro.ctrl[i, 1 : rows + 1]
        qn = q[1 : rows + 1] + 1e-4 * rng.standard_normal((rows, q.shape[1]))
        vn = v + 1e-2 * rng.standard_normal(v.shape)
        rec = Recording(f"hardware_walk{i}", np.arange(len(v)) * dt, qn, vn, u)
        files.append(write_recording(out / "recordings" / f"hardware_walk{i}.parquet", rec))
        print(f"walk {i}: {len(v) * dt:.1f} s recorded (fall: {ro.fall_reason[i] or 'none'})")
    return files


def coordinates(simulator: str):
    """``hardware`` qpos (``T x nq``) → the simulator's qpos, matched by joint name."""
    hw, sim = build_robot("hardware").model, build_robot(simulator).model
    hw_names = [hw.joint(j).name for j in range(hw.njnt)]
    sim_names = [sim.joint(j).name for j in range(sim.njnt)]
    yaw, beta = hw_names.index("boom_yaw"), hw_names.index("boom_pitch")

    def convert(q: np.ndarray) -> np.ndarray:
        out = np.empty((len(q), sim.nq))
        for j, name in enumerate(sim_names):
            if name == "root_x":
                out[:, j] = BOOM_RADIUS_M * q[:, yaw]
            elif name == "root_z":
                out[:, j] = -BOOM_RADIUS_M * np.sin(q[:, beta])
            else:
                out[:, j] = q[:, hw_names.index(name)]
        return out

    assert hw.nq == hw.njnt and sim.nq == sim.njnt  # hinges and slides only
    return convert


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--simulator", default="simple_gears", choices=("simple_gears", "no_boom"))
    ap.add_argument("--out", help="default docs/results/diagnosis/biped_gap (simple_gears) or biped_gap_no_boom")
    ap.add_argument(
        "--extra-terms",
        nargs="+",
        default=[],
        choices=["contact_offset"],
        help="opt-in candidates (as `dogbo diagnose --extra-terms`); the output gets a suffix",
    )
    args = ap.parse_args(argv)
    out = Path(
        args.out or "docs/results/diagnosis/biped_gap" + ("" if args.simulator == "simple_gears" else "_no_boom")
    )
    (out / "recordings").mkdir(parents=True, exist_ok=True)
    files = record_hardware(out, args.simulator)
    model = out / f"{args.simulator}.xml"
    model.write_text(benchmark.simulator_xml(args.simulator))
    name = "diagnosis" + "".join(f"_{k}" for k in args.extra_terms)
    dg = diagnose(
        model,
        files[:3],
        out / name,
        heldout=files[3:],
        progress=lambda m: print(m, flush=True),
        extra_terms=args.extra_terms,
    )
    print(json.dumps({k: dg[k] for k in ("verdict", "effects", "unexplained", "fit")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
