"""The ATRIAS-like biped: fidelity levels built from one MJCF with ``mujoco.MjSpec``.

``assets/atrias.xml`` is the ``hardware`` level (boom with its masses, reflected rotor inertia,
gear friction, a 2 ms actuator transport delay); the cheaper levels are edits of that spec:

* ``simple_gears``: the rotor keeps its reflected inertia but the gear is an ideal, frictionless
  coupling (no Coulomb, viscous or breakaway friction, no transport delay, no motor
  torque-speed envelope: only the 699 N m clamp).
* ``no_boom``: ``simple_gears`` and the boom replaced by a planar root (x slide, z slide,
  pitch hinge), so the robot walks on a straight line with nothing attached.

:class:`Robot` bundles a compiled model with the index maps the controllers and the rollout need.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

LEVELS = ("hardware", "simple_gears", "no_boom")

# Facts of SPEC §4, named where they are used.
SPRING_STIFFNESS_NM_PER_RAD = 3500.0
GEAR_RATIO = 50.0
ROTOR_INERTIA_KGM2 = 1.5e-3
TORQUE_LIMIT_NM = 699.0
SEGMENT_LENGTH_M = 0.5
BOOM_RADIUS_M = 1.8161
PIVOT_HEIGHT_M = 0.93
GEAR_COULOMB_NM = 0.20  # per motor, after the gearbox
GEAR_BREAKAWAY_NM = 0.25
GEAR_VISCOUS_NMS = 0.001
ACTUATOR_DELAY_S = 0.001
# Motor electrics (SPEC §9): a torque-speed envelope no torque loop can cancel.
MOTOR_KT = 0.121  # N m / A (= back-EMF constant, V s / rad)
MOTOR_R_OHM = 0.052
SUPPLY_V = 50.0
CURRENT_LIMIT_A = 115.0

GRAVITY_MPS2 = 9.81

LEG_SIDES = ("left", "right")
ROBOT_BODIES = ("torso", "hip_left", "hip_right", "thigh_left", "shin_left", "thigh_right", "shin_right")


def asset_path(name: str = "atrias.xml") -> Path:
    """Path of a shipped asset (inside the installed package, or the source tree)."""
    try:
        path = Path(str(resources.files("dogbo.assets").joinpath(name)))
        if path.exists():
            return path
    except ModuleNotFoundError:
        pass
    path = Path(__file__).resolve().parents[2] / "assets" / name
    if not path.exists():
        raise FileNotFoundError(f"dogbo asset {name!r} not found (looked in the package and {path})")
    return path


def check_level(level: str) -> str:
    """Return ``level`` if it is a known fidelity level, else raise ``ValueError``."""
    if level not in LEVELS:
        raise ValueError(f"unknown fidelity level {level!r}; allowed: {', '.join(LEVELS)}")
    return level


def build_spec(level: str = "hardware") -> mujoco.MjSpec:
    """The MjSpec of a fidelity level, derived from the hardware MJCF."""
    check_level(level)
    spec = mujoco.MjSpec.from_file(str(asset_path()))
    if level == "hardware":
        return spec
    # simple gears: ideal, frictionless rotor-load coupling, no transport delay
    for side in LEG_SIDES:
        for motor in ("a", "b"):
            joint = spec.joint(f"rotor_{motor}_{side}")
            joint.frictionloss = 0.0
            joint.damping[0] = 0.0
    if level == "simple_gears":
        return spec
    # no boom: delete the boom's joints and geoms; the torso gets a planar root instead
    for name in ("boom_yaw", "boom_pitch"):
        spec.delete(spec.joint(name))
    for name in ("yaw_shaft", "tube"):
        spec.delete(spec.geom(name))
    torso = spec.body("torso")
    first = torso.first_joint()
    # planar root: x and z slides inserted before the pitch hinge
    pitch_name = first.name
    spec.delete(first)
    torso.add_joint(name="root_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    torso.add_joint(name="root_z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    torso.add_joint(name=pitch_name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
    # the side camera follows the torso instead of the (now fixed) boom
    spec.delete(spec.camera("side"))
    torso.add_camera(
        name="side", pos=[0, -4.0, 0.07], xyaxes=[1, 0, 0, 0, 0, 1], fovy=40, mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACK
    )
    return spec


@dataclasses.dataclass(frozen=True)
class Robot:
    """A compiled fidelity level with the index maps controllers and rollouts use.

    Index arrays are into ``qpos``/``qvel`` (all joints are 1-DoF here, so they coincide).
    Leg arrays are ordered (left, right).
    """

    level: str
    model: mujoco.MjModel
    boom: bool
    root: np.ndarray  # qpos indices of the root: (yaw, boom pitch, torso pitch) or (x, z, pitch)
    thigh: np.ndarray  # (2,)
    knee: np.ndarray  # (2,)
    rotor_a: np.ndarray  # (2,)
    rotor_b: np.ndarray  # (2,)
    act_a: np.ndarray  # (2,) actuator indices of motor A (thigh) per leg
    act_b: np.ndarray  # (2,)
    motor_envelope: bool  # apply the DC-motor torque-speed envelope (hardware only)
    breakaway_nm: float  # extra static friction above Coulomb on each rotor (output side)
    com_offset_m: float  # torso-frame height of the upper body's CoM above the hip
    mass_kg: float  # robot mass (without boom)

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def planar(self, qpos: np.ndarray, qvel: np.ndarray) -> PlanarState:
        """Sagittal-plane state of ``nsim`` simulations from ``qpos``/``qvel`` (``nsim x nq``).

        On the boom the hip moves on a circle: ``x`` is the arc length travelled by the hip
        (m), ``z`` its height. Leg angles are relative to the torso.
        """
        r0, r1, r2 = self.root
        if self.boom:
            yaw, beta = qpos[:, r0], qpos[:, r1]
            radius = BOOM_RADIUS_M * np.cos(beta)
            x, z = BOOM_RADIUS_M * yaw, PIVOT_HEIGHT_M - BOOM_RADIUS_M * np.sin(beta)
            xd, zd = radius * qvel[:, r0], -radius * qvel[:, r1]
        else:
            x, z = qpos[:, r0], PIVOT_HEIGHT_M + qpos[:, r1]
            xd, zd = qvel[:, r0], qvel[:, r1]
        return PlanarState(
            x=x,
            z=z,
            pitch=qpos[:, r2],
            xd=xd,
            zd=zd,
            pitchd=qvel[:, r2],
            thigh=qpos[:, self.thigh],
            knee=qpos[:, self.knee],
            thighd=qvel[:, self.thigh],
            kneed=qvel[:, self.knee],
            rotor_a=qpos[:, self.rotor_a],
            rotor_b=qpos[:, self.rotor_b],
            rotor_ad=qvel[:, self.rotor_a],
            rotor_bd=qvel[:, self.rotor_b],
        )


@dataclasses.dataclass
class PlanarState:
    """Sagittal-plane state of a batch; scalars ``(nsim,)``, legs ``(nsim, 2)`` (left, right)."""

    x: np.ndarray
    z: np.ndarray
    pitch: np.ndarray
    xd: np.ndarray
    zd: np.ndarray
    pitchd: np.ndarray
    thigh: np.ndarray
    knee: np.ndarray
    thighd: np.ndarray
    kneed: np.ndarray
    rotor_a: np.ndarray
    rotor_b: np.ndarray
    rotor_ad: np.ndarray
    rotor_bd: np.ndarray


def build_robot(level: str = "hardware") -> Robot:
    """Compile a fidelity level and gather its index maps."""
    spec = build_spec(level)
    model = spec.compile()
    boom = level != "no_boom"
    jid = lambda name: model.joint(name).qposadr[0]  # noqa: E731
    root_names = ("boom_yaw", "boom_pitch", "torso_pitch") if boom else ("root_x", "root_z", "torso_pitch")
    torso = model.body("torso").id
    mass = float(model.body_subtreemass[torso])
    upper = [model.body(n).id for n in ("torso", "hip_left", "hip_right")]
    upper_mass = model.body_mass[upper].sum()
    com_offset = float((model.body_mass[upper] * model.body_ipos[upper][:, 2]).sum() / upper_mass)
    return Robot(
        level=level,
        model=model,
        boom=boom,
        root=np.array([jid(n) for n in root_names]),
        thigh=np.array([jid(f"thigh_{s}") for s in LEG_SIDES]),
        knee=np.array([jid(f"knee_{s}") for s in LEG_SIDES]),
        rotor_a=np.array([jid(f"rotor_a_{s}") for s in LEG_SIDES]),
        rotor_b=np.array([jid(f"rotor_b_{s}") for s in LEG_SIDES]),
        act_a=np.array([model.actuator(f"motor_a_{s}").id for s in LEG_SIDES]),
        act_b=np.array([model.actuator(f"motor_b_{s}").id for s in LEG_SIDES]),
        motor_envelope=level == "hardware",
        breakaway_nm=(GEAR_BREAKAWAY_NM - GEAR_COULOMB_NM) * GEAR_RATIO if level == "hardware" else 0.0,
        com_offset_m=com_offset * upper_mass / mass,
        mass_kg=mass,
    )


def motor_torque_limit(rotor_speed: np.ndarray) -> np.ndarray:
    """Output-side torque available from the DC motor at an output speed (rad/s), N m.

    The amplifier limits the current to 115 A (≈ 699 N m after the gear); above the speed where
    the back-EMF eats the supply, the available current falls as (V - Kb·ω_motor) / R.
    """
    w_motor = np.abs(rotor_speed) * GEAR_RATIO
    current = np.clip((SUPPLY_V - MOTOR_KT * w_motor) / MOTOR_R_OHM, 0.0, CURRENT_LIMIT_A)
    return np.minimum(current * MOTOR_KT * GEAR_RATIO, TORQUE_LIMIT_NM)
