"""Sensor noise: estimated from recordings, and the residual noise floor it implies.

The floor is calibrated, not assumed: the nominal model re-simulates every recorded step from the
recorded state with fresh sensor noise added to its start and end, so the floor residual
``f(x) + n' - f(x + n)`` carries the noise exactly as the model's dynamics shape it (stiff springs,
contacts). Its power per DoF and contact phase is what a perfect model would leave.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
from scipy.ndimage import uniform_filter1d

from dogbo.diagnose.recordings import Recording
from dogbo.diagnose.residual import OneStep

MAD_TO_SIGMA = 1.4826
SMOOTH = 5  # samples of the moving average giving the floor's true states
VAR_SMOOTH = 9  # samples over which per-sample floor variances are averaged
B_ERROR = 0.3  # relative error of the position-noise part of the differenced residual (estimate_qvel_noise)
BOOT_BLOCK = 100  # samples per block of qvel_noise's bootstrap (0.2 s at 500 Hz)
BOOTS = 200  # resamples of qvel_noise's bootstrap


def _robust_var(x: np.ndarray) -> np.ndarray:
    return (np.median(np.abs(x - np.median(x, 0)), 0) * MAD_TO_SIGMA) ** 2


def estimate_noise(recordings: list[Recording], model: mujoco.MjModel, substeps: int = 1) -> tuple[float, float]:
    """``(sigma_qpos, sigma_qvel)`` from the kinematic identity of MuJoCo's integrator.

    With Euler-type integrators (``Euler``, ``implicit``, ``implicitfast``) a model step moves
    ``qpos`` by ``h`` times the *new* ``qvel``, so for a recording step ``H = k h``
    ``d_t = (q_{t+1} - q_t)/H - a v_{t+1} - b v_t`` (``a = (k+1)/2k``, ``b = (k-1)/2k``) is
    zero up to ``O(h² jerk)`` on clean data, whatever the dynamics. On noisy data its variance
    is ``2σ_q²/H² + (a² + b²)σ_v²`` and its lag-1 covariance ``-σ_q²/H² + a b σ_v²``: two
    equations for the two noise levels, solved per hinge/slide DoF with robust (MAD) moments and
    pooled by the median. (RK4 models fall back to the same formula; the bias is O(h²).)
    """
    hinge = [
        j
        for j in range(model.njnt)
        if model.jnt_type[j] in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    ]
    qadr = [int(model.jnt_qposadr[j]) for j in hinge]
    vadr = [int(model.jnt_dofadr[j]) for j in hinge]
    k = max(1, int(substeps))
    a, b = (k + 1) / (2 * k), (k - 1) / (2 * k)
    sq, sv = [], []
    for rec in recordings:
        big_h = rec.dt
        d = np.diff(rec.qpos[:, qadr], axis=0) / big_h - a * rec.qvel[1:, vadr] - b * rec.qvel[:-1, vadr]
        var0 = _robust_var(d)
        var_sum = _robust_var(d[1:] + d[:-1])
        cov1 = 0.5 * (var_sum - 2 * var0)
        # [2, a²+b²; -1, ab] [s_q²/H², s_v²] = [var0, cov1]
        mat = np.array([[2.0, a * a + b * b], [-1.0, a * b]])
        sol = np.linalg.solve(mat, np.stack([var0, cov1]))
        sq.append(np.sqrt(np.maximum(sol[0], 0.0)) * big_h)
        sv.append(np.sqrt(np.maximum(sol[1], 0.0)))
    return float(np.median(np.concatenate(sq))), float(np.median(np.concatenate(sv)))


def estimate_qvel_noise(engine: OneStep, sigma_qpos: float, seed: int = 7, replicates: int = 2) -> float:
    """σ_qvel (rad/s or m/s) from the recordings of ``engine``: :func:`qvel_noise`'s estimate."""
    return qvel_noise(engine, sigma_qpos, seed, replicates)[0]


