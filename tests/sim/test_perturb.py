import numpy as np
import pytest
from mujoco.batch import Batch

from dogbo.sim import perturb
from dogbo.sim.robot import ROBOT_BODIES, build_robot


@pytest.mark.parametrize("p", [0.0, 0.2, 0.4, 0.6])
def test_draws_in_bounds_and_reproducible(p):
    f = perturb.draw_factors(p, np.arange(200))
    assert f.shape == (200, len(perturb.FACTOR_NAMES))
    assert f.min() >= 1 - p and f.max() <= 1 + p
    assert np.array_equal(f, perturb.draw_factors(p, np.arange(200)))
    if p > 0:
        # spread fills the interval and rows differ
        assert f.min() < 1 - 0.9 * p and f.max() > 1 + 0.9 * p
        assert not np.allclose(f[0], f[1])
        # a robot's draw depends on its seed only, not on the batch
        assert np.array_equal(perturb.draw_factors(p, [7])[0], f[7])


def test_bad_perturbation():
    with pytest.raises(ValueError, match="perturbation"):
        perturb.draw_factors(1.5, [0])
    with pytest.raises(ValueError):
        perturb.draw_factors(float("nan"), [0])


def test_applied_per_simulation():
    robot = build_robot("hardware")
    m = robot.model
    f = perturb.draw_factors(0.6, [1, 2, 3])
    batch = Batch(m, 3, nthread=1)
    perturb.apply_factors(batch, robot, f)
    torso = m.body("torso").id
    i = perturb.FACTOR_NAMES.index("torso_mass")
    assert np.allclose(batch.expanded("body_mass")[:, torso], m.body_mass[torso] * f[:, i])
    j = perturb.FACTOR_NAMES.index("torso_com")
    assert np.allclose(batch.expanded("body_ipos")[:, torso], m.body_ipos[torso] * f[:, j, None])
    k = perturb.FACTOR_NAMES.index("ground_stiffness")
    assert np.allclose(batch.expanded("pair_solref")[:, :, 0], m.pair_solref[:, 0] * f[:, k, None])
    k = perturb.FACTOR_NAMES.index("actuator_delay")
    assert np.allclose(batch.expanded("actuator_delay"), m.actuator_delay * f[:, k, None])
    # every link is perturbed
    assert len(ROBOT_BODIES) * 3 + 3 == len(perturb.FACTOR_NAMES)
