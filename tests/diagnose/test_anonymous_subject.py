"""The benchmark's model with unnamed elements: dm_control's cheetah with its names stripped.

Built from the installed dm_control XML (:func:`dogbo.diagnose.benchmark.anonymous_xml`); its
default classes set damping, armature and springs per joint. Candidates, twins, the corrected
model and the report address its elements by type and index.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dogbo.diagnose import benchmark as B
from dogbo.diagnose import candidates as C
from dogbo.diagnose import diagnose, twins, write_recording
from dogbo.diagnose.names import label, name_of
from dogbo.diagnose.pipeline import write_corrected
from dogbo.diagnose.residual import matched_model

pytest.importorskip("dm_control")
FOOT = "actuator #2 (joint bfoot)"


@pytest.fixture(scope="module")
def subject():
    s = B.suite_subject("cheetah_anon")
    return s, mujoco.MjModel.from_xml_path(str(s.xml))


def test_names_are_stripped_and_default_classes_kept(subject):
    _, model = subject
    named = mujoco.MjModel.from_xml_path(str(B.suite_subject("cheetah").xml))
    assert not any(name_of(model, "actuator", a) for a in range(model.nu))
    assert not any(name_of(model, "geom", g) for g in range(model.ngeom))
    assert not any(name_of(model, "body", b) for b in range(1, model.nbody))
    assert [name_of(model, "joint", j) for j in range(3)] == ["", "", ""]  # the floating base
    assert label(model, "actuator", 2) == FOOT and label(model, "geom", 0) == "geom #0 (on world)"
    assert label(model, "body", 3) == "body #3 (joint bshin)"
    for field in ("dof_damping", "dof_armature", "jnt_stiffness", "body_mass", "actuator_gear", "geom_friction"):
        np.testing.assert_allclose(getattr(model, field), getattr(named, field), rtol=1e-5, err_msg=field)
    lib = C.library(model, np.tile(model.qpos0, (3, 1)), np.ones((3, model.nv)), B.REC_DT)
    targets = {(c.kind, c.target) for c in lib}
    assert ("actuator_gain", FOOT) in targets and ("mass", "body #3 (joint bshin)") in targets
    assert ("ground_friction", "geom #0 (on world)") in targets
    assert not any(c.target.startswith(("joint #0", "joint #1", "joint #2")) for c in lib)


def test_corrected_model_is_written_by_index(subject, tmp_path):
    s, model = subject
    effects = [
        {"kind": "actuator_gain", "target": FOOT, "value": 0.8},
        {"kind": "mass", "target": "body #3 (joint bshin)", "value": 2.0 * model.body_mass[3]},
        {"kind": "ground_friction", "target": "geom #0 (on world)", "value": 0.2},
        {"kind": "damping", "target": "bshin", "value": 9.0},
    ]
    out = write_corrected(s.xml, effects, 0.002, tmp_path / "corrected.xml")
    fixed = mujoco.MjModel.from_xml_path(str(out))
    np.testing.assert_allclose(fixed.actuator_gear[:, 0], model.actuator_gear[:, 0] * [1, 1, 0.8, 1, 1, 1])
    assert fixed.body_mass[3] == pytest.approx(2.0 * model.body_mass[3])
    np.testing.assert_allclose(np.delete(fixed.body_mass, 3), np.delete(model.body_mass, 3))
    assert fixed.geom_friction[0, 0] == pytest.approx(0.2)
    assert fixed.dof_damping[4] == pytest.approx(9.0) and fixed.jnt_stiffness[4] == pytest.approx(180.0)
    assert fixed.opt.timestep == pytest.approx(0.002)


@pytest.mark.slow
def test_unnamed_actuator_gain_on_the_anonymous_cheetah_end_to_end(subject, tmp_path):
    """A foot motor at 0.75 of its gear: named by label, reported, written by index."""
    s, nominal = subject
    m, _, _ = matched_model(nominal, B.REC_DT)
    tw = twins.build_twin(str(s.xml), nominal, twins.Hidden("actuator_gain", FOOT, 1.0, 0.75), float(m.opt.timestep))
    rng = np.random.default_rng(0)
    files = [
        write_recording(
            tmp_path / "rec" / f"r{i}.csv",
            twins.record(tw, twins.pd_gait(nominal, i), *s.start(nominal, i), 3.0, B.REC_DT, rng, name=f"r{i}"),
        )
        for i in range(4)
    ]
    dg = diagnose(s.xml, files[:3], tmp_path / "diag", heldout=files[3:], nthread=1)
    assert dg["verdict"] == "named", dg["selection"]["trace"]
    top = dg["effects"][0]
    assert (top["kind"], top["target"]) == ("actuator_gain", FOOT) and top["value"] == pytest.approx(0.75, rel=0.05)
    assert FOOT in (tmp_path / "diag" / "report.md").read_text()
    fixed = mujoco.MjModel.from_xml_path(str(tmp_path / "diag" / "corrected_model.xml"))
    np.testing.assert_allclose(fixed.actuator_gear[2, 0], nominal.actuator_gear[2, 0] * top["value"], rtol=1e-6)