def qvel_noise(
    engine: OneStep,
    sigma_qpos: float,
    seed: int = 7,
    replicates: int = 2,
    block: int = BOOT_BLOCK,
    boots: int = BOOTS,
) -> tuple[float, float]:
    """σ_qvel by matching the differenced one-step residual to the model's own noise response.

    Differencing the residual removes any slowly varying model mismatch; what is left is the
    sensor noise as the dynamics pass it on. Per sample and DoF, ``E[Δr²] = σ_v² a_t + b_t(σ_q)``,
    with ``a_t`` and ``b_t`` measured by re-simulating with velocity noise alone and position noise
    alone (``replicates`` each, smoothed over neighbouring samples). Position noise passes through
    stiff constraints (contacts, joint limits, springs) with a large gain, so where ``b_t`` dominates
    the difference ``Δr² − b_t`` is mostly the error of ``b_t``: each DoF's σ_v² is a weighted
    least-squares fit over its samples with weights ``1/(σ_v² a_t + b_t)²`` (the inverse variance of
    ``Δr²`` under Gaussian noise), iterated on σ_v², and the DoFs are pooled by the median weighted by
    their information (a single mismatched DoF cannot carry it). Smooth DoFs — a floating base's
    slides, free-swinging links — then set the estimate, and contact-dominated ones do not (a plain
    per-DoF moment match, pooled by the median, estimated 0 on a walker-like model with σ_v = 5e-3).

    Returns ``(σ_v, se)``: ``se`` is the relative standard error of ``σ_v²`` (so of the floor's
    velocity-noise power), from a bootstrap of the final fit over blocks of ``block`` samples
    (within a recording; ``boots`` resamples, its own seed): sampling, the replayed responses'
    noise and the spread of the DoFs all enter it. ``(0, inf)`` when nothing is estimable.
    """
    if int(block) < 1 or int(boots) < 2:
        raise ValueError(f"qvel_noise needs block >= 1 samples and boots >= 2 resamples; got {block}, {boots}")
    rng = np.random.default_rng(seed)
    same = engine.rec_id[1:] == engine.rec_id[:-1]
    rid = engine.rec_id[1:][same]

    def diff2(r: np.ndarray) -> np.ndarray:
        return ((r[1:] - r[:-1])[same]) ** 2

    obs = diff2(engine.residual())
    q0, v0 = smoothed_states(engine, SMOOTH)
    base = engine.predict(qpos=q0, qvel=v0)[1]
    test = 0.01

    def response(sq: float, sv: float) -> np.ndarray:
        if sq == 0.0 and sv == 0.0:
            return np.zeros_like(obs)
        reps = [diff2(noise_residual(engine, q0, v0, base, sq, sv, rng)) for _ in range(replicates)]
        return np.mean(reps, 0) / (test**2 if sv else 1.0)

    # two independent sets: one weighs the samples, the other is summed with those weights (a
    # weight computed from the same noisy a_t it multiplies biases the ratio by a few per cent)
    a_w, b_w = response(0.0, test), response(sigma_qpos, 0.0)
    a_w, b_w = _smooth_rows(a_w, rid, VAR_SMOOTH), _smooth_rows(b_w, rid, VAR_SMOOTH)
    a, b = response(0.0, test), response(sigma_qpos, 0.0)
    ok = np.isfinite(obs).all(1) & np.isfinite(a + b + a_w + b_w).all(1)
    obs, a, b, a_w, b_w = obs[ok], a[ok], b[ok], a_w[ok], b_w[ok]
    if not len(obs):
        return 0.0, float("inf")
    s = float(np.median(obs.mean(0) / np.maximum(a.mean(0), 1e-300)))  # an upper bound (b ignored)
    for _ in range(6):
        w = a_w / np.maximum(s * a_w + b_w, 1e-300) ** 2
        den = (w * a).sum(0)
        per = (w * (obs - b)).sum(0) / np.maximum(den, 1e-300)
        # each DoF's estimate is as good as its variance: sampling, Σ w² var(Δr²) / (Σ w a)² with
        # var(Δr²) = 2 (s a + b)², and the error of the subtracted position-noise part, taken as
        # B_ERROR of it (the floor's states are smoothed, not the true ones: through contacts and
        # limits b is known only roughly)
        sampling = (w * w * 2.0 * (s * a_w + b_w) ** 2).sum(0) / np.maximum(den, 1e-300) ** 2
        subtracted = (w * b).sum(0) / np.maximum(den, 1e-300)
        info = 1.0 / np.maximum(sampling + (B_ERROR * subtracted) ** 2, 1e-300)
        new = _weighted_median(per, info)
        if new <= 0:  # the median DoF asks for no velocity noise: keep the last positive level
            break
        done = abs(new - s) <= 1e-3 * s
        s = new
        if done:
            break
    if not s > 0:
        return 0.0, float("inf")
    # the final fit's pieces summed per block; a resample of blocks re-weighs them
    w = a_w / np.maximum(s * a_w + b_w, 1e-300) ** 2
    rid = rid[ok]
    starts = np.flatnonzero(np.r_[True, rid[1:] != rid[:-1]])
    edges = np.unique(np.concatenate([np.arange(st, en, block) for st, en in zip(starts, np.r_[starts[1:], len(rid)])]))
    num = np.add.reduceat(w * (obs - b), edges, axis=0)
    den = np.add.reduceat(w * a, edges, axis=0)
    if len(edges) < 2:
        return float(np.sqrt(s)), float("inf")
    counts = np.random.default_rng(seed + 1).multinomial(len(edges), np.full(len(edges), 1.0 / len(edges)), boots)
    per_b = (counts @ num) / np.maximum(counts @ den, 1e-300)  # boots x nv
    s_b = np.array([_weighted_median(row, info) for row in per_b])
    return float(np.sqrt(s)), float(np.std(s_b, ddof=1) / s)


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cum, 0.5 * cum[-1])])


