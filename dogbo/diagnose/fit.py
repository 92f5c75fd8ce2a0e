"""Select and fit physics terms on teacher-forced residuals, with instrumental variables.

Why instruments: the one-step residual ``r_t = v_{t+1} - f(x̃_t)`` contains the input noise of
``x̃_t`` with unit gain, and a candidate's sensitivity ``s_t`` evaluated at the same noisy
``x̃_t`` correlates with it (friction's ``sign(v)``, damping's ``v``, contact terms): ordinary
least squares then finds friction, armature or ground terms in clean data. The sensitivity
evaluated at ``x̂_t`` — the state predicted from the previous sample — is an instrument ``z_t``:
correlated with the true sensitivity, independent of this sample's noise. Estimates are
``θ = Σ w z r / Σ w z s``; the evidence of a candidate is ``T = (Σ w z r)² / (κ_c Σ w z²)``
where ``κ_c`` is the same statistic on the noise-floor replicates (what noise alone gives, with
the residuals' heteroscedasticity and autocorrelation), so ``T`` is χ²₁-like under the null.
The floor's mean residual (noise acting through nonlinear contacts) is subtracted first.

Selection: the candidate with the largest ``T`` is accepted if ``T > ACCEPT_EVIDENCE``; it is
refit by instrumental Gauss-Newton (timing terms: as both native models, integer transport delay
and first-order lag, by sum of squares — commands are recorded exactly, so their sensitivities
carry no input noise — the better one kept; a group term, target ``all``, against its best single member, named unless
the group fits better by a term's worth); the model is re-linearised at the accepted terms and
the search repeats. Below the bar (or after a rejected refit), the window test: the front runners
with ``T >= PRESCREEN_EVIDENCE`` and the best of the rest on a window screen are refit on open-loop
windows, and the best accepted on a large enough drop (``WINDOW_ACCEPT``). A final joint
instrumental Gauss-Newton refits all continuous terms and gives sandwich covariances.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import mujoco
import numpy as np
from scipy.optimize import minimize_scalar

from dogbo.diagnose.candidates import MAX_DELAY_STEPS, TIMING, Candidate, apply
from dogbo.diagnose.noise import Floor
from dogbo.diagnose.residual import OneStep

ACCEPT_EVIDENCE = 100.0  # a term must reach T > 100 (10 sigma): calibrated on clean twins
MAX_TERMS = 8
# window test (multistep.Windows.test) of front runners the one-step bar leaves below it: the top
# CONFIRM_TOP with T >= PRESCREEN_EVIDENCE are refit on open-loop windows and the best accepted if
# its whitened window sum of squares drops by more than WINDOW_ACCEPT (calibrated on clean twins)
PRESCREEN_EVIDENCE = 30.0
CONFIRM_TOP = 3
# ... joined by the WINDOW_SCREEN_TOP best of the whole pool on the window screen (one window
# rollout each, multistep.Windows.screen: a linearised estimate, the best verified by a run there)
# whose verified drop exceeds WINDOW_SCREEN_MIN, half the bar (the refit starts at that estimate
# and only improves on it). A small effect that accumulates over a window can rank low on one-step
# evidence (docs/diagnosis.md, "How it works")
WINDOW_SCREEN_TOP = 3
WINDOW_SCREEN_MIN = 200.0
WINDOW_ACCEPT = 400.0
# prior cost of one front runner's window test, in one-step replays of the training set, until
# this run has measured one (cheetah: about 2.2 s per front runner against 0.11 s per replay)
WINDOW_TRIAL_REPLAYS = 20.0
# prior cost of one refit of a screened front runner, in one-step replays, until this run has
# measured one of its kind: a Gauss-Newton fit takes 2-6 iterations of 5-9 replays, and a joint's
# dissipation or an actuator's transfer is refit as three rivals
REFIT_PRIOR_REPLAYS = 45.0
KAPPA_FLOOR = 1.0  # null level of the evidence: at least what white noise gives
DISSIPATION = ("frictionloss", "damping", "damping_quadratic")  # refit as rivals on the same joint
RESCREEN = 6  # front runners re-linearised in each later screen
# a group term (target "all") keeps its name only if it fits better than its best single member
# by what a term of its own needs (the bar, in evidence units): otherwise the member is named.
# Measured: an acrobot elbow armature (+0.070) screened as the all-joint armature at T = 36,762
# beside the elbow alone at 36,663 — the passive shoulder's share is 100, one term's worth at most
PARSIMONY_EVIDENCE = ACCEPT_EVIDENCE
# kinds screened with secants of several reaches (multiples of the candidate's step), the best kept:
# - a contact offset: a contact millimetres away in the model is untouched by a small step;
# - ground friction: where the model's contacts stick, a small change of the friction coefficient
#   changes nothing, while a much more slippery ground (the robot slides) changes a lot; the tangent
#   at the nominal value misses it (docs/diagnosis.md)
SECANTS = {"contact_offset": (1.0, -1.0, 2.5, -2.5), "ground_friction": (1.0, -1.0, 5.0, -5.0, -10.0, -15.0)}
# accepting these changes which contacts exist or how noise passes through them (a contact offset
# adds or removes contacts; a ground term turns sticking feet into sliding ones, or softens the
# contact that amplifies position noise): the floor is recalibrated at the accepted model. Measured:
# a cheetah on ground friction x 0.49, found at T = 25,805, left two thirds of the excess over the
# nominal model's floor and so was not named; over its own floor it is complete
REFLOOR = ("contact_offset", "ground_friction", "ground_stiffness", "ground_damping")
BLOCK_S = 0.25  # blocks of the residuals' own spread in the intervals (longer than a contact event)
WARMUP_S = 0.2  # the first 0.2 s of each recording is not fitted (actuator history, filter state)
Z95 = 1.959964


def _refit_kind(c: Candidate) -> str:
    """The budget's name for the refit of ``c``: dissipation and actuator terms refit three rivals."""
    if c.kind in DISSIPATION:
        return "refit:dissipation"
    if c.kind in TIMING or c.kind == "actuator_gain":
        return "refit:actuator"
    return "refit:group" if c.group else "refit"


def _stamp(trace: list[dict], clock: Callable[[], float], since: float) -> float:
    """Write the seconds the last trace step took (screen, refit, window tests), once; the time now."""
    now = clock()
    if trace and "seconds" not in trace[-1]:
        trace[-1]["seconds"] = now - since
    return now


