"""Teacher-forced one-step prediction of recorded trajectories through a MuJoCo model.

Every recorded state ``x_t = (qpos_t, qvel_t)`` is replayed one recording step through the model
with the recorded command; the residual ``qvel_{t+1} - f(x_t, u_t)`` carries the dynamics the
model lacks, without the drift of a free rollout. All samples of all recordings go through
``mujoco.rollout`` as one batch.

Recording step vs model step: one recording step is ``k`` model steps with the command held
(zero-order hold). If the recording step is not a multiple of the model's ``timestep``, the
timestep is lowered to ``recording_step / ceil(recording_step / timestep)`` and this is reported.

Actuator timing is applied to the command before it reaches the model: a transport delay of ``d``
model steps uses the command of ``d`` steps earlier (MuJoCo's ``delay`` with zero-order-hold
history does exactly this), a first-order lag feeds the exactly integrated filter state (MuJoCo's
``dyntype="filterexact"`` with ``actearly="false"``); both are tested against the native models.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from scipy.signal import lfilter

from dogbo.diagnose.names import label
from dogbo.diagnose.recordings import Recording

MIN_PHASE_SHARE = 0.02  # contact phases rarer than this are pooled as "other"


def dof_names(model: mujoco.MjModel) -> list[str]:
    """One name per velocity DoF: the joint's label (:func:`~dogbo.diagnose.names.label`), with ``:i``
    appended for the DoFs of multi-DoF joints."""
    names = []
    for j in range(model.njnt):
        jname = label(model, "joint", j)
        ndof = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}.get(int(model.jnt_type[j]), 1)
        names += [jname] if ndof == 1 else [f"{jname}:{i}" for i in range(ndof)]
    return names


def check_supported(model: mujoco.MjModel) -> None:
    """The nominal model must have no actuator activation states and no actuator/sensor delays."""
    if model.na:
        raise ValueError(
            f"the model has {model.na} actuator activation state(s) (dyntype filter, integrator "
            "or muscle); recordings carry no activations, so such models are not supported yet"
        )
    if model.nhistory:
        raise ValueError(
            "the model already has actuator or sensor delays (history buffers); remove them from the nominal model"
        )


def matched_model(model: mujoco.MjModel, rec_dt: float) -> tuple[mujoco.MjModel, int, str | None]:
    """A copy of ``model`` whose step divides the recording step; the substep count and a note."""
    m = copy.copy(model)
    h = float(model.opt.timestep)
    k = int(round(rec_dt / h))
    if k >= 1 and abs(k * h - rec_dt) <= 1e-6 * rec_dt:
        return m, k, None
    k = int(np.ceil(rec_dt / h - 1e-9))
    m.opt.timestep = rec_dt / k
    return (
        m,
        k,
        (
            f"the recording step {rec_dt * 1e3:.4g} ms is not a multiple of the model timestep "
            f"{h * 1e3:.4g} ms; simulating at {m.opt.timestep * 1e3:.4g} ms ({k} step(s) per sample)"
        ),
    )


def qpos_difference(model: mujoco.MjModel, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """``qa - qb`` in velocity coordinates (``n x nv``); quaternion joints by ``mj_differentiatePos``."""
    if model.nq == model.nv:
        return qa - qb
    out = np.empty((qa.shape[0], model.nv))
    for i in range(qa.shape[0]):
        mujoco.mj_differentiatePos(model, out[i], 1.0, qb[i], qa[i])
    return out


@dataclasses.dataclass
class Timing:
    """Actuator timing applied to recorded commands: per-actuator delay (model steps) and lag τ (s)."""

    delay_steps: np.ndarray  # (nu,) int
    lag_s: np.ndarray  # (nu,) float, 0 = none

    @classmethod
    def none(cls, nu: int) -> Timing:
        return cls(np.zeros(nu, np.int64), np.zeros(nu))

    def copy(self) -> Timing:
        return Timing(self.delay_steps.copy(), self.lag_s.copy())


class OneStep:
    """Batched teacher-forced one-step predictions of a set of recordings.

    Attributes (``N`` = number of sample pairs over all recordings):
      qpos, qvel: ``N x nq``, ``N x nv`` recorded states x_t.
      qpos_next, qvel_next: ``N x nq``, ``N x nv`` recorded states x_{t+1}.
      rec_id, t_index: ``(N,)`` recording and sample index of each pair.
      substeps: model steps per recording step.
    """

    def __init__(
        self, model: mujoco.MjModel, recordings: list[Recording], nthread: int = 2, horizon: int = 1, stride: int = 1
    ):
        check_supported(model)
        self.model, self.substeps, self.note = matched_model(model, recordings[0].dt)
        self.recordings = recordings
        self.horizon, self.stride = int(horizon), int(stride)
        m = self.model
        H = self.horizon
        starts = [np.arange(0, len(r) - H, self.stride) for r in recordings]
        parts = [(r.qpos[t], r.qvel[t], r.qpos[t + H], r.qvel[t + H]) for r, t in zip(recordings, starts)]
        self.qpos, self.qvel, self.qpos_next, self.qvel_next = (np.concatenate(p) for p in zip(*parts))
        self.rec_id = np.concatenate([np.full(len(t), i) for i, t in enumerate(starts)])
        self.t_index = np.concatenate(starts)
        self.n = len(self.rec_id)
        self.nthread = nthread
        self._pool = mj_rollout.Rollout(nthread=nthread)
        self._datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
        data = mujoco.MjData(m)
        mujoco.mj_resetData(m, data)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._template = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, data, self._template, spec)
        self._qpos_slice = slice(1, 1 + m.nq)  # FULLPHYSICS = time, qpos, qvel, act, ...
        self._qvel_slice = slice(1 + m.nq, 1 + m.nq + m.nv)
        self._ctrl_cache: dict[tuple, np.ndarray] = {}

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    # -- commands ---------------------------------------------------------------------------
    def commands(self, timing: Timing | None = None) -> np.ndarray:
        """Applied commands of every window, ``N x (horizon * substeps) x nu`` (under ``timing``)."""
        m, k = self.model, self.substeps
        timing = timing or Timing.none(m.nu)
        key = (tuple(timing.delay_steps.tolist()), tuple(np.round(timing.lag_s, 12).tolist()))
        if key in self._ctrl_cache:
            return self._ctrl_cache[key]
        h = float(m.opt.timestep)
        out = []
        for rec in self.recordings:
            fine = np.repeat(rec.ctrl[:-1], k, axis=0)  # (T-1)*k x nu, zero-order hold
            applied = fine.copy()
            for a in range(m.nu):
                d = int(timing.delay_steps[a])
                if d > 0:  # history before the recording: its first command
                    applied[:, a] = np.concatenate([np.full(d, fine[0, a]), fine[:-d, a]])[: len(fine)]
                tau = float(timing.lag_s[a])
                if tau > 0:
                    alpha = 1.0 - np.exp(-h / tau)
                    src = applied[:, a].copy()
                    act = np.empty_like(src)
                    state = src[0]
                    # act_j is the filter state before step j; filter starts settled on the first command
                    filt, _ = lfilter([alpha], [1.0, -(1.0 - alpha)], src, zi=[(1.0 - alpha) * state])
                    act[0] = state
                    act[1:] = filt[:-1]
                    applied[:, a] = act
            t = self.t_index[self.rec_id == len(out)]
            idx = t[:, None] * k + np.arange(self.horizon * k)[None, :]
            out.append(applied[idx])
        res = np.concatenate(out)
        if len(self._ctrl_cache) > 64:
            self._ctrl_cache.clear()
        self._ctrl_cache[key] = res
        return res

    # -- prediction -------------------------------------------------------------------------
    def initial_states(self, qpos: np.ndarray | None = None, qvel: np.ndarray | None = None) -> np.ndarray:
        state = np.tile(self._template, (self.n, 1))
        state[:, self._qpos_slice] = self.qpos if qpos is None else qpos
        state[:, self._qvel_slice] = self.qvel if qvel is None else qvel
        return state

    def predict(
        self,
        model: mujoco.MjModel | None = None,
        timing: Timing | None = None,
        qpos: np.ndarray | None = None,
        qvel: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One-step predictions ``(qpos_next N x nq, qvel_next N x nv)`` from the recorded (or given) states."""
        m = self.model if model is None else model
        state = self.initial_states(qpos, qvel)
        ctrl = self.commands(timing)
        if rows is not None:
            state, ctrl = state[rows], ctrl[rows]
        traj, _ = self._pool.rollout(m, self._datas, state, ctrl, nstep=self.substeps * self.horizon)
        last = traj[:, -1]
        return last[:, self._qpos_slice].copy(), last[:, self._qvel_slice].copy()

    def instrument_states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """States predicted for each sample from the sample before: ``(qpos, qvel, valid)``.

        They carry the previous sample's noise, not this one's, so sensitivities evaluated there
        are instruments uncorrelated with this sample's residual noise (the residual contains
        this sample's input noise with unit gain). ``valid`` is false for each recording's first
        sample, which has no predecessor.
        """
        if self.horizon != 1 or self.stride != 1:
            raise ValueError("instruments need a one-step engine with stride 1")
        q, v = self.predict()
        qh = np.concatenate([self.qpos[:1], q[:-1]])
        vh = np.concatenate([self.qvel[:1], v[:-1]])
        valid = np.concatenate([[False], self.rec_id[1:] == self.rec_id[:-1]])
        qh[~valid], vh[~valid] = self.qpos[~valid], self.qvel[~valid]
        return qh, vh, valid

    def residual(self, model: mujoco.MjModel | None = None, timing: Timing | None = None) -> np.ndarray:
        """``qvel_{t+1} - f(x_t, u_t)``, ``N x nv`` (rad/s or m/s)."""
        return self.qvel_next - self.predict(model, timing)[1]

    # -- contact phases ---------------------------------------------------------------------
    def phases(self) -> tuple[np.ndarray, list[str]]:
        """Contact phase of every sample: ``(codes (N,), names)``; bodies touching the world's geoms."""
        return contact_phases(self.model, self.qpos)