def noise_residual(
    engine: OneStep,
    q0: np.ndarray,
    v0: np.ndarray,
    base: np.ndarray,
    sigma_qpos: float,
    sigma_qvel: float,
    rng: np.random.Generator,
    model: mujoco.MjModel | None = None,
) -> np.ndarray:
    """Residual a perfect model leaves on noisy data around the states ``(q0, v0)`` (``N x nv``).

    One noise sequence per recording, as a sensor makes it: the noise on sample ``t+1``'s
    velocity is both the target's noise of step ``t`` and the input noise of step ``t+1``, so the
    residuals keep the serial correlation of real ones (it sets the variance of any sum of them).
    """
    m = engine.model if model is None else model
    hinge_q = _hinge_qpos(m)
    nq = np.zeros((engine.n, m.nq))
    nq[:, hinge_q] = sigma_qpos * rng.standard_normal((engine.n, int(hinge_q.sum())))
    nv = sigma_qvel * rng.standard_normal((engine.n, m.nv))
    nxt = sigma_qvel * rng.standard_normal((engine.n, m.nv))  # the last sample of a recording
    same = np.r_[engine.rec_id[1:] == engine.rec_id[:-1], False]
    nxt[same] = nv[1:][same[:-1]]
    return base + nxt - engine.predict(m, qpos=q0 + nq, qvel=v0 + nv)[1]


def _hinge_qpos(m: mujoco.MjModel) -> np.ndarray:
    out = np.zeros(m.nq, bool)
    for j in range(m.njnt):
        if m.jnt_type[j] in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            out[m.jnt_qposadr[j]] = True
    return out


@dataclasses.dataclass
class Floor:
    """Noise-floor residuals and what is derived from them.

    ``e``: ``R x N x nv`` replicate residuals of a perfect model; ``bias``: their mean (noise acting
    through the model's nonlinearity, e.g. contacts and joint limits, leaves a mean residual). The
    mean around the smoothed states is not the mean around the true ones: on a clean walker twin
    each carries ~19 % of the floor's power and they correlate at 0.24, so subtracting ``bias`` from
    recorded residuals adds its power instead of removing it. Sums judged against the floor
    (completeness, held-out need) therefore compare raw residuals with raw replicates; ``power``: mean
    square per phase (rows) and over all samples (last row); ``var``: ``N x nv`` variance of each
    sample's residual (replicates, smoothed over neighbouring samples, bounded below by a tenth of
    its cell's power): the regression weights are its inverse.
    """

    e: np.ndarray
    bias: np.ndarray
    power: np.ndarray
    var: np.ndarray