def structure_left(trace: list[dict], cut: bool = False) -> float:
    """The evidence (one-step units) of the strongest structure the search left unexplained.

    The best evidence of the last, rejected screen. A search the budget ``cut`` after an
    acceptance has not screened what is left: the runner-up evidence of its last screen stands in
    (measured beside the term then accepted, so no lower than what was left if they were other names
    for it; a budget cut lowers confidences, never raises them. Measured: with 0 there, a walker
    twin's small knee friction, cut after its fourth term, was reported as a hip armature and a
    knee damping both at confidence 1.0 beside a runner-up at T = 461). A search that ended on an
    acceptance otherwise (all terms taken): 0. When that screen's best reached the bar but its nonlinear
    refit found no improvement, its linearised evidence measured nothing real (a hopper knee's
    damping at T = 689 beside a ground friction at T = 637 whose refit stayed at 0, with nothing
    above 19 on the windows); then what is left is what the window test verified — its best
    gain in evidence units, as a window acceptance counts it — and, without a window test, the
    linearised evidence stands.
    """
    if not trace:
        return 0.0
    last = trace[-1]
    if last.get("accepted"):
        return float(max([0.0, *last.get("runner_evidence", [])])) if cut else 0.0
    verified = list(last.get("window_tests", {}).values()) + list(last.get("window_screen", {}).values())
    if last.get("rejected_by_refit") and verified:
        gains = [g for g in verified if np.isfinite(g)]
        return float(max([0.0, *gains]) * ACCEPT_EVIDENCE / WINDOW_ACCEPT)
    return float(last["evidence"])


class Budget:
    """A deadline for the search: once it has passed, the search stops at its next checkpoint.

    Checkpoints: before each screen, between the candidates of a screen (the rest stay unscreened),
    before a refit, the window screen (and between its candidates), the window test (and between
    its front runners), its dissipation, parsimony and rival refits, and the drop-one tests. A step
    is started only if its expected cost (:meth:`expect`: the longest one of its kind this search
    has measured, else a prior in one-step replays; a refit: at least its native fits at the
    longest fit measured; a window step: one front runner's window fit),
    and what accepting its term costs later, end before the deadline. A rival test priced out is
    replaced by the runner-up's own window gain. A front runner above the one-step bar whose refit
    would not is tried at its screened value (two replays; the joint refit refines it): what the
    search was spent finding is kept if it fits better, and the search closes. What was skipped is
    listed in :attr:`skipped` (the report says it). ``seconds`` ``None``: no deadline.
    """

    def __init__(
        self,
        seconds: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
        per_term: float = 0.0,
        replay_s: float = 0.0,
        refloor_s: float = 0.0,
        floor_s: float = 0.0,
    ):
        self.clock = clock
        self.deadline = None if seconds is None else clock() + float(seconds)
        self.skipped: list[str] = []
        self.closed = False  # the search is over (a last term tried unrefit): every checkpoint stops
        # the stages after the search cost more with every accepted term (joint refit, held-out
        # need and windows): the deadline comes ``per_term`` seconds earlier per term accepted
        self.per_term = float(per_term)
        self.terms = 0
        self.replay_s = float(replay_s)  # one one-step replay of the training set: the unit of priors
        # once the search has recalibrated the floor (REFLOOR), the stages after it calibrate it again
        # (at the joint refit's values, and the held-out floor on the corrected model): that much
        # more is reserved from then on
        self.refloor_s = float(refloor_s)
        self.refloored = False
        self.floor_s = float(floor_s)  # one floor calibration on the training set (a search's refloor)
        self.costs: dict[str, float] = {}  # the longest measured step of each kind (seconds)
        self.search_end: float | None = None  # when the search handed over to the joint refit
        self.slack: float | None = None  # seconds left at the search's end (negative: past the deadline)

    @property
    def hit(self) -> bool:
        return bool(self.skipped)

    def left(self) -> float:
        """Seconds to the deadline, the accepted terms' finishing cost taken off (inf: no deadline;
        0 once the search is closed)."""
        if self.deadline is None:
            return math.inf
        if self.closed:
            return 0.0
        return self.deadline - self.per_term * self.terms - self.refloor_s * self.refloored - self.clock()

    def over(self) -> bool:
        return self.left() <= 0.0

    def fits(self, seconds: float) -> bool:
        """Whether a step expected to take ``seconds`` ends before the deadline."""
        return seconds < self.left()

    def expect(self, kind: str, prior: float) -> float:
        """The expected seconds of a step of ``kind``: the longest measured, else ``prior``."""
        return self.costs.get(kind, prior)

    def record(self, kind: str, seconds: float) -> None:
        """Measured: a step of ``kind`` took ``seconds``."""
        self.costs[kind] = max(self.costs.get(kind, 0.0), float(seconds))

    def skip(self, what: str) -> None:
        self.skipped.append(what)


@dataclasses.dataclass
class Term:
    """An accepted candidate with its parameter, 95 % interval and evidence."""

    cand: Candidate
    theta: float
    lo: float = math.nan
    hi: float = math.nan
    evidence: float = 0.0  # T at acceptance
    dsse: float = 0.0  # whitened sum of squares it removes at the final fit (drop-one)
    share: float = 0.0  # share of the nominal model's excess sum of squares it explains


@dataclasses.dataclass
class Selection:
    """The named terms, the search's trace and the completeness sums: raw whitened sums of squares
    of the nominal and final models and the floor's mean one, weighted alike."""

    terms: list[Term]
    sse_nominal: float
    sse_final: float
    sse_floor: float
    trace: list[dict]


Terms = list[tuple[Candidate, float]]


