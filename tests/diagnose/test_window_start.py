"""The window test's nested start: a trial never starts where the windows fit worse than without it."""

from __future__ import annotations

import types

import pytest

from dogbo.diagnose import multistep as ms


class _Costs:
    """Stands in for :class:`~dogbo.diagnose.multistep.Windows`: a window cost of the trial's theta."""

    def __init__(self, cost_of):
        self.cost_of, self.asked = cost_of, []

    def cost(self, terms):
        theta = terms[-1][1]
        self.asked.append(theta)
        return self.cost_of(theta)


CAND = types.SimpleNamespace(kind="ground_damping", target="floor")


def _start(cost_of, theta, base):
    fake = _Costs(cost_of)
    [(c, start)] = ms.Windows._nested_start(fake, [], CAND, theta, base)
    assert c is CAND
    return start, fake.asked


def test_a_start_no_worse_than_the_model_without_the_trial_is_kept():
    start, asked = _start(lambda th: 90.0, -0.9, base=100.0)
    assert start == -0.9 and asked == [-0.9]


def test_a_diverging_start_is_halved_toward_the_nominal_value_until_it_fits():
    # the windows diverge below x 0.4 (theta < -0.6): -0.9 fails, -0.45 fits
    start, asked = _start(lambda th: 1e9 if th < -0.6 else 80.0, -0.9, base=100.0)
    assert start == pytest.approx(-0.45) and asked == pytest.approx([-0.9, -0.45])


def test_the_halvings_are_bounded():
    start, asked = _start(lambda th: 1e9, -0.8, base=100.0)
    assert len(asked) == ms.START_HALVINGS
    assert start == pytest.approx(-0.8 / 2**ms.START_HALVINGS)


def test_a_ground_damping_started_at_its_bound_is_found_on_the_windows(monkeypatch):
    """A cheetah contact damping ratio x 0.47 (benchmark twin dev5 10302, names stripped): its
    one-step estimate sits at the library's bound, x 0.1, where the windows diverge. Started there
    the window fit ends far worse than the model without it; from the nested start it gains more
    than the window bar, at a damping ratio between the truth and the nominal one."""
    pytest.importorskip("dm_control")
    import mujoco

    from dogbo.diagnose import benchmark as B
    from dogbo.diagnose import candidates as C
    from dogbo.diagnose.fit import WINDOW_ACCEPT
    from dogbo.diagnose.residual import matched_model

    sub = B.suite_subject("cheetah_anon")
    nominal = mujoco.MjModel.from_xml_path(str(sub.xml))
    twin, recs = B.make_twin(sub, nominal, 10302, B.pilot(sub, nominal), B.GROUND_CYCLE, stratified=True)
    assert twin.hidden.kind == "ground_damping" and twin.hidden.value == pytest.approx(0.472, abs=1e-3)
    m, _, _ = matched_model(nominal, B.REC_DT)
    train = recs[:3]
    cand = next(c for c in C.library(m, train[0].qpos, train[0].qvel, B.REC_DT) if c.kind == "ground_damping")
    win = ms.Windows(m, train, 1e-4, 1e-2, nthread=1)
    try:
        [(gain, theta, _, _)] = win.test([], [(cand, -0.9)])
        monkeypatch.setattr(ms, "START_HALVINGS", 0)  # started where the one-step screen left it
        [(gain_at_bound, _, _, _)] = win.test([], [(cand, -0.9)])
    finally:
        win.close()
    assert gain_at_bound < 0
    assert gain > WINDOW_ACCEPT
    assert twin.hidden.value < 1.0 + theta < 1.0
