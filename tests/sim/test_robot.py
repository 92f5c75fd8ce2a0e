"""The robot model: every level compiles and keeps the physical facts of SPEC §4."""

import mujoco
import numpy as np
import pytest

from dogbo.sim import robot as R


@pytest.fixture(scope="module", params=R.LEVELS)
def level_robot(request):
    return R.build_robot(request.param)


def test_levels_compile_and_weigh_62_6_kg(level_robot):
    assert level_robot.model.nu == 4
    assert level_robot.mass_kg == pytest.approx(62.6, abs=0.05)
    m = level_robot.model
    for name, kg in [("torso", 21.9), ("thigh_left", 0.69 + 0.46), ("shin_right", 0.75 + 0.44)]:
        assert m.body(name).mass[0] == pytest.approx(kg)
    # hip assembly (18 kg) = hip body + its two rotors
    hip = m.body("hip_left").mass[0] + m.body("rotor_a_left").mass[0] + m.body("rotor_b_left").mass[0]
    assert hip == pytest.approx(18.0)


def test_series_elastic_actuators(level_robot):
    m = level_robot.model
    assert np.allclose(m.tendon_stiffness, R.SPRING_STIFFNESS_NM_PER_RAD)
    for side in R.LEG_SIDES:
        for motor in "ab":
            dof = m.joint(f"rotor_{motor}_{side}").dofadr[0]
            # reflected rotor inertia through the 50:1 gear
            assert m.dof_armature[dof] == pytest.approx(R.ROTOR_INERTIA_KGM2 * R.GEAR_RATIO**2)
            act = m.actuator(f"motor_{motor}_{side}")
            assert np.allclose(act.ctrlrange, [-R.TORQUE_LIMIT_NM, R.TORQUE_LIMIT_NM])
            assert np.allclose(act.forcerange, [-R.TORQUE_LIMIT_NM, R.TORQUE_LIMIT_NM])


def test_spring_torque_is_3500_per_rad():
    r = R.build_robot("no_boom")
    m, d = r.model, mujoco.MjData(r.model)
    d.qpos[r.rotor_a[0]] = 0.01  # rotor ahead of the thigh by 10 mrad
    mujoco.mj_forward(m, d)
    tendon = m.tendon("spring_a_left").id
    assert d.ten_length[tendon] == pytest.approx(0.01)
    assert d.qfrc_passive[r.rotor_a[0]] == pytest.approx(-35.0)
    assert d.qfrc_passive[r.thigh[0]] == pytest.approx(35.0)


def test_gear_friction_only_on_hardware():
    hw, sg = R.build_robot("hardware"), R.build_robot("simple_gears")
    dof = hw.model.joint("rotor_a_left").dofadr[0]
    assert hw.model.dof_frictionloss[dof] == pytest.approx(R.GEAR_BREAKAWAY_NM * R.GEAR_RATIO)
    assert hw.model.dof_damping[dof] == pytest.approx(R.GEAR_VISCOUS_NMS * R.GEAR_RATIO**2)
    assert np.allclose(hw.model.actuator_delay, R.ACTUATOR_DELAY_S)
    assert hw.motor_envelope and hw.breakaway_nm == pytest.approx(2.5)
    assert sg.model.dof_frictionloss[dof] == 0 and sg.model.dof_damping[dof] == 0
    # the 1 ms command delay is the controller's, not the gear's: every level has it
    assert np.allclose(sg.model.actuator_delay, R.ACTUATOR_DELAY_S)
    assert not sg.motor_envelope and sg.breakaway_nm == 0


def test_no_boom_has_planar_root_and_no_boom_mass():
    nb, hw = R.build_robot("no_boom"), R.build_robot("hardware")
    names = [nb.model.joint(i).name for i in range(nb.model.njnt)]
    assert names[:3] == ["root_x", "root_z", "torso_pitch"]
    assert "boom_yaw" not in names
    assert hw.model.body("boom_tube").subtreemass[0] == pytest.approx(nb.model.body("boom_tube").subtreemass[0] + 4.49)
    with pytest.raises(KeyError):
        nb.model.geom("tube")


def test_ground_friction_and_compliance():
    m = R.build_robot("hardware").model
    assert np.allclose(m.pair_friction[:, 0], 0.9)
    assert np.all(m.pair_solref[:, 0] < 0)  # direct stiffness form


def test_unknown_level():
    with pytest.raises(ValueError, match="hardware, simple_gears, no_boom"):
        R.build_robot("real_robot")


def test_motor_envelope():
    slow = R.motor_torque_limit(np.array([0.0, 5.0]))
    assert np.allclose(slow, R.TORQUE_LIMIT_NM, rtol=0.01)
    # above ~7.3 rad/s the back-EMF eats the supply; no torque at the no-load speed
    fast = R.motor_torque_limit(np.array([7.6, R.SUPPLY_V / R.MOTOR_KT / R.GEAR_RATIO]))
    assert fast[0] < 0.8 * R.TORQUE_LIMIT_NM and fast[1] == pytest.approx(0.0, abs=1e-6)