class Fitter:
    """Fits terms of ``cands`` to ``engine``'s one-step residuals against ``floor``."""

    prepare: Callable[[Terms], object] | None = None
    _ready_at: tuple | None = None  # the terms the windows were last made ready at

    def __init__(
        self,
        engine: OneStep,
        cands: list[Candidate],
        floor: Floor,
        progress=None,
        refloor: Callable[[mujoco.MjModel], Floor] | None = None,
        confirm: Callable[..., list[tuple[float, float, float, float] | None]] | None = None,
        window_screen: Callable[..., list[tuple[float, float, float]]] | None = None,
        budget: Budget | None = None,
        prepare: Callable[[Terms], object] | None = None,
    ):
        """``refloor(model)``: the noise floor calibrated on ``model``; called after accepting a
        term that changes which contacts exist (a contact offset), whose noise gain differs.

        ``confirm(accepted, trials, stop=None)``: the window test (:meth:`multistep.Windows.test`),
        a ``(gain, theta, lo, hi)`` per trial term (``None`` for those left once ``stop()`` is true);
        front runners the one-step evidence leaves below the bar are accepted on it (see
        :data:`WINDOW_ACCEPT`), and keep the window fit's value and interval (the one-step joint
        refit holds them).

        ``window_screen(accepted, trials)``: the linearised window gain, its estimate and the drop
        measured there (``nan`` where not run) of each ``(candidate, step)``
        (:meth:`multistep.Windows.screen`); when the window test runs, the best of the pool by
        the measured drop join the one-step front runners (see :data:`WINDOW_SCREEN_MIN`); it
        takes ``stop``, a callable that ends its loop early (the budget).

        ``budget``: the search's deadline (:class:`Budget`); past it the search stops gracefully
        at the next checkpoint and says what it skipped.

        ``prepare(terms)``: make the windows ready at ``terms`` (:meth:`multistep.Windows.prepare`:
        the whitening and the window refit of their terms, cached), called, timed and priced before
        a window step at terms the windows were not ready at (a new step's window test, a drop-one
        or rival test)."""
        self.engine, self.cands = engine, cands
        self.budget = budget if budget is not None else Budget()
        self._window_trial_s: float | None = None  # measured seconds per front runner of a window test
        self.confirm = confirm
        self.window_screen = window_screen
        self.prepare = prepare
        self.held: dict[tuple[str, str], tuple[float, float]] = {}
        self.window_keys: list[tuple[str, str]] = []  # window-accepted terms, in order
        self.nominal = engine.model
        self.h = float(engine.model.opt.timestep)
        self.progress = progress
        self.refloor = refloor
        self.qh, self.vh, valid = engine.instrument_states()
        # the first samples of each recording only seed the actuator history (delay, lag)
        t0 = np.concatenate([[0], np.flatnonzero(engine.rec_id[1:] != engine.rec_id[:-1]) + 1])
        start = np.repeat(engine.t_index[t0], np.diff(np.r_[t0, engine.n]))
        valid &= engine.t_index - start >= int(round(WARMUP_S / engine.recordings[0].dt))
        self.valid = valid
        self._cols: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        self._secant: dict[tuple[str, str], float] = {}
        self.set_floor(floor)

    def set_floor(self, floor: Floor) -> None:
        """Weights, target and null levels from ``floor``."""
        self.floor = floor
        self.w = np.where(self.valid[:, None], 1.0 / floor.var, 0.0)
        self.target = self.engine.qvel_next - floor.bias
        self.floor_e = floor.e - floor.bias[None]
        # the floor's mean whitened sum of squares, raw like the completeness sums it is compared with
        self.sse_floor = float(np.mean([(self.w * e * e).sum() for e in floor.e]))
        self.kappa: dict[tuple[str, str], float] = {}

    def _secant_at(self, c: Candidate, theta: float) -> float:
        """Step multiplier of ``c``'s columns near ``theta``: the screened reach, toward theta's side."""
        if c.kind not in SECANTS:
            return 1.0
        reach = abs(self._secant.get((c.kind, c.target), 1.0))
        return -reach if theta < 0 else reach

    # -- evaluation ---------------------------------------------------------------------------
    def predict(self, terms: Terms, instrument: bool = False) -> np.ndarray:
        model, timing = apply(self.nominal, terms)
        if instrument:
            return self.engine.predict(model, timing, qpos=self.qh, qvel=self.vh)[1]
        return self.engine.predict(model, timing)[1]

    def sse(self, terms: Terms) -> float:
        r = self.target - self.predict(terms)
        return float((self.w * r * r).sum())

    def sse_raw(self, terms: Terms) -> float:
        r = self.engine.qvel_next - self.predict(terms)
        return float((self.w * r * r).sum())

    def columns(self, terms: Terms, c: Candidate, base: np.ndarray, base_h: np.ndarray, scale: float = 1.0):
        """Sensitivity ``s`` (at the recorded states) and instrument ``z`` of ``c`` at ``terms``.

        ``scale`` multiplies the finite-difference step: negative takes the secant on the negative side,
        larger reaches further (contact offsets: a contact millimetres away is one-sided).
        """
        cur = {(t.kind, t.target): th for t, th in terms}.get((c.kind, c.target), 0.0)
        step = scale * (1.0 if c.kind == "actuator_delay" else c.step)
        if cur + step < c.lower():  # a long secant stops at the admissible bound (or turns round there)
            step = c.lower() - cur if cur - c.lower() > 0.25 * abs(step) else abs(step)
        moved = [(t, th) for t, th in terms if (t.kind, t.target) != (c.kind, c.target)] + [(c, cur + step)]
        s = (self.predict(moved) - base) / step
        z = (self.predict(moved, instrument=True) - base_h) / step
        return s, z

    # -- selection ---------------------------------------------------------------------------
    def select(self) -> Selection:
        accepted: Terms = []
        trace: list[dict] = []
        t_step = self.budget.clock()
        cut = False  # the budget ended the search before a screen found nothing more to accept
        for it in range(MAX_TERMS + 1):  # the last screen only measures what is left
            t_step = _stamp(trace, self.budget.clock, t_step)
            self.budget.terms = len(accepted)
            if self.budget.over():
                self.budget.skip(f"screen {it + 1} and any later term ({len(accepted)} accepted by then)")
                cut = True
                break
            base, base_h = self.predict(accepted), self.predict(accepted, instrument=True)
            wr = self.w * (self.target - base)
            taken = {(c.kind, c.target) for c, _ in accepted}
            timed = {a for c, _ in accepted if c.kind in TIMING for a in c.index}
            pool = [
                c
                for c in self.cands
                if (c.kind, c.target) not in taken and not (c.kind in TIMING and timed.intersection(c.index))
            ]
            scores = self.screen(accepted, pool, base, base_h, wr, fresh=(it == 0), name=f"screen {it + 1}")
            if it > 0 and scores and not self.budget.over():
                # re-linearise the front runners at the accepted terms and score them again
                top = [c for _, _, c in sorted(scores, key=lambda x: -x[0])[:RESCREEN]]
                fresh = self.screen(accepted, top, base, base_h, wr, fresh=True, name=f"re-linearisation {it + 1}")
                keys = {(c.kind, c.target) for c in top}
                scores = [x for x in scores if (x[2].kind, x[2].target) not in keys] + fresh
            if self.progress:
                self.progress(f"screen {it + 1}: {len(pool)} candidates")
            if not scores:
                break
            scores.sort(key=lambda x: -x[0])
            evidence, theta, c = scores[0]
            step = {
                "iteration": it + 1,
                "best": f"{c.kind}:{c.target}",
                "evidence": evidence,
                "theta": theta,
                "runner_up": [f"{x[2].kind}:{x[2].target}" for x in scores[1:4]],
                "runner_evidence": [x[0] for x in scores[1:4]],
            }
            trace.append(step)
            if it == MAX_TERMS:
                step["accepted"] = False
                break
            if evidence < ACCEPT_EVIDENCE and self.budget.over():
                self.budget.skip(
                    f"the window test of screen {it + 1}'s best, {c.kind}:{c.target} (T = {evidence:.0f}), "
                    "and any later term"
                )
                step["accepted"] = False
                step["budget"] = True
                break
            if evidence >= ACCEPT_EVIDENCE:
                # priced: the refit (the longest of its kind so far), then what accepting costs (the
                # term's share of the finish, a floor recalibration at a ground term)
                kind = _refit_kind(c)
                after = self.budget.per_term
                if c.kind in REFLOOR and self.refloor is not None:
                    after += self.budget.expect("refloor", self.budget.floor_s)
                # a refit runs one native fit per rival (and again for a group's best member): priced
                # at the longest of its kind, and at least its fits at the longest fit measured
                # (measured: a first all-joint damping, priced as one fit, took 12.5 s, six fits,
                # and ended a cheetah diagnosis at 63 s of its 60)
                fits = self._refit_fits(accepted, c)
                per_fit = self.budget.expect("refit_per_fit", REFIT_PRIOR_REPLAYS * self.budget.replay_s)
                cost = max(self.budget.expect(kind, 0.0), fits * per_fit)
                if self.budget.fits(cost + after):
                    t_refit = self.budget.clock()
                    sse_before = self.sse(accepted)
                    c, theta = self.refine(accepted, c, theta)
                    if c.group:
                        c, theta = self._parsimony(accepted, c, theta, scores, step)
                    sse_after = self.sse(accepted + [(c, theta)])
                    spent = self.budget.clock() - t_refit
                    self.budget.record(kind, spent)
                    self.budget.record("refit_per_fit", spent / fits)
                    step.update(refit=f"{c.kind}:{c.target}", refit_theta=theta)
                elif self.budget.fits(2 * self.budget.replay_s + after):
                    # no time for its refit: what the budget was spent finding is kept at its screened
                    # value if that fits better (the joint refit refines it); nothing starts after it
                    self.budget.skip(
                        f"the refit of screen {it + 1}'s best, {c.kind}:{c.target} (T = {evidence:.0f}, expected "
                        f"{cost:.0f} s): tried at its screened value; nothing later was started"
                    )
                    self.budget.closed = True
                    sse_before, sse_after = self.sse(accepted), self.sse(accepted + [(c, theta)])
                    step.update(refit=f"{c.kind}:{c.target}", refit_theta=theta, refit_skipped=True)
                else:
                    self.budget.skip(
                        f"the refit of screen {it + 1}'s best, {c.kind}:{c.target} (T = {evidence:.0f}, expected "
                        f"{cost:.0f} s), and any later term"
                    )
                    step["accepted"] = False
                    step["budget"] = True
                    break
                if sse_after < sse_before:
                    step["accepted"] = True
                    accepted.append((c, theta))
                    if c.kind in REFLOOR and self.refloor is not None:
                        self._refloor(accepted)
                        step["floor_recalibrated"] = True
                    self._prune(accepted, step)
                    continue
                step["rejected_by_refit"] = True  # the nonlinear refit found no improvement
            # below the one-step bar, or rejected by its refit: the window test may still accept
            window = self._window_test(accepted, scores, step) if self.confirm is not None else None
            if window is None:
                step["accepted"] = False
                break
            c, theta, gain, rival, lo, hi = window
            step.update(
                refit=f"{c.kind}:{c.target}",
                refit_theta=theta,
                window_gain=gain,
                window_rival=rival,
                accepted=True,
                one_step_evidence=evidence,
                # in evidence units: the window bar counts as the one-step bar
                evidence=gain * ACCEPT_EVIDENCE / WINDOW_ACCEPT,
                window_share=1.0 - rival / gain,
            )
            step.pop("rejected_by_refit", None)
            accepted.append((c, theta))
            if c.kind != "actuator_delay":
                self.held[(c.kind, c.target)] = (lo, hi)
            if c.kind in REFLOOR and self.refloor is not None:  # as for a one-step acceptance
                self._refloor(accepted)
                step["floor_recalibrated"] = True
            self._prune(accepted, step)
            self.window_keys.append((c.kind, c.target))
        _stamp(trace, self.budget.clock, t_step)
        evidence = {f"{t.get('refit', t['best'])}": t["evidence"] for t in trace}
        # a window-accepted term's rival caps its confidence only if the rival was not accepted too
        # (then it was a second effect, not another name for the same one)
        names = {f"{c.kind}:{c.target}" for c, _ in accepted}
        window_share = {
            f"{t['refit']}": t["window_share"]
            for t in trace
            if "window_share" in t and t.get("window_rival_term") not in names
        }
        self.budget.terms = len(accepted)
        closed, self.budget.closed = self.budget.closed, False  # the slack: time to the deadline itself
        self.budget.slack = self.budget.left()  # negative: the search ended past its deadline
        self.budget.closed = closed
        self.budget.search_end = self.budget.clock()
        terms, _ = self.joint_refit(accepted)
        self.budget.record("joint_refit", self.budget.clock() - self.budget.search_end)
        # the completeness sums (nominal, final, floor) compare raw residuals with raw replicates,
        # weighted by the floor in force (the one recalibrated at accepted ground terms). With the
        # floor's mean subtracted (it is the mean around the smoothed states, not the true ones) a
        # perfect model left 0.5-0.7 of the floor's sum above it on the walker and 0.2 on the hopper
        # and cheetah, and true effects ended weak; raw, clean twins leave -0.002 to 0.04. The search
        # keeps the subtraction: its evidence bar is calibrated so (on raw residuals a clean walker
        # reached T = 107 against the bar of 100)
        sse_nominal, sse_final = self.sse_raw([]), self.sse_raw([(t.cand, t.theta) for t in terms])
        # what is left: the best evidence of the last (rejected) screen (of a search the budget cut
        # after an acceptance, the runners-up of its last screen: see structure_left)
        left = structure_left(trace, cut)
        for t in terms:
            t.evidence = evidence.get(f"{t.cand.kind}:{t.cand.target}", t.evidence)
            # confidence: how far the term's evidence stands above the strongest structure still
            # unexplained (a term barely above the bar, next to a rival barely below it, is not)
            t.share = float(max(0.0, 1.0 - left / t.evidence)) if t.evidence > 0 else 0.0
            # a window-accepted term also stands only as far as above its window rivals
            t.share = min(t.share, window_share.get(f"{t.cand.kind}:{t.cand.target}", 1.0))
        return Selection(terms, sse_nominal, sse_final, self.sse_floor, trace)

    def _refit_fits(self, accepted: Terms, c: Candidate) -> int:
        """How many native fits the refit of ``c`` runs (:meth:`refine`, and :meth:`_parsimony`'s
        refit of a group's best member): a dissipation term one per rival kind on its joint, an
        actuator term gain, delay and lag, any other one."""
        taken = {(t.kind, t.target) for t, _ in accepted}

        def of(x: Candidate) -> int:
            if x.kind in DISSIPATION:
                return max(
                    1,
                    sum(
                        1
                        for y in self.cands
                        if y.kind in DISSIPATION and y.target == x.target and (y.kind, y.target) not in taken
                    ),
                )
            return 3 if x.kind in TIMING or x.kind == "actuator_gain" else 1

        n = of(c)
        if c.group:
            members = [x for x in self.cands if x.kind == c.kind and not x.group and set(x.index) <= set(c.index)]
            n += max((of(x) for x in members), default=0)
        return n

    def _try_s(self) -> float:
        """Seconds to try a front runner at its screened value and keep it: two replays and the
        accepted term's share of the finish."""
        return 2 * self.budget.replay_s + self.budget.per_term

    def _window_s(self) -> float:
        """Seconds of one front runner's window fit: as the last window test measured, else the prior."""
        return self._window_trial_s or WINDOW_TRIAL_REPLAYS * self.budget.replay_s

    def _ready(self, terms: Terms, then: float, what: str) -> bool:
        """Make the windows ready at ``terms`` (:attr:`prepare`) if that and a step of ``then``
        seconds after it end in time; else skip ``what`` and say so.

        Priced per continuous term refit (the longest measured, else a front runner's window fit
        each). Measured: priced as one trial, the step of an acrobot search that accepted an
        eighth term and then ran a drop-one test (seven terms refit on the windows first) took
        13 s, 4 s of them the term's refit, and ended 8 s past the deadline."""
        key = tuple((c.kind, c.target, float(th)) for c, th in terms)
        k = max(sum(c.kind != "actuator_delay" for c, _ in terms), 1)
        cost = (
            0.0
            if self.prepare is None or key == self._ready_at
            else k * self.budget.expect("window_ready_per_term", self._window_s())
        )
        if not self.budget.fits(cost + then):
            self.budget.skip(what)
            return False
        if cost:
            t0 = self.budget.clock()
            self.prepare(terms)
            self.budget.record("window_ready_per_term", (self.budget.clock() - t0) / k)
            self._ready_at = key
        return True

    def _refloor(self, accepted: Terms) -> None:
        """Recalibrate the floor at the accepted model (a ground term or contact offset), timed."""
        t0 = self.budget.clock()
        self.set_floor(self.refloor(apply(self.nominal, accepted)[0]))
        self.budget.record("refloor", self.budget.clock() - t0)
        self.budget.refloored = True

    def _prune(self, accepted: Terms, step: dict) -> None:
        """Drop-one window test of the earlier window-accepted terms once a new term is in.

        Several names can buy nearly the same window gain (measured: a walker leg mass +7 %,
        1,435, and an ankle armature, 1,516, which won); the one accepted first stays only if it
        still gains more than :data:`WINDOW_ACCEPT` given all the others, refit there (value and
        interval); otherwise it was another name for what came later, and is dropped (a dropped
        ground term takes its floor with it: the floor is recalibrated at the terms left). A contact
        offset is not tested: it changed which contacts the windows' whitening was measured on.
        """
        if self.confirm is None:
            return
        for key in [k for k in self.window_keys if k[0] != "contact_offset"]:
            i = next(j for j, (c, _) in enumerate(accepted) if (c.kind, c.target) == key)
            rest = accepted[:i] + accepted[i + 1 :]
            # the windows refit the other terms first; the new term's finish share is not yet reserved
            if not self._ready(
                rest, self._window_s() + self.budget.per_term, f"the drop-one window test of {key[0]}:{key[1]}"
            ):
                continue
            [(gain, theta, lo, hi)] = self.confirm(rest, [accepted[i]])
            step.setdefault("window_drop_one", {})[f"{key[0]}:{key[1]}"] = float(gain)
            if gain > WINDOW_ACCEPT:
                accepted[i] = (accepted[i][0], theta)
                if key in self.held:
                    self.held[key] = (lo, hi)
                continue
            accepted.pop(i)
            self.held.pop(key, None)
            self.window_keys.remove(key)
            step.setdefault("dropped", []).append(f"{key[0]}:{key[1]}")
            if key[0] in REFLOOR and self.refloor is not None:
                self._refloor(accepted)

    def _window_test(self, accepted: Terms, scores: list, step: dict) -> tuple | None:
        """The window test of the front runners between the prescreen and the one-step bar:
        ``(candidate, theta, gain, best rival's gain, lo, hi)`` of the best one if its gain passes."""
        trials = [(c, th) for ev, th, c in scores[:CONFIRM_TOP] if ev >= PRESCREEN_EVIDENCE]
        if not trials:
            return None
        # every step below is priced at one front runner's window fit (the seconds per front runner
        # the last window test measured, else the prior) and the accepted term's share of the finish;
        # the screen stops while the first front runner's test still fits (measured: a cheetah search
        # whose unpriced window screen, dissipation refits and rival test ended 4 s past its deadline)
        per = self._window_s()
        step_s = per + self.budget.per_term
        skipped = f"the window test of {len(trials)} front runner(s) (expected {per:.0f} s for the first)"
        if not self._ready(accepted, step_s, skipped):
            return None
        if self.window_screen is not None and not self.budget.fits(2 * step_s):
            self.budget.skip("the window screen of the library")
        elif self.window_screen is not None:
            keys = {(c.kind, c.target) for c, _ in trials}
            rest = [(c, th) for _, th, c in scores if (c.kind, c.target) not in keys]
            if self.progress:
                self.progress(f"window screen of {len(rest)} candidates")
            steps = [(c, self._secant_at(c, th) * (1.0 if c.kind == "actuator_delay" else c.step)) for c, th in rest]
            res = self.window_screen(accepted, steps, stop=lambda: not self.budget.fits(step_s))
            unscreened = sum(1 for r in res if r is None)
            if unscreened:
                self.budget.skip(f"the window screen of {unscreened} of {len(steps)} candidates")
            res = [r if r is not None else (0.0, 0.0, math.nan) for r in res]
            # ranked by the drop measured at the linearised estimate (the fit starts there)
            screened = sorted(
                ((d, th, c) for (_, th, d), (c, _) in zip(res, steps) if np.isfinite(d)), key=lambda x: -x[0]
            )
            step["window_screen"] = {f"{c.kind}:{c.target}": float(d) for d, _, c in screened[: 2 * WINDOW_SCREEN_TOP]}
            trials += [(c, th) for d, th, c in screened[:WINDOW_SCREEN_TOP] if d > WINDOW_SCREEN_MIN]
        # a window test is long (seconds per front runner): it starts only if its first front runner
        # should end in time (at the seconds per front runner the last test took, or the prior), and
        # stops before a front runner that would not; the ones left are skipped and said so
        # (measured: an all-or-nothing test of six front runners, 28 s expected, skipped a walker
        # ankle armature whose window gain is 7,354, on a loaded machine)
        if not self.budget.fits(step_s):
            self.budget.skip(f"the window test of {len(trials)} front runner(s) (expected {per:.0f} s for the first)")
            return None
        if self.progress:
            self.progress(f"window test of {len(trials)} front runner(s)")
        t0 = self.budget.clock()
        done = [0]

        def stop() -> bool:
            done[0] += 1
            return not self.budget.fits((self.budget.clock() - t0) / done[0] + self.budget.per_term)

        res = self.confirm(accepted, trials, stop=stop)
        tested = [i for i, r in enumerate(res) if r is not None]
        self._window_trial_s = (self.budget.clock() - t0) / max(len(tested), 1)
        step_s = self._window_trial_s + self.budget.per_term
        if len(tested) < len(trials):
            left = [f"{c.kind}:{c.target}" for (c, _), r in zip(trials, res) if r is None]
            self.budget.skip(f"the window test of {len(left)} of {len(trials)} front runner(s): {', '.join(left)}")
        trials, res = [trials[i] for i in tested], [res[i] for i in tested]
        step["window_tests"] = {f"{c.kind}:{c.target}": float(r[0]) for (c, _), r in zip(trials, res)}
        # a window fit that ran off to a non-finite or unbounded value found no physical value
        # (windows that diverge all cost the same clipped residual): it is no evidence
        res = [r if np.isfinite(r[0]) and np.isfinite(r[1]) and not np.isinf(r[3]) else (0.0, *r[1:]) for r in res]
        order = sorted(range(len(trials)), key=lambda i: -res[i][0])
        gain, theta, lo, hi = res[order[0]]
        if not gain > WINDOW_ACCEPT:
            return None
        best = trials[order[0]][0]
        if best.kind in DISSIPATION:
            # a joint's Coulomb, viscous and quadratic dissipation look alike in one speed band: each
            # is refit on the windows, from its one-step estimate, and the largest gain kept
            taken = {(c.kind, c.target) for c, _ in accepted}
            start = {(c.kind, c.target): th for _, th, c in scores}
            fits = {best.kind: (gain, best, theta, lo, hi)}
            for x in self.cands:
                if (
                    x.kind in DISSIPATION
                    and x.target == best.target
                    and x.kind != best.kind
                    and (x.kind, x.target) not in taken
                ):
                    if not self.budget.fits(step_s):
                        self.budget.skip(f"the window refit of {x.kind}:{x.target} as a dissipation rival")
                        continue
                    [(g, th, lo_x, hi_x)] = self.confirm(accepted, [(x, start.get((x.kind, x.target), 0.0))])
                    fits[x.kind] = (g, x, th, lo_x, hi_x)
            step["window_dissipation"] = {k: float(v[0]) for k, v in fits.items()}
            gain, best, theta, lo, hi = max(fits.values(), key=lambda v: v[0])
        if best.group:
            best, theta, gain, lo, hi = self._window_parsimony(
                accepted, best, theta, gain, lo, hi, trials, res, scores, step, step_s
            )
        rival = 0.0
        # the runner-up's gain with the winner in: what it adds beyond it (the winner's own
        # dissipation rivals are other names for it, already compared above)
        others = [
            i
            for i in order
            if (trials[i][0].kind, trials[i][0].target) != (best.kind, best.target)
            and not (
                best.kind in DISSIPATION and trials[i][0].kind in DISSIPATION and trials[i][0].target == best.target
            )
        ]
        if others:
            runner = trials[others[0]]
            step["window_rival_term"] = f"{runner[0].kind}:{runner[0].target}"
            with_best = accepted + [(best, theta)]
            what = f"the window rival test of {best.kind}:{best.target} (its runner-up's own window gain stands in)"
            if self._ready(with_best, step_s, what):
                rival = max(float(self.confirm(with_best, [runner])[0][0]), 0.0)
            else:
                # no time to refit the runner-up beside the winner: its gain without the winner stands
                # in (no lower than what it adds beside the winner when the two are names for one
                # effect, as a rival matters; about the same when it is a second effect), so the
                # share is not inflated
                rival = min(max(float(res[others[0]][0]), 0.0), float(gain))
                step["window_rival_unrefit"] = True
        return best, theta, float(gain), rival, lo, hi

    def screen(
        self, accepted: Terms, pool: list[Candidate], base, base_h, wr, fresh: bool, name: str = "screen"
    ) -> list:
        """``(evidence, theta, candidate)`` of each candidate against the current residual.

        ``fresh``: compute the candidates' columns at ``accepted`` (and keep them); otherwise reuse
        the kept columns (the first screen's linearisation). No more columns are computed once the
        budget has only the time to try the screen's best at its screened value (:meth:`_try_s`):
        the candidates left are skipped (and said so under ``name``).
        """
        scores = []
        unscreened = 0
        for c in pool:
            key = (c.kind, c.target)
            if (fresh or key not in self._cols) and (unscreened or not self.budget.fits(self._try_s())):
                unscreened += 1
                continue
            if fresh or key not in self._cols:
                s, z = self.columns(accepted, c, base, base_h)
                if c.kind in SECANTS:  # the secant (side and reach) that fits best
                    best = -1.0
                    for k in SECANTS[c.kind]:
                        s2, z2 = self.columns(accepted, c, base, base_h, scale=k)
                        fit = float((z2 * wr).sum()) ** 2 / max(float((self.w * z2 * z2).sum()), 1e-300)
                        if fit > best:
                            best, s, z, self._secant[key] = fit, s2, z2, k
                self._cols[key] = (s.astype(np.float32), z.astype(np.float32))
            s, z = self._cols[key]
            wz = self.w * z
            zz = float((wz * z).sum())
            zs = float((wz * s).sum())
            if not (np.isfinite(zz) and zz > 0 and np.isfinite(zs) and zs != 0):
                continue
            if key not in self.kappa:  # null level, measured once at the nominal model
                nulls = [float((wz * e).sum()) ** 2 / zz for e in self.floor_e]
                self.kappa[key] = max(float(np.mean(nulls)), KAPPA_FLOOR)
            a = float((z * wr).sum())
            free, lower = a / zs, c.lower()
            theta = max(free, lower)
            # an estimate beyond a bound at the current value (a negative delay, or friction on a
            # frictionless joint) asks for the impossible: no evidence. One beyond a bound away
            # from it (a mass or a ground coefficient past -90 %) points the admissible way and keeps
            # its evidence; the refit then finds how far the bound lets it go.
            if free < lower and lower == 0.0:
                scores.append((0.0, theta, c))
                continue
            scores.append((a * a / (zz * self.kappa[key]), theta, c))
        if unscreened:
            self.budget.skip(f"{name}: {unscreened} of {len(pool)} candidates not screened")
        return scores

    # -- nonlinear refits --------------------------------------------------------------------
    def refine(self, accepted: Terms, c: Candidate, theta: float) -> tuple[Candidate, float]:
        """Refit a new term; an actuator term is refit as gain, delay and lag, the best kept."""
        if c.kind in TIMING or c.kind == "actuator_gain":
            # an actuator's transfer: gain, transport delay and lag compete as native fits
            # (a long lag also looks like a lower gain to first order)
            lag = next((x for x in self.cands if x.kind == "actuator_lag" and x.target == c.target), None)
            delay = next((x for x in self.cands if x.kind == "actuator_delay" and x.target == c.target), None)
            gain = next((x for x in self.cands if x.kind == "actuator_gain" and x.target == c.target), None)
            timed = {a for t, _ in accepted if t.kind in TIMING for a in t.index}
            if timed.intersection(c.index):
                lag = delay = None
            if (
                gain is not None
                and c.kind != "actuator_gain"
                and any((t.kind, t.target) == ("actuator_gain", c.target) for t, _ in accepted)
            ):
                gain = None
            fits = []
            if gain is not None:
                g_th = self._gauss_newton(accepted, gain, theta if c.kind == "actuator_gain" else 0.0)
                fits.append((self.sse(accepted + [(gain, g_th)]), gain, g_th))
            guess_d = {"actuator_delay": theta, "actuator_lag": theta / self.h}.get(c.kind, 1.0)
            guess_tau = {"actuator_delay": theta * self.h, "actuator_lag": theta}.get(c.kind, 2 * self.h)
            if delay is not None:
                d, sd, _ = self.fit_delay(accepted, delay, guess_d)
                fits.append((sd, delay, float(d)))
            if lag is not None:
                tau, sl = self.fit_lag(accepted, lag, guess_tau)
                fits.append((sl, lag, tau))
            _, cand, th = min(fits, key=lambda x: x[0])
            return cand, th
        if c.kind in DISSIPATION:
            # a joint's dissipation: Coulomb, viscous and quadratic drag look alike on a joint that
            # turns in one speed band; each is refit natively and the best sum of squares kept
            taken = {(t.kind, t.target) for t, _ in accepted}
            rivals = [
                x
                for x in self.cands
                if x.kind in DISSIPATION and x.target == c.target and (x.kind, x.target) not in taken
            ]
            fits = []
            for x in rivals:
                th = self._gauss_newton(accepted, x, theta if x is c else 0.0)
                fits.append((self.sse(accepted + [(x, th)]), x.kind != c.kind, x, th))
            _, _, cand, th = min(fits, key=lambda f: f[:2])  # ties: the screened kind
            return cand, th
        return c, self._gauss_newton(accepted, c, theta)

    def _parsimony(self, accepted: Terms, c: Candidate, theta: float, scores: list, step: dict):
        """The refit group term ``c``, or its best single member if the group does not fit better by
        :data:`PARSIMONY_EVIDENCE` (the member with the highest evidence in ``scores``, refit as
        :meth:`refine` refits it; the difference of their sums of squares over the group's null
        level ``kappa``, in ``step["parsimony"]``)."""
        taken = {(t.kind, t.target) for t, _ in accepted}
        members = {
            (x.kind, x.target)
            for x in self.cands
            if x.kind == c.kind and not x.group and set(x.index) <= set(c.index) and (x.kind, x.target) not in taken
        }
        ranked = [(th, x) for _, th, x in sorted(scores, key=lambda s: -s[0]) if (x.kind, x.target) in members]
        if not ranked:
            return c, theta
        if self.budget.over():
            self.budget.skip(f"the parsimony refit of {c.kind}:{c.target}'s best member (the group is named)")
            return c, theta
        th0, member = ranked[0]
        m_cand, m_theta = self.refine(accepted, member, th0)
        kappa = self.kappa.get((c.kind, c.target), KAPPA_FLOOR)
        excess = (self.sse(accepted + [(m_cand, m_theta)]) - self.sse(accepted + [(c, theta)])) / kappa
        step["parsimony"] = {"member": f"{m_cand.kind}:{m_cand.target}", "group_excess": float(excess)}
        if excess < PARSIMONY_EVIDENCE:
            return m_cand, m_theta
        return c, theta

    def _window_parsimony(
        self, accepted: Terms, c: Candidate, theta, gain, lo, hi, trials, res, scores, step, step_s: float = 0.0
    ):
        """The window-accepted group term ``c`` or its best single member, as :meth:`_parsimony`
        decides on the one-step path, on the window gains: the member (the one with the highest
        one-step evidence in ``scores``, refit on the windows unless it was a trial) is named unless
        the group gains more by :data:`WINDOW_ACCEPT` (the window bar, a term's worth). Measured: an
        acrobot elbow damping accepted as the all-joint damping at 637 beside the elbow's 636.
        Returns ``(candidate, theta, gain, lo, hi)``."""
        taken = {(t.kind, t.target) for t, _ in accepted}
        members = [
            (th, x)
            for _, th, x in sorted(scores, key=lambda s: -s[0])
            if x.kind == c.kind and not x.group and set(x.index) <= set(c.index) and (x.kind, x.target) not in taken
        ]
        if not members:
            return c, theta, gain, lo, hi
        th0, member = members[0]
        tried = {(x.kind, x.target): r for (x, _), r in zip(trials, res)}
        if (member.kind, member.target) in tried:
            m_gain, m_theta, m_lo, m_hi = tried[(member.kind, member.target)]
        elif not self.budget.fits(step_s):
            self.budget.skip(f"the window parsimony test of {c.kind}:{c.target}'s best member (the group is named)")
            return c, theta, gain, lo, hi
        else:
            [(m_gain, m_theta, m_lo, m_hi)] = self.confirm(accepted, [(member, th0)])
        ok = np.isfinite(m_gain) and np.isfinite(m_theta) and not np.isinf(m_hi)
        step["window_parsimony"] = {"member": f"{member.kind}:{member.target}", "member_gain": float(m_gain)}
        if ok and gain - m_gain < WINDOW_ACCEPT:
            return member, float(m_theta), float(m_gain), m_lo, m_hi
        return c, theta, gain, lo, hi

    def _gauss_newton(self, accepted: Terms, c: Candidate, theta: float) -> float:
        """Damped instrumental Gauss-Newton from the current value: the first step is the linear
        estimate; a step is halved until the sum of squares improves."""
        th = {(t.kind, t.target): v for t, v in accepted}.get((c.kind, c.target), 0.0)
        best = self.sse(accepted + [(c, th)])
        for _ in range(6):
            terms = accepted + [(c, th)]
            base, base_h = self.predict(terms), self.predict(terms, instrument=True)
            s, z = self.columns(terms, c, base, base_h, scale=self._secant_at(c, th or theta))
            zs = float((self.w * z * s).sum())
            if zs == 0:
                break
            step = float((self.w * z * (self.target - base)).sum()) / zs
            if c.kind in ("mass", "actuator_gain") or c.kind.startswith("ground_"):
                step = float(np.clip(step, -0.5 * (1 + th), 1.0 * (1 + th)))  # relative: at most halve/double
            moved = False
            for _half in range(5):
                new = max(th + step, c.lower())
                val = self.sse(accepted + [(c, new)])
                if val <= best * (1 + 1e-9):
                    th, best, moved = new, val, True
                    break
                step /= 2
            if not moved or abs(step) <= 1e-3 * max(abs(th), 1e-9):
                break
        return th

    def fit_delay(self, accepted: Terms, c: Candidate, guess: float) -> tuple[int, float, dict[int, float]]:
        """Integer delay (model steps) by local search on the sum of squares."""
        tried: dict[int, float] = {}

        def f(d: int) -> float:
            if d not in tried:
                tried[d] = self.sse(accepted + [(c, float(d))])
            return tried[d]

        d = int(np.clip(round(guess), 1, MAX_DELAY_STEPS))
        while True:
            best = min([x for x in (d - 1, d, d + 1) if 1 <= x <= MAX_DELAY_STEPS], key=f)
            if best == d:
                break
            d = best
        for x in (d - 1, d + 1):  # both neighbours, for the interval
            if 1 <= x <= MAX_DELAY_STEPS:
                f(x)
        return d, tried[d], tried

    def fit_lag(self, accepted: Terms, c: Candidate, guess: float) -> tuple[float, float]:
        """First-order lag τ (s) by a bounded scalar search on log τ around ``guess``."""
        lo, hi = math.log(self.h / 4), math.log(0.5)
        g = float(np.clip(math.log(max(guess, self.h / 4)), lo, hi))
        res = minimize_scalar(
            lambda x: self.sse(accepted + [(c, math.exp(x))]),
            bounds=(max(lo, g - 2.0), min(hi, g + 2.0)),
            method="bounded",
            options={"xatol": 0.01},
        )
        return float(math.exp(res.x)), float(res.fun)

    def _blocks(self) -> list[np.ndarray]:
        """Sample indices in contiguous blocks of BLOCK_S within each recording (fitted samples only)."""
        dt = self.engine.recordings[0].dt
        per = max(int(round(BLOCK_S / dt)), 1)
        key = self.engine.rec_id * (self.engine.t_index.max() // per + 1) + self.engine.t_index // per
        key = np.where(self.valid, key, -1)
        return [np.flatnonzero(key == k) for k in np.unique(key[key >= 0])]

    def joint_refit(self, accepted: Terms) -> tuple[list[Term], float]:
        """Joint instrumental Gauss-Newton of the continuous terms; intervals; drop-one evidence."""
        if not accepted:
            return [], self.sse([])
        thetas = [th for _, th in accepted]
        cont = [
            i for i, (c, _) in enumerate(accepted) if c.kind != "actuator_delay" and (c.kind, c.target) not in self.held
        ]
        var = None
        blocks = self._blocks()
        for _ in range(4):
            terms = [(c, th) for (c, _), th in zip(accepted, thetas)]
            if not cont:
                break
            base, base_h = self.predict(terms), self.predict(terms, instrument=True)
            cols = [self.columns(terms, accepted[i][0], base, base_h) for i in cont]
            smat = np.stack([s.ravel() for s, _ in cols], 1)
            zmat = np.stack([z.ravel() for _, z in cols], 1)
            wv = self.w.ravel()
            zs = zmat.T @ (smat * wv[:, None])
            g = zmat.T @ (wv * (self.target - base).ravel())
            try:
                delta = np.linalg.solve(zs, g)
                inv = np.linalg.inv(zs)
            except np.linalg.LinAlgError:
                break
            # sandwich: the null spread of Z'W e, measured on the floor replicates ...
            null = np.stack([zmat.T @ (wv * e.ravel()) for e in self.floor_e])
            meat = null.T @ null / len(null)
            cov = inv @ meat @ inv.T
            # ... and the residuals' own spread over blocks of samples (what the terms leave
            # unexplained, and its serial correlation): per parameter the wider one
            u = (zmat * (wv * (self.target - base).ravel())[:, None]).reshape(self.engine.n, -1, len(cont))
            score = np.stack([u[b].sum((0, 1)) for b in blocks])
            score -= score.mean(0)
            cov_blocks = inv @ (score.T @ score * len(blocks) / max(len(blocks) - 1, 1)) @ inv.T
            var = np.maximum(np.diag(cov), np.diag(cov_blocks))
            for k, i in enumerate(cont):
                thetas[i] = max(thetas[i] + float(delta[k]), accepted[i][0].lower())
            if np.all(np.abs(delta) <= 1e-3 * np.maximum(np.abs([thetas[i] for i in cont]), 1e-12)):
                break
        terms = [(c, th) for (c, _), th in zip(accepted, thetas)]
        sse_final = self.sse(terms)
        out = []
        for i, (c, th) in enumerate(terms):
            others = [t for k, t in enumerate(terms) if k != i]
            term = Term(c, th, dsse=self.sse(others) - sse_final)
            if c.kind == "actuator_delay":
                _, _, tried = self.fit_delay(others, c, th)
                best = min(tried.values())
                kap = self.kappa.get((c.kind, c.target), 1.0)
                ok = [d for d, v in tried.items() if v - best <= Z95**2 * kap]
                term.lo, term.hi = float(min(ok)), float(max(ok))
            elif (c.kind, c.target) in self.held:
                term.lo, term.hi = self.held[(c.kind, c.target)]
            elif var is not None and i in cont:
                sd = math.sqrt(max(var[cont.index(i)], 0.0))
                term.lo, term.hi = max(th - Z95 * sd, c.lower()), th + Z95 * sd
            out.append(term)
        return out, sse_final
