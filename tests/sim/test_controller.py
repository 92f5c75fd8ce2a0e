import numpy as np
import pytest

from dogbo.sim.controllers import legs, registry


@pytest.mark.parametrize("name,dim", [("5d", 5), ("9d", 9)])
def test_param_space(name, dim):
    sp = registry.space(name)
    assert sp.dim == dim
    lo, hi = sp.bounds
    assert np.all(lo < hi)
    u = np.random.default_rng(0).random((50, dim))
    x = sp.from_unit(u)
    assert np.all((x >= lo) & (x <= hi))
    assert np.allclose(sp.to_unit(x), u)
    full = sp.full(x)
    assert full.shape == (50, 9)
    assert np.allclose(full[:, :dim], x)
    if dim == 5:  # fixed: theta_des 0, z_des 0.95, kpz 3000, kdz 300
        assert np.allclose(full[:, 5:], [0.0, 0.95, 3000.0, 300.0])


def test_bounds_of_spec():
    lo, hi = registry.space("9d").bounds
    assert np.allclose(lo, [0, 0.1, 0, -1000, -200, -0.3927, 0.7, 1000, 100])
    assert np.allclose(hi, [1, 0.7, 0.1, -200, -50, 0.7854, 1.2, 3500, 350])


def test_bad_parameters():
    sp = registry.space("5d")
    with pytest.raises(ValueError, match="takes 5 parameters"):
        sp.check(np.zeros(9))
    x = sp.nominal_free()
    x[1] = 0.9
    with pytest.raises(ValueError, match=r"t_step_s = 0.9 .*\[0.1, 0.7\]"):
        sp.check(x)
    x[1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        sp.check(x)
    with pytest.raises(ValueError, match="unknown controller '7d'; allowed: 5d, 9d"):
        registry.space("7d")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        sp.from_unit(np.full((1, 5), 1.5))


def test_leg_kinematics_roundtrip_and_jacobian():
    rng = np.random.default_rng(1)
    px, pz = rng.uniform(-0.3, 0.3, 100), -rng.uniform(0.6, 0.85, 100)
    a, b = legs.inverse_kinematics(px, pz)
    fx, fz = legs.foot_position(a, b)
    assert np.allclose(fx, px) and np.allclose(fz, pz)
    # virtual work: τ·δa = -F·δp for a small motion, the transpose of the Jacobian
    F = rng.normal(size=(2, 100)) * 100
    ta, tb = legs.force_to_torque(a, b, F[0], F[1])
    eps = 1e-6
    dxa, dza = legs.foot_position(a + eps, b)
    dxb, dzb = legs.foot_position(a, b + eps)
    assert np.allclose(ta, -((dxa - fx) * F[0] + (dza - fz) * F[1]) / eps, atol=1e-3)
    assert np.allclose(tb, -((dxb - fx) * F[0] + (dzb - fz) * F[1]) / eps, atol=1e-3)
