"""Tests for dogbo.sim.gait on hand-built synthetic gaits with known answers."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from dogbo.sim import gait
from dogbo.sim.gait import (
    GaitOutcome,
    GaitSignals,
    dog_features,
    evaluate,
    segment_steps,
    walking_cost,
)

# Any RuntimeWarning (e.g. from NaN padding) is a failure.
pytestmark = pytest.mark.filterwarnings("error")

DT = 0.001
T = 1000  # 1 s at 1 kHz
DURATION = T * DT
ONSETS = (100, 300, 500, 700, 900)  # -> 4 complete steps of 200 samples
DS_LEN = 10  # double-stance samples after each onset


def make_episode(
    onsets: Sequence[int] = ONSETS,
    n: int = T,
    ds_len: int = DS_LEN,
    swing_h: float = 0.15,
    vx: float = 0.8,
    com_z: np.ndarray | None = None,
    pitch: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """One episode: left foot always down, right foot down only in double stance.

    The right foot is lifted to ``swing_h`` outside double stance, so the
    per-step clearance equals ``swing_h`` exactly.
    """
    contact = np.zeros((n, 2), dtype=bool)
    contact[:, 0] = True
    for o in onsets:
        contact[o : o + ds_len, 1] = True
    foot_z = np.zeros((n, 2))
    foot_z[~contact[:, 1], 1] = swing_h
    v = np.full(n, vx, dtype=float) if np.isscalar(vx) else np.asarray(vx, float)
    com_x = 0.3 + np.concatenate([[0.0], np.cumsum(v[:-1]) * DT])
    return dict(
        com_x=com_x,
        com_z=np.full(n, 0.9) if com_z is None else com_z,
        com_vx=v,
        pitch=np.zeros(n) if pitch is None else pitch,
        foot_z=foot_z,
        contact=contact,
    )


def batch(
    episodes: list[dict[str, np.ndarray]],
    n_valid=None,
    fell=None,
    diverged=None,
    dt: float = DT,
    duration: float = DURATION,
    dtype=np.float64,
) -> GaitSignals:
    nsim = len(episodes)
    st = {k: np.stack([e[k] for e in episodes]) for k in episodes[0]}
    for k in ("com_x", "com_z", "com_vx", "pitch", "foot_z"):
        st[k] = st[k].astype(dtype)
    n = st["com_x"].shape[1]
    return GaitSignals(
        dt=dt,
        duration_s=duration,
        n_valid=np.full(nsim, n) if n_valid is None else np.asarray(n_valid),
        fell=np.zeros(nsim, bool) if fell is None else np.asarray(fell, bool),
        diverged=np.zeros(nsim, bool) if diverged is None else np.asarray(diverged, bool),
        **st,
    )


def one(ep=None, **kw) -> GaitSignals:
    return batch([make_episode() if ep is None else ep], **kw)


# --------------------------------------------------------------------------- segmentation


def test_segment_steps_cuts_at_onsets_and_drops_last_interval():
    s = one()
    seg = segment_steps(s.contact, s.n_valid)
    assert seg.sim.tolist() == [0, 0, 0, 0]
    assert seg.start.tolist() == [100, 300, 500, 700]
    assert seg.stop.tolist() == [300, 500, 700, 900]


def test_onset_at_first_sample_counts():
    # Double stance at t=0: the sample before the episode counts as "not double stance".
    s = one(make_episode(onsets=(0, 200, 400)))
    seg = segment_steps(s.contact, s.n_valid)
    assert seg.start.tolist() == [0, 200]
    assert seg.stop.tolist() == [200, 400]


def test_long_double_stance_is_one_onset():
    ep = make_episode(onsets=(100, 300), ds_len=150)  # double stance 100..250, 300..450
    seg = segment_steps(ep["contact"][None], np.array([T]))
    assert seg.start.tolist() == [100] and seg.stop.tolist() == [300]


# --------------------------------------------------------------------------- DoG


def test_dog_full_gait_exact():
    dog, dog4 = dog_features(one(make_episode(vx=0.8)))
    np.testing.assert_allclose(dog4, [[4, 4, 4, 3.2]], atol=1e-12)
    np.testing.assert_allclose(dog, [15.2], atol=1e-12)


def test_swing_clearance_threshold():
    dog_lo, d4_lo = dog_features(one(make_episode(swing_h=0.08)))
    dog_hi, d4_hi = dog_features(one(make_episode(swing_h=0.12)))
    assert d4_lo[0, 0] == 0 and d4_hi[0, 0] == 4
    np.testing.assert_allclose(dog_hi - dog_lo, [4.0], atol=1e-12)


def test_clearance_is_relative_to_stance_foot():
    ep = make_episode(swing_h=0.15)
    ep["foot_z"][:, 0] += 0.1  # both feet raised by 0.1 (e.g. terrain): difference 0.05
    ep["foot_z"][:, 1] += 0.1
    ep["foot_z"][~ep["contact"][:, 1], 1] = 0.1 + 0.05
    _, d4 = dog_features(one(ep))
    assert d4[0, 0] == 0


def test_com_height_uses_first_and_last_20ms():
    z = np.full(T, 0.9)
    z[150:250] += 0.2  # big bump in the middle of step [100,300): ignored (outside windows)
    z[485:] += 0.05  # step [300,500): last 15 of 20 window samples raised -> 0.0375 change
    z[695:] += 0.05  # step [500,700): last 5 samples raised -> 0.0125 change, kept
    _, d4 = dog_features(one(make_episode(com_z=z)))
    # kept: step1 yes, step2 no, step3 yes, step4 (flat at 1.0) yes
    assert d4[0, 1] == 3
    assert d4[0, 0] == 4 and d4[0, 2] == 4


def test_com_height_ramp_over_step():
    z = np.full(T, 0.9)
    z[300:500] = np.linspace(0.9, 0.96, 200)  # ramp of 0.06 over step 2
    z[500:] = 0.96
    _, d4 = dog_features(one(make_episode(com_z=z)))
    assert d4[0, 1] == 3


def test_trunk_pitch_threshold():
    p = np.zeros(T)
    p[288:] += 0.02  # step [100,300): last 12 of 20 -> change 0.012
    p[697:] += 0.02  # step [500,700): last 3 -> change 0.003, kept
    _, d4 = dog_features(one(make_episode(pitch=p)))
    assert d4[0, 2] == 3


def test_short_step_rule():
    # steps: [100,140) 40 ms (short), [140,190) 50 ms (counts), [190,239) 49 ms (short), [239,600)
    ep = make_episode(onsets=(100, 140, 190, 239, 600), ds_len=5, vx=0.5)
    dog, d4 = dog_features(one(ep))
    np.testing.assert_allclose(d4, [[2, 2, 2, 4 * 0.5]], atol=1e-12)
    np.testing.assert_allclose(dog, [8.0], atol=1e-12)


def test_window_and_min_step_scale_with_dt():
    assert gait.window_samples(0.001) == 20 and gait.min_step_samples(0.001) == 50
    assert gait.window_samples(0.002) == 10 and gait.min_step_samples(0.002) == 25
    assert gait.window_samples(0.5) == 1 and gait.min_step_samples(0.5) == 1


def test_progress_is_mean_velocity_per_step():
    v = np.zeros(T)
    v[100:300] = 0.2
    v[300:500] = np.linspace(0.0, 1.0, 200)  # mean 0.5
    v[500:700] = 1.5
    v[700:900] = -0.4
    _, d4 = dog_features(one(make_episode(vx=v)))
    np.testing.assert_allclose(d4[0, 3], 0.2 + 0.5 + 1.5 - 0.4, atol=1e-12)


def test_fall_at_half_time_scales_and_truncates():
    s = one(n_valid=[500], fell=[True])
    dog, d4 = dog_features(s)
    # only step [100,300) is complete before sample 500; scaled by 0.5
    np.testing.assert_allclose(d4, [[0.5, 0.5, 0.5, 0.5 * 0.8]], atol=1e-12)
    np.testing.assert_allclose(dog, [0.5 * 3.8], atol=1e-12)


def test_padding_garbage_is_ignored():
    ep = make_episode()
    for k in ("com_x", "com_z", "com_vx", "pitch", "foot_z"):
        ep[k][600:] = np.nan
    ep["contact"][600:] = True
    o = evaluate(one(ep, n_valid=[600], fell=[True]))
    assert o.n_steps[0] == 2 and o.status[0] == "fell"
    np.testing.assert_allclose(o.dog, [0.6 * (6 + 1.6)], atol=1e-12)
    assert np.all(np.isfinite(o.dog4)) and np.isfinite(o.cost[0])


def test_zero_steps():
    ep = make_episode(onsets=())
    ep1 = make_episode(onsets=(400,))  # a single onset is not a step
    o = evaluate(batch([ep, ep1]))
    np.testing.assert_array_equal(o.dog, [0, 0])
    np.testing.assert_array_equal(o.dog4, np.zeros((2, 4)))
    np.testing.assert_array_equal(o.n_steps, [0, 0])
    np.testing.assert_array_equal(o.cost, [0, 0])  # survived, no steps -> empty sum


def test_n_valid_zero_all_padding_row():
    ep = make_episode()
    for k in ("com_x", "com_z", "com_vx", "pitch", "foot_z"):
        ep[k][:] = np.nan
    o = evaluate(batch([ep, make_episode()], n_valid=[0, T], fell=[True, False]))
    assert o.status.tolist() == ["fell", "walked"]
    assert o.dog[0] == 0 and o.n_steps[0] == 0
    assert o.distance_m[0] == 0 and o.duration_s[0] == 0 and o.mean_speed[0] == 0
    assert o.cost[0] == pytest.approx(100.0)
    assert o.dog[1] == pytest.approx(15.2)


def test_nan_truncates_valid_samples():
    ep = make_episode()
    ep["com_vx"][600:] = np.nan
    ep2 = make_episode()
    ep2["foot_z"][550, 1] = np.inf  # in one foot only
    o = evaluate(batch([ep, ep2], diverged=[True, True]))
    # both truncated before onset 700 -> steps [100,300), [300,500)
    np.testing.assert_array_equal(o.n_steps, [2, 2])
    np.testing.assert_allclose(o.duration_s, [0.6, 0.55], atol=1e-12)
    np.testing.assert_allclose(o.dog, [0.6 * 7.6, 0.55 * 7.6], atol=1e-12)
    assert o.status.tolist() == ["diverged", "diverged"]
    np.testing.assert_allclose(o.distance_m, [0.8 * 0.599, 0.8 * 0.549], atol=1e-12)


def test_nan_without_diverged_flag_reports_diverged():
    ep = make_episode()
    ep["pitch"][800] = np.nan
    o = evaluate(one(ep))
    assert o.status[0] == "diverged"
    assert o.duration_s[0] == pytest.approx(0.8)
    assert o.cost[0] == pytest.approx(100 - 0.8 * 0.799)


def test_diverged_dog_clipped_at_floor():
    ep = make_episode(vx=-100.0)
    s = batch([ep, ep], diverged=[True, False], fell=[False, True])
    dog, d4 = dog_features(s)
    assert dog[0] == pytest.approx(-10.0)
    assert dog[1] == pytest.approx(12 - 400)  # not diverged: no clip
    np.testing.assert_allclose(d4.sum(-1), dog, atol=1e-9)
    np.testing.assert_allclose(d4[:, :3], [[4, 4, 4], [4, 4, 4]])


def test_diverged_above_floor_not_clipped():
    dog, _ = dog_features(one(make_episode(vx=-1.0), diverged=[True]))
    assert dog[0] == pytest.approx(12 - 4)


def test_float32_matches_float64():
    z = np.full(T, 0.9)
    z[485:] += 0.05
    eps = [make_episode(com_z=z), make_episode(swing_h=0.05, vx=0.3)]
    o64 = evaluate(batch(eps))
    o32 = evaluate(batch(eps, dtype=np.float32))
    np.testing.assert_allclose(o32.dog4, o64.dog4, atol=1e-5)
    np.testing.assert_allclose(o32.cost, o64.cost, atol=1e-5)
    assert o32.status.tolist() == o64.status.tolist()


# --------------------------------------------------------------------------- cost


def test_walk_cost():
    v = np.full(T, 1.0)
    v[100:300] = 0.2
    v[300:500] = 0.5
    v[500:700] = 1.5
    v[700:900] = 1.0
    cost = walking_cost(one(make_episode(vx=v)))
    np.testing.assert_allclose(cost, [0.8**2 + 0.5**2 + 0.5**2 + 0.0], atol=1e-12)


def test_walk_cost_includes_short_steps():
    v = np.full(T, 1.0)
    v[100:140] = 0.0  # short step, progress 0 -> adds 1.0
    ep = make_episode(onsets=(100, 140, 600), ds_len=5, vx=v)
    np.testing.assert_allclose(walking_cost(one(ep)), [1.0], atol=1e-12)


def test_fall_cost():
    s = one(make_episode(vx=0.8), n_valid=[500], fell=[True])
    np.testing.assert_allclose(walking_cost(s), [100 - 0.8 * 0.499], atol=1e-12)
    s = one(make_episode(vx=0.8), n_valid=[T], diverged=[True])  # survived but diverged
    np.testing.assert_allclose(walking_cost(s), [100 - 0.8 * 0.999], atol=1e-12)


def test_early_end_without_flag_is_fall():
    o = evaluate(one(make_episode(vx=0.8), n_valid=[700]))
    assert o.status[0] == "fell" and not o.walked[0]
    assert o.cost[0] == pytest.approx(100 - 0.8 * 0.699)


# --------------------------------------------------------------------------- outcome


def test_status_and_outcome_fields():
    eps = [make_episode(vx=0.8)] * 4
    o = evaluate(
        batch(eps, n_valid=[T, 500, T, 250], fell=[False, True, False, True], diverged=[False, False, True, True])
    )
    assert isinstance(o, GaitOutcome)
    assert o.status.tolist() == ["walked", "fell", "diverged", "diverged"]
    np.testing.assert_array_equal(o.walked, [True, False, False, False])
    np.testing.assert_array_equal(o.below_cost_threshold, [True, False, False, False])
    np.testing.assert_allclose(o.duration_s, [1.0, 0.5, 1.0, 0.25])
    np.testing.assert_array_equal(o.n_steps, [4, 1, 4, 0])
    np.testing.assert_allclose(o.distance_m, 0.8 * (np.array([T, 500, T, 250]) - 1) * DT)
    np.testing.assert_allclose(o.mean_speed, o.distance_m / o.duration_s)
    np.testing.assert_allclose(o.cost[0], 4 * 0.2**2)
    assert o.dog4.shape == (4, 4)
    np.testing.assert_allclose(o.dog4.sum(-1), o.dog)

    recs = o.to_records()
    assert len(recs) == 4
    assert recs[1]["status"] == "fell" and recs[1]["n_steps"] == 1
    assert recs[0]["dog"] == pytest.approx(15.2)
    assert recs[0]["dog4"] == pytest.approx([4, 4, 4, 3.2])
    assert type(recs[0]["cost"]) is float and type(recs[0]["n_steps"]) is int
    assert set(recs[0]) == {"status", "distance_m", "duration_s", "n_steps", "dog", "dog4", "cost", "mean_speed"}


def test_duration_capped_at_nominal():
    # more samples than the nominal duration: t_end capped at duration_s, scale 1
    o = evaluate(one(make_episode(), duration=0.8))
    assert o.duration_s[0] == pytest.approx(0.8)
    assert o.status[0] == "walked"
    assert o.dog[0] == pytest.approx(15.2)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "field, bad",
    [
        ("com_z", np.zeros((1, T - 1))),
        ("com_vx", np.zeros((2, T))),
        ("pitch", np.zeros(T)),
        ("foot_z", np.zeros((1, T))),
        ("contact", np.zeros((1, T, 3), bool)),
        ("n_valid", np.array([T, T])),
        ("fell", np.array([[False]])),
        ("diverged", np.zeros(2, bool)),
    ],
)
def test_shape_validation(field, bad):
    ep = make_episode()
    kw = dict(
        dt=DT,
        duration_s=DURATION,
        n_valid=np.array([T]),
        fell=np.array([False]),
        diverged=np.array([False]),
        **{k: v[None] for k, v in ep.items()},
    )
    GaitSignals(**kw)  # valid baseline
    kw[field] = bad
    with pytest.raises(ValueError, match=field):
        GaitSignals(**kw)


def test_com_x_must_be_2d():
    ep = make_episode()
    kw = dict(
        dt=DT,
        duration_s=DURATION,
        n_valid=np.array([T]),
        fell=np.array([False]),
        diverged=np.array([False]),
        **{k: v[None] for k, v in ep.items()},
    )
    kw["com_x"] = ep["com_x"]
    with pytest.raises(ValueError, match="com_x"):
        GaitSignals(**kw)


# --------------------------------------------------------------------------- batch vs reference


def _reference(s: GaitSignals, i: int):
    """Straightforward per-step loop for episode i: (dog, dog4, cost, n_steps, status)."""
    n = min(int(s.n_valid[i]), s.com_x.shape[1])
    sig = [s.com_x[i], s.com_z[i], s.com_vx[i], s.pitch[i], s.foot_z[i, :, 0], s.foot_z[i, :, 1]]
    nonfinite = False
    for t in range(n):
        if not all(np.isfinite(x[t]) for x in sig):
            n, nonfinite = t, True
            break
    both = s.contact[i, :n, 0] & s.contact[i, :n, 1]
    onsets = [t for t in range(n) if both[t] and (t == 0 or not both[t - 1])]
    w = max(1, round(0.02 / s.dt))
    m = max(1, round(0.05 / s.dt))
    d4 = np.zeros(4)
    walk = 0.0
    for a, b in zip(onsets[:-1], onsets[1:]):
        prog = float(np.mean(s.com_vx[i, a:b].astype(float)))
        d4[3] += prog
        walk += (1.0 - prog) ** 2
        if b - a >= m:
            fz = s.foot_z[i, a:b].astype(float)
            d4[0] += float(np.max(np.abs(fz[:, 0] - fz[:, 1])) > 0.10)
            z = s.com_z[i].astype(float)
            p = s.pitch[i].astype(float)
            d4[1] += float(abs(z[a : a + w].mean() - z[b - w : b].mean()) < 0.025)
            d4[2] += float(abs(p[a : a + w].mean() - p[b - w : b].mean()) < 0.01)
    t_end = min(n * s.dt, s.duration_s)
    d4 *= t_end / s.duration_s
    dog = d4.sum()
    div = bool(s.diverged[i]) or nonfinite
    if div:
        dog = max(dog, -10.0)
    survived = n * s.dt >= s.duration_s - 0.5 * s.dt
    dist = float(s.com_x[i, n - 1]) - float(s.com_x[i, 0]) if n else 0.0
    ok = survived and not div and not s.fell[i]
    status = "diverged" if div else ("walked" if ok else "fell")
    cost = walk if ok else 100.0 - dist
    return dog, d4, cost, len(onsets) - 1 if onsets else 0, status


def _random_batch(rng: np.random.Generator, nsim: int, n: int, dt: float) -> GaitSignals:
    contact = np.zeros((nsim, n, 2), bool)
    for i in range(nsim):
        t = 0
        while t < n:  # alternate random single / double stance phases, some very short
            single = int(rng.integers(1, 300))
            foot = int(rng.integers(0, 2))
            contact[i, t : t + single, foot] = True
            t += single
            dsl = int(rng.integers(1, 40))
            contact[i, t : t + dsl] = True
            t += dsl
    com_vx = rng.normal(0.7, 0.5, (nsim, n)) * (rng.random((nsim, 1)) < 0.9)
    com_vx[:4] *= -60.0  # blow-ups: rows 0-2 diverged (clipped), row 3 not
    com_x = np.cumsum(com_vx, axis=1) * dt
    com_z = 0.9 + np.cumsum(rng.normal(0, 0.003, (nsim, n)), axis=1)
    pitch = np.cumsum(rng.normal(0, 0.001, (nsim, n)), axis=1)
    foot_z = np.where(contact, 0.0, rng.uniform(0.0, 0.14, (nsim, 1, 2)))
    n_valid = np.where(rng.random(nsim) < 0.5, n, rng.integers(0, n + 1, nsim))
    fell = (n_valid < n) & (rng.random(nsim) < 0.8)
    diverged = rng.random(nsim) < 0.25
    diverged[:3], diverged[3], n_valid[:4] = True, False, n
    for i in range(nsim):
        if rng.random() < 0.4:  # garbage in padding
            com_z[i, n_valid[i] :] = np.nan
        if rng.random() < 0.15:  # non-finite inside the valid range
            k = int(rng.integers(0, n))
            [com_x, com_z, com_vx, pitch][int(rng.integers(0, 4))][i, k] = np.inf
    return GaitSignals(
        dt=dt,
        duration_s=n * dt,
        com_x=com_x,
        com_z=com_z,
        com_vx=com_vx,
        pitch=pitch,
        foot_z=foot_z,
        contact=contact,
        n_valid=n_valid,
        fell=fell,
        diverged=diverged,
    )


def _take(s: GaitSignals, i: int) -> GaitSignals:
    return GaitSignals(
        dt=s.dt,
        duration_s=s.duration_s,
        com_x=s.com_x[i : i + 1],
        com_z=s.com_z[i : i + 1],
        com_vx=s.com_vx[i : i + 1],
        pitch=s.pitch[i : i + 1],
        foot_z=s.foot_z[i : i + 1],
        contact=s.contact[i : i + 1],
        n_valid=s.n_valid[i : i + 1],
        fell=s.fell[i : i + 1],
        diverged=s.diverged[i : i + 1],
    )


@pytest.mark.parametrize("dt, n", [(0.001, 1500), (0.002, 800)])
def test_batch_matches_single_and_reference(dt, n):
    rng = np.random.default_rng(1234 + n)
    s = _random_batch(rng, 40, n, dt)
    o = evaluate(s)
    assert set(o.status.tolist()) == {"walked", "fell", "diverged"}
    assert np.any(o.dog == -10.0)  # the clip was exercised
    assert np.any(o.n_steps > 3)
    for i in range(s.nsim):
        oi = evaluate(_take(s, i))
        np.testing.assert_allclose(oi.dog4[0], o.dog4[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(oi.cost[0], o.cost[i], rtol=1e-12)
        assert oi.status[0] == o.status[i] and oi.n_steps[0] == o.n_steps[i]

        dog, d4, cost, n_steps, status = _reference(s, i)
        assert status == o.status[i], i
        assert n_steps == o.n_steps[i], i
        np.testing.assert_allclose(o.dog[i], dog, rtol=1e-9, atol=1e-9, err_msg=str(i))
        if dog > -10.0 or status != "diverged":
            np.testing.assert_allclose(o.dog4[i], d4, rtol=1e-9, atol=1e-9, err_msg=str(i))
        else:
            np.testing.assert_allclose(o.dog4[i, :3], d4[:3], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(o.cost[i], cost, rtol=1e-9, atol=1e-9, err_msg=str(i))
    np.testing.assert_allclose(o.dog4.sum(-1), o.dog, rtol=1e-9, atol=1e-9)


def test_fell_flag_at_full_length_is_fall():
    o = evaluate(one(make_episode(vx=0.8), fell=[True]))
    assert o.status[0] == "fell" and not o.walked[0]
    assert o.cost[0] == pytest.approx(100 - 0.8 * 0.999)
    assert o.dog[0] == pytest.approx(15.2)  # full duration: no scaling


@pytest.mark.parametrize("nsim, n", [(0, 100), (2, 0)])
def test_empty_batch_or_no_samples(nsim, n):
    z = np.zeros((nsim, n))
    f = np.zeros((nsim, n, 2))
    s = GaitSignals(
        dt=DT,
        duration_s=DURATION,
        com_x=z,
        com_z=z,
        com_vx=z,
        pitch=z,
        foot_z=f,
        contact=f.astype(bool),
        n_valid=np.zeros(nsim, int),
        fell=np.zeros(nsim, bool),
        diverged=np.zeros(nsim, bool),
    )
    o = evaluate(s)
    assert o.dog4.shape == (nsim, 4) and o.status.shape == (nsim,)
    assert o.status.tolist() == ["fell"] * nsim
    np.testing.assert_array_equal(o.cost, np.full(nsim, 100.0))
