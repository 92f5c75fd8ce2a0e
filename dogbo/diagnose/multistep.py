"""Open-loop windows: the window test of front runners, and a multi-step refit, with ``mujoco.sysid``.

Selection and the first fit work on teacher-forced one-step residuals (:mod:`.fit`): fast,
linear enough to screen hundreds of candidates, but each residual carries one recording step of
the model error against a full sample of sensor noise. Here the recordings are cut into
non-overlapping open-loop windows of ``window_s``, each started at a recorded state and driven by
the recorded commands: a model error accumulates over the window while the noise of its end
state does not. A window's residual is its end state against the recording, each component
divided by that window's own spread under sensor noise (the start's noise carried through the
window's dynamics, measured by noisy restarts, and the end sample's noise).

:class:`Windows` serves three uses:

- :meth:`Windows.screen` — a linearised window gain of every candidate (one window rollout each),
  the best verified by a run at their estimate: which candidates the window test refits;
- :meth:`Windows.test` — the window likelihood-ratio of front runners the one-step bar leaves
  below it (the drop of the whitened sum of squares when each is refit on the windows);
- :func:`refit` — the opt-in joint refit of all named terms (``refit="multistep"``).

Optimiser and intervals are ``mujoco.sysid``'s: ``sysid.optimize`` (its scipy trust-region
backend with finite differences) over a ``sysid.ParameterDict`` of the terms in scaled units,
and ``sysid.calculate_intervals`` (Student-t intervals from the Jacobian at the optimum, the
residual variance estimated from the fit; they treat every window residual as independent).
Transport delays are whole model steps and stay at their one-step values.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
from collections.abc import Callable

import mujoco
import numpy as np

from dogbo.diagnose.candidates import Candidate, apply
from dogbo.diagnose.fit import WARMUP_S
from dogbo.diagnose.recordings import Recording
from dogbo.diagnose.residual import OneStep

WINDOW_S = 0.02  # open-loop window: long against one step, short against contact events' roughness
MAX_ITERS = 15
WINDOW_REPS = 8  # noisy restarts per window that measure its residual's spread
FD_STEP = 1e-4  # finite-difference step, relative: small enough not to straddle the contact events
FD_INTERVAL = 1e-4  # that switch a few windows discontinuously (a 1e-2 step reads their jumps as slope)
REACH = 10.0  # upper bound of a parameter: its one-step value + REACH x its scale
# a trial whose start fits the windows worse than leaving it out (a one-step estimate clipped at
# its bound, a contact made so stiff the windows diverge) is started this many halvings nearer its
# nominal value at most: the nested fit then starts no worse than the model without it
START_HALVINGS = 4


@dataclasses.dataclass
class MultiStepFit:
    """Refit parameters (``theta`` per term, delays unchanged) and their 95 % intervals."""

    thetas: list[float]
    lo: list[float]
    hi: list[float]
    cost_before: float  # mean squared whitened window residual at the one-step values
    cost_after: float  # ... at the refit values
    window_s: float
    n_windows: int
    evaluations: int

    def as_dict(self) -> dict:
        return {
            "window_s": self.window_s,
            "windows": self.n_windows,
            "evaluations": self.evaluations,
            "cost_before": self.cost_before,
            "cost_after": self.cost_after,
        }


def _sysid():
    try:
        from mujoco import sysid

        sysid.optimize  # noqa: B018 -- the package imports an empty module without its extras
    except (ImportError, AttributeError) as err:
        raise ImportError("the multi-step refit needs mujoco.sysid: pip install 'mujoco[sysid]'") from err
    return sysid


def _qpos_diff(model: mujoco.MjModel, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """``qa - qb`` in velocity coordinates (``N x nv``), quaternions handled by MuJoCo."""
    if model.nq == model.nv:  # hinge and slide joints only
        return qa - qb
    out = np.empty((len(qa), model.nv))
    for i in range(len(qa)):
        mujoco.mj_differentiatePos(model, out[i], 1.0, qb[i], qa[i])
    return out


def _window_spread(
    engine: OneStep,
    rows: np.ndarray,
    model: mujoco.MjModel,
    timing,
    sq: float,
    sv: float,
    reps: int = WINDOW_REPS,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviation of each window's end state under sensor noise (``rows x nv`` twice).

    A window starts at a noisy recorded state: the start's noise, carried through the window's
    dynamics (through contacts it grows), and the end sample's own noise make its residual's
    spread. Measured by re-running every window from ``reps`` noisy copies of its start.
    """
    rng = np.random.default_rng(seed)
    m = engine.model
    q0, v0 = engine.qpos[rows], engine.qvel[rows]
    qc, vc = engine.predict(model, timing, rows=rows)
    dq, dv = np.zeros((len(rows), m.nv)), np.zeros((len(rows), m.nv))
    for _ in range(reps):
        qn = q0 + sq * rng.standard_normal(q0.shape)
        if m.nq != m.nv:  # keep quaternions unit
            for i in range(len(qn)):
                mujoco.mj_normalizeQuat(m, qn[i])
        vn = v0 + sv * rng.standard_normal(v0.shape)
        qpos = engine.qpos.copy()
        qvel = engine.qvel.copy()
        qpos[rows], qvel[rows] = qn, vn
        q, v = engine.predict(model, timing, qpos=qpos, qvel=qvel, rows=rows)
        dq += _qpos_diff(m, q, qc) ** 2
        dv += (v - vc) ** 2
    return np.sqrt(dq / reps + sq * sq), np.sqrt(dv / reps + sv * sv)