def calibrate_floor(
    engine: OneStep,
    phase: np.ndarray,
    nphase: int,
    sigma_qpos: float,
    sigma_qvel: float,
    replicates: int = 16,
    seed: int = 0,
    model: mujoco.MjModel | None = None,
) -> Floor:
    """Calibrate the residual floor of ``engine``'s samples (see module docstring)."""
    rng = np.random.default_rng(seed)
    m = engine.model if model is None else model
    q0, v0 = smoothed_states(engine, SMOOTH)
    base = engine.predict(m, qpos=q0, qvel=v0)[1]
    es = [noise_residual(engine, q0, v0, base, sigma_qpos, sigma_qvel, rng, m) for _ in range(replicates)]
    e = np.stack(es)
    power = cell_power(e.reshape(-1, m.nv), np.tile(phase, replicates), nphase)
    bias = e.mean(0)
    per = ((e - bias[None]) ** 2).sum(0) / max(replicates - 1, 1)
    per = _smooth_rows(per, engine.rec_id, VAR_SMOOTH)
    var = np.maximum(per, 0.1 * power[phase] + 1e-300)
    return Floor(e=e, bias=bias, power=power, var=var)


def _smooth_rows(x: np.ndarray, rec_id: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of ``window`` samples along each recording (edges held)."""
    out = np.empty_like(x)
    for i in np.unique(rec_id):
        sel = rec_id == i
        out[sel] = uniform_filter1d(x[sel], window, axis=0, mode="nearest")
    return out


def smoothed_states(engine: OneStep, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Recorded states with a centred moving average of ``window`` samples (per recording).

    The floor replays noise around these, so that its "true" states are about as smooth as the
    real ones instead of carrying the recording's noise twice.
    """
    if window <= 1:
        return engine.qpos.copy(), engine.qvel.copy()
    return _smooth_rows(engine.qpos, engine.rec_id, window), _smooth_rows(engine.qvel, engine.rec_id, window)


def cell_power(r: np.ndarray, phase: np.ndarray, nphase: int) -> np.ndarray:
    """Mean square of ``r`` (``N x nv``) per phase (rows) and over all samples (last row)."""
    out = np.zeros((nphase + 1, r.shape[1]))
    for p in range(nphase):
        sel = phase == p
        if sel.any():
            out[p] = np.mean(r[sel] ** 2, axis=0)
    out[-1] = np.mean(r**2, axis=0)
    return out


def cell_excess(r: np.ndarray, floor: Floor, phase: np.ndarray, nphase: int) -> tuple[np.ndarray, np.ndarray]:
    """Excess power over the floor (``P/P_floor - 1``) and its z-score, per phase (+ all) x DoF.

    Powers are of residuals whitened by each sample's floor variance. The z-score is against
    the spread of the same power over the floor replicates: each is a full realisation of the
    sensor noise on these states, so their spread is the null sampling variability of the cell
    (heavy tails, serial correlation and all).
    """
    nv = r.shape[1]
    excess = np.zeros((nphase + 1, nv))
    z = np.zeros((nphase + 1, nv))
    wr = r**2 / floor.var
    we = floor.e**2 / floor.var[None]
    for p in range(nphase + 1):
        sel = np.ones(len(phase), bool) if p == nphase else phase == p
        if sel.sum() < 2:
            continue
        obs = wr[sel].mean(0)
        reps = we[:, sel].mean(1)  # R x nv
        ref = reps.mean(0)
        excess[p] = obs / np.maximum(ref, 1e-300) - 1.0
        sd = reps.std(0, ddof=1) if len(reps) > 1 else np.full(nv, np.inf)
        z[p] = (obs - ref) / np.maximum(sd, 1e-12 * np.maximum(ref, 1e-300))
    return excess, z