def contact_phases(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Label each state by the set of bodies in contact with world-body geoms ("flight" if none)."""
    m = model
    world_geoms = np.flatnonzero(m.geom_bodyid == 0)
    if world_geoms.size == 0:
        return np.zeros(len(qpos), np.int64), ["all"]
    d = mujoco.MjData(m)
    labels = []
    world = set(world_geoms.tolist())
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        bodies = set()
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in world and g2 not in world:
                bodies.add(int(m.geom_bodyid[g2]))
            elif g2 in world and g1 not in world:
                bodies.add(int(m.geom_bodyid[g1]))
        labels.append("+".join(label(m, "body", b) for b in sorted(bodies)) or "flight")
    labels = np.asarray(labels)
    names, counts = np.unique(labels, return_counts=True)
    rare = set(names[counts < MIN_PHASE_SHARE * len(labels)].tolist())
    if rare:
        labels = np.where(np.isin(labels, list(rare)), "other", labels)
    names = sorted(set(labels.tolist()), key=lambda s: (s == "other", s))
    code = {n: i for i, n in enumerate(names)}
    return np.array([code[x] for x in labels], np.int64), names


def rollout_windows(
    engine: OneStep, model: mujoco.MjModel, timing: Timing | None, horizon_s: float, every_s: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Open-loop rollouts of ``horizon_s`` from recorded states every ``every_s``, replaying the commands.

    Returns ``(recording index (W,), start sample (W,), predicted qpos W x H x nq, recorded qpos
    W x H x nq)`` with ``H`` recording steps per window. ``engine`` must be one-step, stride 1.
    """
    k = engine.substeps
    rec_dt = engine.recordings[0].dt
    hor = max(1, int(round(horizon_s / rec_dt)))
    every = max(1, int(round(every_s / rec_dt)))
    cmds = engine.commands(timing)
    rid, starts, rows, ctrls, targets = [], [], [], [], []
    offset = 0
    for i, rec in enumerate(engine.recordings):
        npair = len(rec) - 1
        for t in range(0, npair - hor + 1, every):
            rid.append(i)
            starts.append(t)
            rows.append(offset + t)
            ctrls.append(cmds[offset + t : offset + t + hor].reshape(hor * k, -1))
            targets.append(rec.qpos[t + 1 : t + 1 + hor])
        offset += npair
    if not rows:
        empty = np.zeros((0, hor, model.nq))
        return np.zeros(0, int), np.zeros(0, int), empty, empty
    state = engine.initial_states()[np.array(rows)]
    traj, _ = engine._pool.rollout(model, engine._datas, state, np.stack(ctrls), nstep=hor * k)
    q = traj[:, k - 1 :: k, engine._qpos_slice]
    return np.array(rid), np.array(starts), q, np.stack(targets)


def rollout_error(
    engine: OneStep, model: mujoco.MjModel, timing: Timing | None, horizon_s: float, every_s: float = 0.5
) -> float:
    """RMS qpos error (over DoFs, windows and the horizon) of the open-loop rollout windows."""
    _, _, q, tgt = rollout_windows(engine, model, timing, horizon_s, every_s)
    if len(q) == 0:
        return float("nan")
    diff = qpos_difference(model, q.reshape(-1, model.nq), tgt.reshape(-1, model.nq))
    return float(np.sqrt(np.mean(diff**2)))