class Windows:
    """Open-loop windows of ``window_s`` over ``recordings``, their whitened residuals and fits.

    ``model``: the nominal model terms apply to (its step divides the recording step). The
    whitening (each window's end-state spread under sensor noise) is measured at the model of
    ``whiten_at`` terms (:meth:`whiten`), so costs of different terms compare on one scale.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        recordings: list[Recording],
        noise_qpos: float,
        noise_qvel: float,
        nthread: int = 2,
        window_s: float = WINDOW_S,
    ):
        if not (noise_qpos > 0 and noise_qvel > 0):
            raise ValueError(f"sensor noise must be positive; got qpos {noise_qpos}, qvel {noise_qvel}")
        self.sysid = _sysid()
        self.sq, self.sv = float(noise_qpos), float(noise_qvel)
        dt = recordings[0].dt
        self.horizon = max(2, int(round(window_s / dt)))
        self.window_s = self.horizon * dt
        self.engine = OneStep(model, recordings, nthread=nthread, horizon=self.horizon, stride=self.horizon)
        keep = self.engine.t_index * dt >= WARMUP_S  # windows start after the actuator history has filled
        if not keep.any():
            self.engine.close()
            raise ValueError(f"recordings too short for {window_s:g} s windows after the first {WARMUP_S:g} s")
        self.rows = np.flatnonzero(keep)
        self.q_rec, self.v_rec = self.engine.qpos_next[self.rows], self.engine.qvel_next[self.rows]
        self.model = self.engine.model
        self.evaluations = 0
        self.sd_q = self.sd_v = None
        self._whitened_at: tuple | None = None
        self._held_at: tuple | None = None

    def close(self) -> None:
        self.engine.close()

    @property
    def n(self) -> int:
        """Number of whitened residuals."""
        return len(self.rows) * 2 * self.model.nv

    def whiten(self, terms: list[tuple[Candidate, float]]) -> None:
        key = tuple((c.kind, c.target, float(th)) for c, th in terms)
        if key == self._whitened_at:  # measured at these terms already (the spread is seeded)
            return
        m, timing = apply(self.model, terms)
        self.sd_q, self.sd_v = _window_spread(self.engine, self.rows, m, timing, self.sq, self.sv)
        self._whitened_at = key

    def residual(self, terms: list[tuple[Candidate, float]]) -> np.ndarray:
        """Whitened end-state residuals of every window under ``terms`` (``n``)."""
        self.evaluations += 1
        m, timing = apply(self.model, terms)
        q, v = self.engine.predict(m, timing, rows=self.rows)
        r = np.concatenate(
            [(_qpos_diff(self.model, q, self.q_rec) / self.sd_q).ravel(), ((v - self.v_rec) / self.sd_v).ravel()]
        )
        return np.where(np.isfinite(r), r, 1e6)  # a diverged window is a large residual, not a crash

    def cost(self, terms: list[tuple[Candidate, float]]) -> float:
        r = self.residual(terms)
        return float(r @ r)

    def fit(self, terms: list[tuple[Candidate, float]], free: list[int], intervals: bool = True):
        """Refit the ``free`` terms' parameters (the others held) from their current values.

        Returns ``(thetas, lo, hi, cost_before, cost_after)``; costs are sums of squares, the
        intervals (``nan`` for held terms) are ``sysid.calculate_intervals``' 95 % half-widths.
        """
        sysid = self.sysid
        theta0 = np.array([th for _, th in terms], float)
        scale = np.array([max(abs(theta0[i]), terms[i][0].step) for i in free])

        def thetas_of(x: np.ndarray) -> np.ndarray:
            th = theta0.copy()
            th[free] = np.asarray(x, float).reshape(-1) * scale
            return th

        def residual(x: np.ndarray) -> np.ndarray:  # the scipy backend passes one point at a time
            return self.residual([(c, th) for (c, _), th in zip(terms, thetas_of(x))])

        params = sysid.ParameterDict()
        for k, i in enumerate(free):
            c = terms[i][0]
            x0 = theta0[i] / scale[k]
            params.add(
                sysid.Parameter(
                    f"{c.kind}:{c.target}", nominal=x0, min_value=c.lower() / scale[k], max_value=x0 + REACH
                )
            )
        r0 = residual(params.as_vector())
        with contextlib.redirect_stdout(io.StringIO()):  # the backend prints its iterations
            opt, _ = sysid.optimize(
                initial_params=params,
                residual_fn=lambda x, _p: ([residual(x)], None, None),
                optimizer="scipy",
                verbose=False,
                max_iters=MAX_ITERS,
                diff_step=FD_STEP,
            )
        x = opt.as_vector()
        r1 = residual(x)
        c0, c1 = float(r0 @ r0), float(r1 @ r1)
        if not c1 < c0:  # no better than where it started: keep the start
            x, r1, c1 = params.as_vector(), r0, c0
        th = thetas_of(x)
        lo, hi = [math.nan] * len(terms), [math.nan] * len(terms)
        if intervals:
            jac = np.stack(
                [
                    (residual(x + FD_INTERVAL * e) - residual(x - FD_INTERVAL * e)) / (2 * FD_INTERVAL)
                    for e in np.eye(len(x))
                ],
                1,
            )
            _, half = sysid.calculate_intervals([r1], jac)
            for k, i in enumerate(free):
                w = float(half[k]) * scale[k]
                lo[i], hi[i] = max(th[i] - w, terms[i][0].lower()), th[i] + w
        return th, lo, hi, c0, c1

    def screen(
        self,
        accepted: list[tuple[Candidate, float]],
        trials: list[tuple[Candidate, float]],
        verify: int = 6,
        stop: Callable[[], bool] | None = None,
    ) -> list[tuple[float, float, float] | None]:
        """Window screen of each trial ``(candidate, step)`` added to ``accepted``: ``(gain, theta, drop)``.

        One window rollout per trial: the secant ``J`` of the whitened window residuals over
        ``step`` (in the candidate's units; its sign picks the side) predicts the drop of the sum
        of squares at the best admissible multiple ``theta``: the linearised ``gain``. The
        ``verify`` best by it are then run at ``theta``: ``drop`` is the drop measured there (``nan``
        for the others); a secant across a contact event or a filter's onset can promise a drop
        that is not there. A transport delay (whole steps) is run at ``step`` itself. The whitening
        is measured at ``accepted``, whose continuous terms are refit on the windows first
        (:meth:`refit_held`). Cheap enough for the whole library; :meth:`test` then refits.
        ``stop()``: once true, the trials left are not run (``None`` in their place).
        """
        accepted = self.prepare(accepted)  # as the window test compares (see refit_held)
        r0 = self.residual(accepted)
        base = float(r0 @ r0)
        out: list[tuple[float, float, float] | None] = []
        for c, step in trials:
            if stop is not None and (out and out[-1] is None or stop()):
                out.append(None)
                continue
            r1 = self.residual(list(accepted) + [(c, step)])
            if c.kind == "actuator_delay":
                d = base - float(r1 @ r1)
                out.append((max(d, 0.0), step, d))
                continue
            j = r1 - r0
            jj, jr = float(j @ j), float(j @ r0)
            if not (jj > 0 and np.isfinite(jj)):
                out.append((0.0, 0.0, math.nan))
                continue
            theta = max(-jr / jj * step, c.lower())  # the quadratic's minimum, within the bound
            t = theta / step
            out.append((max(-(2.0 * t * jr + t * t * jj), 0.0), theta, math.nan))
        ran = [i for i in range(len(out)) if out[i] is not None]
        for i in sorted(ran, key=lambda i: -out[i][0])[:verify]:
            g, theta, d = out[i]
            if stop is not None and stop():  # unverified: left out of the ranking (nan)
                break
            if math.isnan(d) and g > 0:
                out[i] = (g, theta, base - self.cost(list(accepted) + [(trials[i][0], theta)]))
        return out

    def prepare(self, accepted: list[tuple[Candidate, float]]) -> list[tuple[Candidate, float]]:
        """Make the windows ready to compare trials added to ``accepted``: the whitening measured
        there and its continuous terms refit on the windows (:meth:`refit_held`); both are cached,
        so a screen or test at the same terms starts at once. Returns the refit terms."""
        self.whiten(accepted)
        return self.refit_held(accepted)[0]

    def refit_held(self, accepted: list[tuple[Candidate, float]]) -> tuple[list[tuple[Candidate, float]], float]:
        """``accepted`` with its continuous terms refit together on the windows, and its cost.

        The window test compares nested fits on the same windows: a trial's gain is what it adds
        beyond the best window fit of the terms already named, not the correction of their one-step
        values it could also buy (a stand-in correlated with an imperfect large term). Cached.
        """
        key = tuple((c.kind, c.target, float(th)) for c, th in accepted)
        if self._held_at is not None and self._held_at[0] == key:
            return self._held_at[1], self._held_at[2]
        free = [i for i, (c, _) in enumerate(accepted) if c.kind != "actuator_delay"]
        if free:
            th, _, _, _, cost = self.fit(list(accepted), free, intervals=False)
            held = [(c, float(t)) for (c, _), t in zip(accepted, th)]
        else:
            held, cost = list(accepted), self.cost(accepted)
        self._held_at = (key, held, cost)
        return held, cost

    def test(
        self,
        accepted: list[tuple[Candidate, float]],
        trials: list[tuple[Candidate, float]],
        stop: Callable[[], bool] | None = None,
    ) -> list[tuple[float, float, float, float] | None]:
        """Window likelihood-ratio of each trial term added to ``accepted``: ``(gain, theta, lo, hi)``.

        ``stop``: asked after each trial; once it returns true the trials left are not run (``None``).

        ``gain`` is the drop of the whitened window sum of squares when the term, started at
        ``theta`` (its one-step or screened estimate; halved toward the nominal value while the
        windows fit worse there than without it, :meth:`_nested_start`), is refit on the windows, from ``accepted``
        refit there first and then held (nested fits, :meth:`refit_held`); the whitening is
        measured at ``accepted``; ``lo, hi`` the refit's 95 % interval (``nan`` for a delay).
        """
        held = self.prepare(accepted)
        base = self.refit_held(accepted)[1]
        out: list[tuple[float, float, float, float] | None] = []
        stopped = False
        for c, theta in trials:
            stopped = stopped or bool(out and stop is not None and stop())
            if stopped:
                out.append(None)
                continue
            terms = held + [(c, theta)]
            if c.kind == "actuator_delay":
                out.append((base - self.cost(terms), theta, math.nan, math.nan))
                continue
            terms = self._nested_start(held, c, theta, base)
            th, lo, hi, _, c1 = self.fit(terms, [len(accepted)])
            out.append((base - c1, float(th[-1]), lo[-1], hi[-1]))
        return out

    def _nested_start(
        self, held: list[tuple[Candidate, float]], c: Candidate, theta: float, base: float
    ) -> list[tuple[Candidate, float]]:
        """``held`` plus ``c`` at a start no worse than ``held`` alone (cost ``base``), if one of
        ``theta``'s :data:`START_HALVINGS` halvings toward the nominal value is; else the last.

        The trial's nominal value is the model without it, so its nested window fit can always
        end at least as well as ``base``; a local optimiser started where the windows diverge does
        not get there (measured: a cheetah ground damping started at its one-step bound, x 0.1,
        ends at a gain of -657,277; started halfway it gains 449 at x 0.75 against the true x 0.47).
        """
        for _ in range(START_HALVINGS):
            if not self.cost(held + [(c, theta)]) > base:
                break
            theta = 0.5 * theta
        return held + [(c, theta)]


def refit(
    model: mujoco.MjModel,
    recordings: list[Recording],
    terms: list[tuple[Candidate, float]],
    noise_qpos: float,
    noise_qvel: float,
    nthread: int = 2,
    window_s: float = WINDOW_S,
) -> MultiStepFit:
    """Refit ``terms`` (``(candidate, theta)`` from the one-step fit) on ``window_s`` windows.

    ``model``: the nominal model the terms apply to (its step must divide the recording step).
    Returns the refit ``theta`` of every term in order (delays unchanged) with 95 % intervals
    (a delay's interval is ``nan``: the one-step fit's stands).
    """
    if not terms:
        raise ValueError("nothing to refit: no terms")
    win = Windows(model, recordings, noise_qpos, noise_qvel, nthread=nthread, window_s=window_s)
    try:
        win.whiten(terms)
        free = [i for i, (c, _) in enumerate(terms) if c.kind != "actuator_delay"]
        if not free:  # delays only: nothing continuous to refit
            c0 = win.cost(terms) / win.n
            return MultiStepFit(
                [th for _, th in terms],
                [math.nan] * len(terms),
                [math.nan] * len(terms),
                c0,
                c0,
                win.window_s,
                len(win.rows),
                win.evaluations,
            )
        th, lo, hi, c0, c1 = win.fit(terms, free)
        return MultiStepFit(th.tolist(), lo, hi, c0 / win.n, c1 / win.n, win.window_s, len(win.rows), win.evaluations)
    finally:
        win.close()
