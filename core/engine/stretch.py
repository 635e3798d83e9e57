"""The engine's quiet tick compiled: a stretch of steady ticks between events (issue 25).

A *quiet* tick is one on which nothing happens that needs the engine's Python: the mode
ladder's calm holds (:class:`core.engine.machine.Calm`), the mode is flown by eqs. 7-8 on the
estimate with an along-wall speed constant through the calm (SERVOING and CORNER:
``ControlLaws._follow``; WALL END; TOO NEAR without an evasion; and on dead reckoning LOST
WALL's hold-off and the lost-wall FAILSAFE's hold: ``Stretch._stretch_law``), no sonar frame
comes, the surge monitor
has nothing to say, no axis saturates. :func:`quiet_tick_nb` is such a tick in ONE compiled
call from the sensors' sample rows, exact to :meth:`core.engine.Engine.tick` on it: the
intake (the estimator's own compiled rules, :func:`core.fusion.intake_dvl` ...), the
estimate (:func:`core.fusion.propagate_state`), the calm's watches (the deadline, a credible
wall, the standoff's ``x - 2 sigma_x``, the navigation ages: :func:`core.engine.machine.
credible_of`, :func:`core.control.nearest_wall`), the surge look and eqs. 7-8 with the
tuning journal's tick (:func:`core.control.looked_control_tick`) and what the tick sends
(:func:`core.control.thrust_sent`). Every rule is the one function the Python path calls.

**The contract**: :func:`quiet_tick_nb` either completes its tick exactly as ``Engine.tick``
would (returns :data:`QUIET`), or it stops at a stage boundary with the engine's arrays as
``Engine.tick`` has them there and returns the stage's code; ``Engine.finish_tick(code, rows,
m)`` then does the rest of that tick in Python (the tick's samples made from the rows). The
Python objects of a stretch (the estimator's latest samples, ``Engine._nav_t``, the Estimate,
the errors dict, ``tau``, the loop statistics, the journal's segment time) are made only at
its end or break, by ``Engine.end_stretch()``, from the kit's arrays; ``Engine.snapshot()``
and a recording's records then see exactly what the per-tick path leaves.

The sample rows (``rows[:m]``, float64 ``(>= m, 8)``): the layout of :mod:`core.sample_rows`
(column 0 the kind: 0 DVL, 1 gyro, 2 attitude, 3 depth; column 1 the time, s; then the
values as the samples carry them: DVL u, v, w (m/s), altitude (m), column 6 its bottom lock
(1.0 valid); gyro r (rad/s, always valid); attitude phi, theta, psi (rad); depth z (m, the
reading as its DepthSample has it); column 7 is not read); kind 4 (:data:`KIND_SONAR`) marks
a sonar detection delivered in the tick (column 1 its capture time; nothing else read).
:func:`samples_of_rows` makes the sample objects of rows (the Python path's; a marked
detection the driver's object), :func:`rows_of_samples` the rows of samples.

What breaks a stretch (the tick goes to Python at that stage, :data:`STAGES`):

- :data:`BREAK_INTAKE` (nothing of the tick done): a row of another kind, a depth sample the
  gate refuses or that is not a number (the Python path alerts, counts, may take a jump);
- :data:`BREAK_PROPAGATE` (the intake done): the estimator's history ring full, or a time
  before its last tick (the Python propagate grows it / restamps);
- :data:`BREAK_HEALTH` (the estimate made): the 4 Hz health check due (``HEALTH_CHECK_S``):
  ``Engine.finish_tick`` runs it in Python (``Watchdog._link_problem``: the link's health,
  which must be up to date with the stretch's rows) and, with no problem, the tick goes on
  compiled from the calm (``K_RESUME``) and the stretch with it (the kit kept);
- :data:`BREAK_CALM` (the estimate made, the health check run if due): the calm's deadline,
  a watch failing, the DVL's velocity not fresh or the estimate's velocity not finite (the
  ladder then runs the look or walks, in Python);
- :data:`BREAK_LOOK` (the surge monitor's step run, or left to its update): news from it;
- :data:`BREAK_LAW` (the law and the journal's tick run): an axis saturated (the
  saturation alert's timer) or a thrust that is not finite (the alarm);
- :data:`BREAK_FIX` (the law run, its thrust in ``tau_out`` and the kit, not yet sent): a
  sonar detection delivered in the tick (a :data:`KIND_SONAR` row among its rows, or marked
  by :func:`fix_due_nb`), which ``Engine.tick`` processes after its law and send:
  ``Engine.stretch_fix(det, rows, m)`` processes it in Python on the kit's own arrays and,
  when the outcome is quiet (the fix applied, no alert, no mode change, the calm's key
  unchanged), the tick ends compiled (the next call on the same tick returns :data:`QUIET`
  with its thrust and record) and the stretch goes on with its kit; else the tick is
  finished in Python (as ``finish_tick``) and the kit dropped.

What is checked once, when the kit is made (``Engine.stretch_kit``, None when any fails):
the calm built and its key (``CALM_KEY``) the engine's (only events change it), its one tick
look the surge monitor's (left to the law, or run by the ladder: the same step before the
same law) or none, a law of :meth:`Stretch._stretch_law`, the thrust on, the three navigation
devices heard, no recorder (but one a stretch driver taps: :meth:`Stretch.recorder_taps_stretch`), no link report, no sonar beams, no open saturation, no refusal
run of the depth gate, the journal's segment the law's (no step test holding, no command
pending).

A kit stays the stretch's across calls (and ``stretch_kit`` returns it again) until a Python
tick, a command (the calm dropped), another array in the engine (a ring grown, a restore) or
a break ``finish_tick`` does not go on from. The driver: ``ek = engine.stretch_kit()``; per tick
``code = quiet_tick_nb(ek, rows, m, t, tau, rec)`` (from a compiled loop), the command sent by
the driver when 0; at the stretch's end ``engine.end_stretch()``; on a code, the link's
health brought up to date, then ``engine.finish_tick(code, rows, m)`` (it sends the tick's
thrust through the link, and leaves the engine's objects made). At :data:`BREAK_HEALTH` a
driver that goes on with its stretch calls ``engine.stretch_health(rows, m)`` instead: the
check alone; True (nothing found), and ``quiet_tick_nb`` on the same rows and time goes on
with the tick, no object made; False, and the tick was finished in Python as finish_tick does.
At :data:`BREAK_FIX` likewise ``engine.stretch_fix(det, rows, m)`` (``det`` the tick's
detection, the object the per-tick path's poll hands over): True, and ``quiet_tick_nb`` on
the same rows and time returns 0 with the thrust to send and the record; False, finished in
Python. A tick that delivered a detection and breaks at another stage hands it on too:
``finish_tick(code, rows, m, det)``, ``stretch_health(rows, m, det)`` (processed after the
law, as the per-tick path does).

Timing figures: the ``compute`` entries of a stretch's ticks are the stretch's wall time over
its ticks (each tick the mean), its ``wall_period`` entries likewise (timing fields only).
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
from numba import njit

from core.control import (SATURATION_FLAGS, control_tick, depth_limit, depth_limit_py,
                          hold_off_distance, looked_control_tick, thrust_sent)
from core.engine.config import DVL_FRESH_S, HEALTH_CHECK_S
from core.engine.ladder import CALM_KEY
from core.engine.laws import ControlLaws
from core.engine.machine import calm_watches_hold
from core.fusion import (_AGE, _DR, _T, _CODE, _PSI, _R, _THETA, _PHI, _U, _V, _VAR_X,
                         _W, _X, _YDOT, _Z, DEPTH_FIRST, DEPTH_IN_GATE, GYRO_PLAUSIBLE,
                         depth_gate, gyro_plausible, intake_attitude, intake_dvl, intake_gyro,
                         note_floor, propagate_state, water_depth)
from core.messages import (AttitudeSample, DepthSample, DvlSample, GyroSample, SonarDetection,
                           slot_maker)
from core.sample_rows import (KIND_ATT, KIND_DEPTH, KIND_DVL, KIND_GYRO, KIND_SONAR, ROW_COLUMNS,
                              samples_of_rows)
from core.tuning import segment_update

#: the stage codes of :func:`quiet_tick_nb` (0: the tick done quiet)
(QUIET, BREAK_INTAKE, BREAK_PROPAGATE, BREAK_CALM, BREAK_LOOK, BREAK_LAW, BREAK_HEALTH,
 BREAK_FIX) = range(8)
#: each code's stage, as ``Engine.finish_tick`` goes on from it
STAGES = {BREAK_INTAKE: "intake (nothing done)", BREAK_PROPAGATE: "the estimate",
          BREAK_CALM: "the mode ladder", BREAK_LOOK: "the surge look's news",
          BREAK_LAW: "after the law (saturation, a non-finite thrust)",
          BREAK_HEALTH: "the health check due (the estimate made)",
          BREAK_FIX: "a sonar detection delivered (the law's thrust made, not yet sent)"}

# The kit's figures and state ``ke`` (float64): the calm's watches, the navigation devices'
# last sample times, the health check's, the surge look's, the setpoint and period, the
# thrust's judgement, the depth gate's figures; then what the completed ticks leave (the last
# tick's time, its samples by kind, errors, saturation flags and the thrust it sent) and the
# broken tick's look code, the ticks completed, the calls that took an intake (each kind's
# K_TAKEN_* the number of the last call that took a sample of it: end_stretch makes the
# objects of those taken since it last did)
(K_UNTIL, K_NEAR_MIN, K_NEAR_MAX, K_CREDIBLE, K_LOST_TIMEOUT, K_NAV_ON, K_NAV_FROM, K_NAV_LIMIT,
 K_NAV_DVL, K_NAV_GYRO, K_NAV_DEPTH, K_HEALTH_T, K_HEALTH_S, K_DVL_FRESH, K_LEVER_X, K_XD, K_ZD,
 K_PSID, K_YDOTD, K_DT, K_THRUST_ON, K_GATE, K_RATE, K_LAST_T, K_N_DVL, K_N_GYRO, K_N_ATT,
 K_N_DEPTH, K_E_X, K_E_PSI, K_E_Z, K_E_YDOT, K_FLAGS, K_LOOK_CODE, K_TICKS, K_CALLS, K_T,
 K_TAKEN_DVL, K_TAKEN_GYRO, K_TAKEN_ATT, K_TAKEN_DEPTH, K_TAU0, K_TAU1, K_TAU2, K_TAU3,
 K_RESUME, K_LAW_TAU) = range(47)
#: (K_RESUME: 1.0, the next call goes on with its tick from the ladder's calm, its intake and
#: estimate done, its health check run in Python; K_LAW_TAU: 4 floats, a broken tick's law's
#: thrust)
#: K_HOLD: 1.0, the law holds off the last known wall on dead reckoning (LostWall's
#: ``_hold_off``: x_d the hold-off distance, the journal's tick taken after the law);
#: K_STANDOFF its standoff, m; K_HOLD_XD the tick's hold-off distance, m
K_HOLD, K_STANDOFF, K_HOLD_XD = K_LAW_TAU + 4, K_LAW_TAU + 5, K_LAW_TAU + 6
#: K_NO_LOOK: 1.0, the calm has no tick look (the lost-wall FAILSAFE's hold: the law alone)
K_NO_LOOK = K_HOLD_XD + 1
#: K_FIX_DUE: detections delivered in the next tick that its rows do not mark (a driver's
#: :func:`fix_due_nb`; taken by the tick's intake); K_N_SONAR: the last intake's sonar
#: detections (its KIND_SONAR rows and K_FIX_DUE), the tick's ``_tick_samples``' fifth
K_FIX_DUE, K_N_SONAR = K_NO_LOOK + 1, K_NO_LOOK + 2
#: K_REACH: the sonar's usable reach, m, the hold-off distance's bound (``Engine.reach_m``;
#: made with the kit, for a law that holds off only: else inf)
K_REACH = K_N_SONAR + 1
K_SIZE = K_REACH + 1
#: K_RESUME's values: go on after the health check; after the fix (the tick's end)
_RESUME_HEALTH, _RESUME_FIX = 1.0, 2.0
#: the loop-period ring's length (``_Stats.period``'s: its last ``n`` ticks)
PERIOD_RING = 500

#: (a stale numba cache of this module's kernels or of a driver's loop calling them, one of
#: their callees' files changed since: cleared once a process at import, core.jitcache)


@njit(cache=True)
def _prescan(rows: np.ndarray, m: int, st: np.ndarray, gate: float, rate: float,
             z_d: float) -> bool:
    """Whether the rows ``rows[:m]`` take the quiet intake: every row of the four kinds,
    every depth the gate takes (:func:`core.fusion.depth_gate`), every valid DVL sample
    the physics gate takes (:func:`core.fusion.intake_dvl`: a refusal is reported in
    Python) and whose floor leaves the law's depth ``z_d`` (m) free
    (:func:`core.fusion.note_floor`, :func:`core.control.depth_limit`: a floor that holds
    the law off is Python's, ``Engine._hold_depth``), and every gyro sample its gate takes
    (:func:`core.fusion.gyro_plausible`: likewise, and only a sample taken refreshes the
    gyro's age), judged on a copy of ``st``: nothing written."""
    scratch = st
    copied = False
    for j in range(m):
        kind = rows[j, 0]
        if kind == KIND_GYRO:
            if gyro_plausible(st, rows[j, 2]) != GYRO_PLAUSIBLE:
                return False
            continue
        if kind == KIND_DEPTH or (kind == KIND_DVL and rows[j, 6] != 0.0):
            if not copied:
                scratch = st.copy()
                copied = True
            if kind == KIND_DVL:
                if not intake_dvl(scratch, rows[j, 1], rows[j, 2], rows[j, 3], rows[j, 4], True):
                    return False
                note_floor(scratch, rows[j, 1], rows[j, 5])
                if not z_d <= depth_limit(water_depth(scratch)):
                    return False
                continue
            v = depth_gate(scratch, rows[j, 1], rows[j, 2], gate, rate)
            if v != DEPTH_IN_GATE and v != DEPTH_FIRST:
                return False
        elif (kind != KIND_DVL and kind != KIND_GYRO and kind != KIND_ATT
              and kind != KIND_SONAR):
            return False
    return True


@njit(cache=True)
def fix_due_nb(ek, n: int = 1) -> None:
    """Mark ``n`` sonar detections delivered in the next :func:`quiet_tick_nb` call's tick
    (a driver whose rows do not carry a :data:`KIND_SONAR` row for it): the tick then stops
    at :data:`BREAK_FIX` after its law, as a marked row makes it."""
    ke = ek[8]
    ke[K_FIX_DUE] += n


@njit(cache=True)
def health_quiet_nb(ek, t: float) -> None:
    """The tick at ``t`` broken at :data:`BREAK_HEALTH` whose check found no link problem
    (a stretch driver's compiled check, ``sim.link.health_ok_nb``): the kit set as
    ``Engine._health_break`` sets it, the check's time taken (``ModeLadder._update_mode``'s
    ``_health_t``; ``Engine.end_stretch`` puts it back) and the next :func:`quiet_tick_nb`
    call on the same rows going on from the calm."""
    ke = ek[8]
    ke[K_HEALTH_T] = t
    ke[K_RESUME] = _RESUME_HEALTH


@njit(cache=True)
def quiet_tick_nb(ek, rows: np.ndarray, m: int, t: float, tau_out: np.ndarray,
                  rec_out: np.ndarray) -> int:
    """The engine's quiet tick at ``t`` (s) from the sample rows ``rows[:m]`` (the module
    docstring's layout), compiled: exact to ``Engine.tick`` on it, or stopped at a stage.

    Parameters
    ----------
    ek : tuple
        The engine's kit (``Engine.stretch_kit``): the estimator's state and ring, the surge
        monitor's ring, state and constants, the follower's work array and law constants,
        the journal's open segment, the kit's figures ``ke`` (``K_*``), the last taken row
        of each kind (4, 8) and the loop-period ring.
    rows : ndarray, shape (>= m, 8)
    m : int
    t : float
        The tick's time (the link's clock), s.
    tau_out : ndarray, shape (4,)
        Written: the thrust the tick sends (X, Y, Z N, N N m) when it returns :data:`QUIET`
        (or :data:`BREAK_LAW`: the law's saturated thrust, for Python to judge).
    rec_out : ndarray, shape (9,)
        Written when QUIET: the estimate's x, psi, z, ydot, the along-wall speed in force
        (m, rad, m, m/s, m/s) and the thrust sent (4).

    Returns
    -------
    int
        :data:`QUIET`, or the stage code the Python continues from (``Engine.finish_tick``).
    """
    st, ring, mbuf, mst, mk, work, law, seg, ke, last, per = ek
    resume = ke[K_RESUME]
    if resume != 0.0:   # (the tick goes on after its health check or its fix, in Python)
        ke[K_RESUME] = 0.0
        if resume == _RESUME_FIX:   # (Engine.stretch_fix: the fix taken, quiet)
            for i in range(4):
                tau_out[i] = ke[K_LAW_TAU + i]
            return _quiet_end(st, seg, ke, per, t, tau_out, rec_out)
        return _quiet_after_health(st, mbuf, mst, mk, work, law, seg, ke, per, t, tau_out,
                                   rec_out)
    gate, rate = ke[K_GATE], ke[K_RATE]
    ke[K_T] = t
    # 1. the intake (core.engine.Engine.tick's loop over the samples; the estimator's rules)
    if not _prescan(rows, m, st, gate, rate, ke[K_ZD]):
        return BREAK_INTAKE
    n_dvl = n_gyro = n_att = n_depth = 0
    n_sonar = ke[K_FIX_DUE]
    ke[K_FIX_DUE] = 0.0
    call = ke[K_CALLS] + 1.0
    ke[K_CALLS] = call
    for j in range(m):
        kind = rows[j, 0]
        ts = rows[j, 1]
        if kind == KIND_GYRO:
            if intake_gyro(st, ts, rows[j, 2], True):
                last[1, :] = rows[j, :]
                ke[K_TAKEN_GYRO] = call
            n_gyro += 1
            ke[K_NAV_GYRO] = ts   # (a gyro row is valid)
        elif kind == KIND_ATT:
            if intake_attitude(st, ts, rows[j, 2], rows[j, 3]):
                last[2, :] = rows[j, :]
                ke[K_TAKEN_ATT] = call
            n_att += 1
        elif kind == KIND_DVL:
            valid = rows[j, 6] != 0.0
            if intake_dvl(st, ts, rows[j, 2], rows[j, 3], rows[j, 4], valid):
                note_floor(st, ts, rows[j, 5])   # (the prescan's: z_d left free)
                last[0, :] = rows[j, :]
                ke[K_TAKEN_DVL] = call
            n_dvl += 1
            if valid:
                ke[K_NAV_DVL] = ts
        elif kind == KIND_SONAR:   # (its detection taken after the law: BREAK_FIX)
            n_sonar += 1.0
        else:
            depth_gate(st, ts, rows[j, 2], gate, rate)   # (in the gate: the prescan's verdict)
            last[3, :] = rows[j, :]
            ke[K_TAKEN_DEPTH] = call
            n_depth += 1
            ke[K_NAV_DEPTH] = ts
    ke[K_N_DVL], ke[K_N_GYRO], ke[K_N_ATT], ke[K_N_DEPTH] = n_dvl, n_gyro, n_att, n_depth
    ke[K_N_SONAR] = n_sonar
    # 2. the estimate (WallEstimator.propagate)
    if propagate_state(t, st, ring) != 0:
        return BREAK_PROPAGATE
    # 3. the ladder (ModeLadder._update_mode): the health check (in Python) when it is due
    if t - ke[K_HEALTH_T] >= ke[K_HEALTH_S]:
        return BREAK_HEALTH
    return _quiet_after_health(st, mbuf, mst, mk, work, law, seg, ke, per, t, tau_out, rec_out)


@njit(cache=True)
def _quiet_after_health(st, mbuf, mst, mk, work, law, seg, ke, per, t, tau_out, rec_out) -> int:
    """:func:`quiet_tick_nb` after its intake, estimate and health check: the calm's
    checks, the look and the law, the tick's end."""
    # the calm (ModeLadder._ladder): the deadline, the watches on their quiet side
    if not calm_watches_hold(t, ke[K_UNTIL], ke[K_CREDIBLE], st[_CODE] == 0.0, st[_AGE],
                             ke[K_LOST_TIMEOUT], ke[K_NEAR_MIN], ke[K_NEAR_MAX], st[_X],
                             st[_VAR_X], ke[K_NAV_ON] != 0.0,
                             min(ke[K_NAV_DVL], ke[K_NAV_GYRO], ke[K_NAV_DEPTH]),
                             ke[K_NAV_FROM], ke[K_NAV_LIMIT]):
        return BREAK_CALM
    # 4. the surge look (Evasion._surge_look: a fresh DVL velocity, finite inputs) and eqs.
    # 7-8 with the journal's tick (ControlLaws._follow -> core.control.looked_control_tick)
    looked = ke[K_NO_LOOK] == 0.0
    if looked and not t - ke[K_NAV_DVL] <= ke[K_DVL_FRESH]:
        return BREAK_CALM
    x, psi, z = st[_X], st[_PSI], st[_Z]
    u, v, w, r, phi, theta = st[_U], st[_V], st[_W], st[_R], st[_PHI], st[_THETA]
    if looked and not math.isfinite(u + v + w + r + phi + theta):
        return BREAK_CALM
    hold = ke[K_HOLD] != 0.0
    x_d, seg_t = ke[K_XD], t
    if hold:   # (LostWall._hold_off: on dead reckoning with x, psi, z, else station keeping)
        if not (st[_DR] != 0.0 and math.isfinite(x) and math.isfinite(psi)
                and math.isfinite(z)):
            return BREAK_CALM
        x_d = hold_off_distance(ke[K_XD], ke[K_STANDOFF], st[_VAR_X], ke[K_REACH])
        ke[K_HOLD_XD] = x_d
        seg_t = math.nan   # (a law with its own x_d: the journal takes the tick after it)
    thrust_on = ke[K_THRUST_ON] != 0.0
    if looked:
        code, flags, e_x, e_psi, e_z, e_ydot, _, _ = looked_control_tick(
            mbuf, mst, mk, t, ke[K_TAU0], u, v, w, r, phi, theta, psi, ke[K_LEVER_X],
            x, psi, z, phi, theta, u, v, w, r, x_d, ke[K_ZD], ke[K_PSID], ke[K_YDOTD], work,
            law, ke[K_DT], tau_out, seg, seg_t, thrust_on)
    else:
        code = 0
        flags, e_x, e_psi, e_z, e_ydot, _, _ = control_tick(
            x, psi, z, phi, theta, u, v, w, r, x_d, ke[K_ZD], ke[K_PSID], ke[K_YDOTD], work,
            law, ke[K_DT], tau_out, seg, seg_t, thrust_on)
    if code != 0:
        ke[K_LOOK_CODE] = code
        return BREAK_LOOK
    if hold:
        e_x = x - ke[K_XD]   # (the errors against the operator's x_d: ControlLaws._follow_took)
    ke[K_E_X], ke[K_E_PSI], ke[K_E_Z], ke[K_E_YDOT], ke[K_FLAGS] = e_x, e_psi, e_z, e_ydot, flags
    if flags != 0 or not thrust_sent(tau_out, thrust_on):
        for i in range(4):
            ke[K_LAW_TAU + i] = tau_out[i]
        return BREAK_LAW
    if ke[K_N_SONAR] != 0.0:   # 5. a detection delivered: its fix in Python (Engine.stretch_fix)
        for i in range(4):
            ke[K_LAW_TAU + i] = tau_out[i]
        return BREAK_FIX
    return _quiet_end(st, seg, ke, per, t, tau_out, rec_out)


@njit(cache=True)
def _quiet_end(st, seg, ke, per, t, tau_out, rec_out) -> int:
    """:func:`quiet_tick_nb` after its law (and after a fix :meth:`Stretch.stretch_fix` took
    quiet): the hold-off's journal tick, the tick's end (``tau_out`` its thrust)."""
    if ke[K_HOLD] != 0.0:   # the journal's tick (TuningJournal.on_tick: the errors, the thrust sent)
        segment_update(seg, t, ke[K_E_X], math.degrees(ke[K_E_PSI]), ke[K_E_Z], ke[K_E_YDOT],
                       tau_out, False)
    # 6. the tick's end: what it sent, its loop period, the journal's time (Engine.tick)
    k = int(ke[K_TICKS])
    per[k % PERIOD_RING] = t - ke[K_LAST_T]
    ke[K_LAST_T] = t
    ke[K_TAU0], ke[K_TAU1], ke[K_TAU2], ke[K_TAU3] = tau_out[0], tau_out[1], tau_out[2], tau_out[3]
    ke[K_TICKS] = k + 1
    rec_out[0], rec_out[1], rec_out[2], rec_out[3] = st[_X], st[_PSI], st[_Z], st[_YDOT]
    rec_out[4] = ke[K_YDOTD]
    rec_out[5], rec_out[6], rec_out[7], rec_out[8] = tau_out[0], tau_out[1], tau_out[2], tau_out[3]
    return QUIET


_dvl_sample = slot_maker(DvlSample)
_gyro_sample = slot_maker(GyroSample)
_attitude_sample = slot_maker(AttitudeSample)
_depth_sample = slot_maker(DepthSample)


#: the environment variable that turns stretches off ("0") for every driver of the process
STRETCH_ENV = "SONARSERVO_STRETCH"


def stretch_enabled(stretch: bool | None = None) -> bool:
    """The stretch's one switch, for every driver (the lockstep run's, the replay's, the
    engine's own): ``stretch`` if given, else off when the environment's :data:`STRETCH_ENV`
    is ``0`` (blanks around it ignored; every driver then ticks the Python way: the
    equivalence tests run both).

    Parameters
    ----------
    stretch : bool or None
        The caller's keyword; None for the environment's answer.

    Returns
    -------
    bool
    """
    if stretch is not None:
        return bool(stretch)
    return os.environ.get(STRETCH_ENV, "1").strip() != "0"


def _frames_of(det) -> tuple:
    """A tick's delivered detections as a tuple: ``det`` None (none), one, or a sequence."""
    if det is None:
        return ()
    return tuple(det) if isinstance(det, (tuple, list)) else (det,)


def _delivered(ke: np.ndarray, det) -> tuple:
    """:func:`_frames_of` ``det``, as many as the kit's intake counted (``K_N_SONAR``: its
    :data:`KIND_SONAR` rows and :func:`fix_due_nb`'s marks); ValueError when not (a driver
    that lost or invented one)."""
    frames = _frames_of(det)
    if len(frames) != ke[K_N_SONAR]:
        raise ValueError(f"the tick delivered {int(ke[K_N_SONAR])} sonar detection(s), "
                         f"{len(frames)} given")
    return frames


#: the resumed quiet tick's thrust and record in :meth:`Stretch.finish_tick` (read from the
#: kit by end_stretch, not from these)
_TAU_SCRATCH, _REC_SCRATCH = np.empty(4), np.empty(9)

_perf_counter = time.perf_counter
#: the saturation flags of a tick that clipped no axis (core.control.SATURATION_FLAGS[0])
_UNSATURATED = SATURATION_FLAGS[0]


class Stretch:
    """The engine's side of a stretch (a part of :class:`core.engine.Engine`): its kit, its
    bound, its end and the Python continuation of a tick it breaks (the module docstring)."""

    #: the stretch's switch for this engine (None: :func:`stretch_enabled`, the environment's)
    stretch_on: bool | None = None
    #: the kit of the stretch under way (None: none), its start's wall clock
    _kit: tuple | None = None
    _kit_c0 = 0.0
    _kit_calm = None
    #: the stretch's law (:meth:`_stretch_law`)
    _kit_law: tuple | None = None
    #: the kit's calls and ticks already made into objects (end_stretch)
    _kit_seen = 0.0
    _kit_synced = 0
    #: the kit's own arrays (its figures, the last rows, the periods), made once an engine
    _kit_arrays: tuple | None = None

    def _kit_inputs_hold(self, calm) -> bool:
        """What a kit needs of the engine's event inputs, checked whenever a kit is handed
        out (made or reused): no recorder (but a tapped one), the calm's key (``CALM_KEY``: the mode, its
        reason, the operator's arm and the link's, ...) as the calm was built on, the same
        link with no report hook, the tick's thrust on (``_thrust_is_on``: armed, a mode
        that flies). The per-tick ladder checks the key every tick; a kit's ticks cannot
        (the link's arm is read in Python), so every kit handed out is checked here."""
        if self.recorder is not None and not self.recorder_taps_stretch():
            return False
        try:
            if CALM_KEY(self) != calm.key:
                return False
        except (TypeError, ValueError):
            return False
        return (self.link is self._report_link and self._report_to is None
                and self._thrust_is_on())

    def recorder_taps_stretch(self) -> bool:
        """Whether the engine's recorder records a stretch's ticks from the kits' arrays (a
        stretch driver tapping it: ``core.recording.stretch_tap``, the recorder's
        ``stretch_tap_open``); any other recorder needs every tick's objects: no kit."""
        return getattr(self.recorder, "stretch_tap_open", False) is True

    def stretch_kit(self) -> tuple | None:
        """The kit for :func:`quiet_tick_nb` from the engine as its last tick left it, or
        None when the next tick cannot be quiet (the module docstring's list: no calm, a
        recorder, a report hook, an open saturation, a step test ...). The kit holds the
        engine's own arrays (the estimator's, the surge monitor's, the follower's, the
        journal's segment) and its own figures; it is the stretch's until
        :meth:`end_stretch` (or :meth:`finish_tick`, or any Python tick: make a new one)."""
        on = self.stretch_on
        if on is None:   # (the environment's switch, read once an engine)
            on = self.stretch_on = stretch_enabled()
        calm = self._calm
        kit = self._kit
        if kit is not None:
            if on and calm is self._kit_calm and self._kit_inputs_hold(calm):
                # (no Python tick since it was made, nor a command: the same calm; the
                # event inputs as the calm's, the link's arm among them: a disarm between
                # quiet ticks drops the kit) and the same arrays (none replaced between
                # ticks: a restore, a test's hand)
                fu, mon, f = self.fusion, self.surge_monitor, self.follower
                seg = self.tuning._seg
                if (kit[1] is fu._ring and kit[0] is fu._st and kit[2] is mon._buf
                        and kit[3] is mon._st and kit[4] is mon._k and kit[5] is f._work
                        and kit[6] is f._k[4] and seg is not None and kit[7] is seg.stats):
                    return kit
            self.end_stretch()
            self._kit = None
        if (not on or calm is None or self._last_tick_t is None
                or (self.recorder is not None and not self.recorder_taps_stretch())
                or not (self.calm_ticks and self.steady_ticks)):
            return None
        looks = calm.looks
        if looks and (len(looks) != 1 or looks[0][0] != "watch_surge"):
            return None
        if not self._kit_inputs_hold(calm):
            return None
        law = self._stretch_law()
        if law is None:
            return None
        if (self.sonar_beams or not self.frame_id or self._sat_since is not None
                or self.saturated is not _UNSATURATED):
            return None
        fu, nav_t = self.fusion, self._nav_t
        if (fu._depth_refused_since is not None or len(nav_t) != 3 or "dvl" not in nav_t
                or "gyro" not in nav_t or "depth" not in nav_t):
            return None
        if calm.nav_n >= 0 and calm.nav_n != len(nav_t):
            return None
        f, tj = self.follower, self.tuning
        sp = f.setpoint
        ls = tj.law_segment
        if (ls[0] is not sp or ls[1] is not f.gains or tj._command is not None
                or tj.step.get("state") == "holding"):
            return None
        mon = self.surge_monitor
        arrays = self._kit_arrays
        if arrays is None:
            arrays = self._kit_arrays = (np.zeros(K_SIZE), np.zeros((4, ROW_COLUMNS)),
                                         np.zeros(PERIOD_RING))
        ke = arrays[0]
        kit = (fu._st, fu._ring, mon._buf, mon._st, mon._k, f._work, f._law_k()[4], ls[2], ke,
               arrays[1], arrays[2])
        # the kit's figures as a list, into its array at once (one conversion, not ~35)
        v = [0.0] * K_SIZE
        v[K_UNTIL], v[K_NEAR_MIN], v[K_NEAR_MAX] = calm.until, calm.near_min, calm.near_max
        v[K_CREDIBLE] = -1.0 if calm.credible is None else (1.0 if calm.credible else 0.0)
        v[K_LOST_TIMEOUT] = self.config.lost_wall_timeout_s
        v[K_NAV_ON] = 1.0 if calm.nav_n >= 0 else 0.0
        v[K_NAV_FROM], v[K_NAV_LIMIT] = calm.nav_from, calm.nav_limit
        v[K_NAV_DVL], v[K_NAV_GYRO], v[K_NAV_DEPTH] = nav_t["dvl"], nav_t["gyro"], nav_t["depth"]
        v[K_HEALTH_T], v[K_HEALTH_S], v[K_DVL_FRESH] = self._health_t, HEALTH_CHECK_S, DVL_FRESH_S
        v[K_LEVER_X] = float(f.lever_arm[0])
        v[K_XD], v[K_PSID], v[K_YDOTD] = sp.x_d, sp.psi_d, law[0]
        v[K_ZD] = sp.z_d if law[4] is None else law[4]
        if not v[K_ZD] <= depth_limit_py(fu.water_depth):   # (held off the floor: Python's)
            return None
        v[K_HOLD], v[K_STANDOFF] = (1.0 if law[3] else 0.0), self.config.min_standoff_m
        v[K_REACH] = self.reach_m() if law[3] else math.inf
        v[K_NO_LOOK] = 0.0 if looks else 1.0
        v[K_DT], v[K_THRUST_ON] = self.config.period_s, 1.0
        v[K_GATE], v[K_RATE] = fu.depth_gate_m, fu.depth_rate_max_mps
        v[K_LAST_T] = self._last_tick_t
        v[K_TAU0:K_TAU3 + 1] = self.tau.tolist()
        ke[:] = v
        self._kit, self._kit_c0, self._kit_calm, self._kit_law = kit, _perf_counter(), calm, law
        self._kit_seen, self._kit_synced = 0.0, 0
        return kit

    def _stretch_law(self) -> tuple | None:
        """The law a quiet tick of this mode flies, eqs. 7-8 on the estimate with an
        along-wall speed constant through a calm: (ydot_d for the compiled law, m/s;
        ``ydot_d_in_force`` as the Python law sets it; the ``ydot_d`` ``_follow`` is called
        with, None for the setpoint's; whether it holds off the last known wall on dead
        reckoning, ``LostWall._hold_off``; its z_d, None for the setpoint's), or None (no
        quiet tick in this mode). SERVOING and CORNER (``_follow``: the setpoint's ydot_d),
        WALL END (``_law_wall_end``: :meth:`_wall_end_speed`, of the fix path's findings,
        the setpoint and the configuration: the calm's key), TOO NEAR without an evasion
        (``_law_too_near``: 0; on dead reckoning the hold-off), LOST WALL (``_law_hold_off``)
        and the lost-wall FAILSAFE's "hold" and "surface" (``_law_failsafe``: z_d 0)."""
        name = self.control_laws[self.mode_state.mode]
        cls = type(self)
        if name == "_follow" and cls._follow is ControlLaws._follow:
            yd = self.follower.setpoint.ydot_d
            return yd, yd, None, False, None
        if cls._follow is not ControlLaws._follow:
            return None
        if name == "_law_wall_end" and cls._law_wall_end is ControlLaws._law_wall_end:
            yd = self._wall_end_speed()
            return yd, float(yd), yd, False, None
        hold_ok = cls._hold_off is ControlLaws._hold_off
        if (name == "_law_too_near" and cls._law_too_near is ControlLaws._law_too_near
                and self.mode_state.evasion is None):
            if not self._on_dead_reckoning:
                return 0.0, 0.0, 0.0, False, None
            return (0.0, 0.0, 0.0, True, None) if hold_ok else None
        if name == "_law_hold_off" and cls._law_hold_off is ControlLaws._law_hold_off and hold_ok:
            return 0.0, 0.0, 0.0, True, None
        fs = self.mode_state.failsafe
        if (name == "_law_failsafe" and cls._law_failsafe is ControlLaws._law_failsafe
                and hold_ok and fs.keep_clear == "hold"):
            return 0.0, 0.0, 0.0, True, (0.0 if fs.action == "surface" else None)
        return None

    def end_stretch(self) -> None:
        """The Python objects of the stretch's ticks so far made from its kit, as the
        per-tick path leaves them after its last completed tick: the engine's clock, the
        loop statistics (its compute and wall-period entries the stretch's mean), the
        estimator's latest samples and ``_nav_t``, the tick's samples, the estimate, tau, the
        errors, the raw thrust, saturation and integral force, the along-wall speed in
        force, the journal's segment time. The kit stays the stretch's (a next call makes
        only what came since)."""
        kit = self._kit
        if kit is None:
            return
        ke = kit[8].tolist()
        self._health_t = ke[K_HEALTH_T]   # (a check found quiet compiled: health_quiet_nb)
        self._hold_depth()   # (the floor the stretch's DVL rows showed: none held z_d off)
        fu = self.fusion
        seen = self._kit_seen
        # the intake's objects (also of a broken tick's intake: its stage goes on from them)
        if ke[K_CALLS] > seen:
            self._kit_seen = ke[K_CALLS]
            last = kit[9].tolist()
            if ke[K_TAKEN_GYRO] > seen:
                r = last[1]
                fu._gyro_s = _gyro_sample(r[1], r[2], True)
            if ke[K_TAKEN_DVL] > seen:
                r = last[0]
                fu._dvl_s = _dvl_sample(r[1], r[2], r[3], r[4], True, r[5])
            if ke[K_TAKEN_ATT] > seen:
                r = last[2]
                fu._att_s = _attitude_sample(r[1], r[2], r[3], r[4])
            if ke[K_TAKEN_DEPTH] > seen:
                r = last[3]
                fu._depth_s = _depth_sample(r[1], r[2])
            nav_t = self._nav_t
            nav_t["dvl"], nav_t["gyro"], nav_t["depth"] = (ke[K_NAV_DVL], ke[K_NAV_GYRO],
                                                           ke[K_NAV_DEPTH])
        ticks = int(ke[K_TICKS])
        n = ticks - self._kit_synced
        if n <= 0:
            return
        self._kit_synced = ticks
        now = _perf_counter()
        stats = self.stats
        c_tick = (now - self._kit_c0) / n
        self._kit_c0 = now
        # the loop periods of the n ticks, in order, from the kit's ring
        k = min(n, PERIOD_RING, stats.period.maxlen or PERIOD_RING)
        a, b = (ticks - k) % PERIOD_RING, ticks % PERIOD_RING
        per = kit[10]
        stats.period.extend(per[a:b].tolist() if a < b else per[a:].tolist() + per[:b].tolist())
        stats.compute.extend([c_tick] * min(n, stats.compute.maxlen or n))
        if c_tick > stats.period_s:
            stats.overruns += n
        sent = self._wall_clock()
        if self.sent_monotonic is not None:
            stats.wall_period.extend([(sent - self.sent_monotonic) / n]
                                     * min(n, stats.wall_period.maxlen or n))
        self.sent_monotonic = sent
        t = ke[K_LAST_T]
        self.t = self._last_tick_t = t
        self._tick_samples = (int(ke[K_N_DVL]), int(ke[K_N_GYRO]), int(ke[K_N_ATT]),
                              int(ke[K_N_DEPTH]), int(ke[K_N_SONAR]))
        if fu._st[_T] == t:   # (the last propagate was the last completed tick's)
            self.estimate = fu._estimate()
        self.tau = kit[8][K_TAU0:K_TAU3 + 1].copy()
        f = self.follower
        self.errors = {"e_x": ke[K_E_X], "e_psi_deg": math.degrees(ke[K_E_PSI]),
                       "e_z": ke[K_E_Z], "e_ydot": ke[K_E_YDOT]}
        self.tau_raw, self.saturated, self.tau_i = f._tau_raw, _UNSATURATED, f._f_I
        self.ydot_d_in_force = self._kit_law[1]
        self.tuning._seg.t_last = t

    def finish_tick(self, code: int, rows: np.ndarray, m: int, det=None) -> np.ndarray:
        """The tick :func:`quiet_tick_nb` broke with ``code`` (its stage, :data:`STAGES`)
        finished in Python from that stage, as ``Engine.tick`` does it (its samples made
        from ``rows[:m]`` where the intake is still to do; ``det``: the sonar detection the
        tick delivered, or a sequence of them, None for none: processed after the law as the
        per-tick path processes a polled one), its thrust sent through the link; the
        stretch ended first (:meth:`end_stretch`) and the kit dropped. Returns tau (4,).

        The samples are made from the rows as they are, without the link's fault filter
        (``SimLink.advance`` passes its samples through ``faults.filter``): exact only because
        a stretch runs only while the faults are quiet (``SimLink.stretch_kit`` gives no kit
        otherwise: ``sim.faults.FaultInjector.quiet_until``), when the filter passes them
        unchanged."""
        kit = self._live_kit("finish_tick")
        ke = kit[8]
        frames = _frames_of(det) if code == BREAK_INTAKE else _delivered(ke, det)
        t = float(ke[K_T])
        c0 = _perf_counter()
        link_problem = None
        if code != BREAK_HEALTH:
            self.end_stretch()
        else:   # ModeLadder._update_mode's health check, in Python (it reads no intake object)
            link_problem = self._health_break(t, ke)
            if link_problem is None:   # the tick goes on compiled from the calm
                code = quiet_tick_nb(kit, rows, m, t, _TAU_SCRATCH, _REC_SCRATCH)
                if code == QUIET:   # (the kit stays the stretch's)
                    self.end_stretch()
                    try:
                        self.link.send_tau(self.tau)
                    except Exception as exc:
                        self._link_error(f"send_tau failed: {exc}")
                    return self.tau
            self.end_stretch()   # (the tick's look or law may have run: go on from there)
        return self._finish_from(code, rows, m, t, c0, link_problem, frames)

    def _health_break(self, t: float, ke: np.ndarray) -> str | None:
        """The health check of the tick at ``t`` that :func:`quiet_tick_nb` broke with
        :data:`BREAK_HEALTH` (``ModeLadder._update_mode``'s, in Python: it reads no intake
        object; its alerts stamped with the tick's time): its finding, None when the link
        has no problem, and then the kit set to go on compiled from the calm (the next
        :func:`quiet_tick_nb` call on the same rows)."""
        self.t = t
        self._health_t = t
        link_problem = self._link_problem(t)
        ke[K_HEALTH_T] = t
        if link_problem is None:
            ke[K_RESUME] = _RESUME_HEALTH
        return link_problem

    def health_in_kit(self) -> bool:
        """Whether a stretch's 4 Hz health check may be judged in the compiled loop from the
        link's arrays (``sim.link.health_ok_nb``, the link's ``health_ok`` compiled): the
        check's finding is then None exactly when the link says True
        (``Watchdog._quick_health``), and nothing else of the check changes the engine but
        the kit's health time, which :meth:`end_stretch` takes (:func:`health_quiet_nb`)."""
        return self._quick_health() is not None

    def _live_kit(self, who: str) -> tuple:
        """The kit under way, for the driver's call ``who``; a RuntimeError naming it when no
        stretch is under way."""
        kit = self._kit
        if kit is None:
            raise RuntimeError(f"{who}: no stretch under way (stretch_kit made none)")
        return kit

    def stretch_health(self, rows: np.ndarray, m: int, det=None) -> bool:
        """A driver's cheaper :meth:`finish_tick` of a tick :func:`quiet_tick_nb` broke with
        :data:`BREAK_HEALTH` (the link's health up to date with the stretch's rows, as for
        finish_tick): the health check run (:meth:`_health_break`) and, when it finds no
        link problem, True with nothing else done, no object made: the caller calls
        :func:`quiet_tick_nb` again on the same rows and time (the tick goes on compiled from
        the calm, its code and thrust as any quiet tick's: 0 and the command to send,
        :data:`BREAK_FIX` for :meth:`stretch_fix` when the tick delivered a detection, or a
        later stage for :meth:`finish_tick`) and its stretch goes on. With a link problem the
        tick is finished in Python (the ladder walks on it, the thrust sent through the
        link, its detection ``det`` processed as finish_tick's, the kit dropped, as
        :meth:`finish_tick` does it) and False. A stale device's alert is raised either way
        (once)."""
        kit = self._live_kit("stretch_health")
        ke = kit[8]
        t = float(ke[K_T])
        c0 = _perf_counter()
        link_problem = self._health_break(t, ke)
        if link_problem is None:
            return True
        self.end_stretch()
        self._finish_from(BREAK_HEALTH, rows, m, t, c0, link_problem, _delivered(ke, det))
        return False

    def stretch_fix(self, det, rows: np.ndarray, m: int, counts=None) -> bool:
        """A driver's :meth:`finish_tick` of a tick :func:`quiet_tick_nb` broke with
        :data:`BREAK_FIX` (a sonar detection delivered in it; its law's thrust made, in the
        kit, not yet sent): the detection ``det`` (the :class:`core.messages.SonarDetection`
        the per-tick path's poll hands over) processed in Python as ``Engine.tick`` processes
        it after its law (``Engine._process_frame``: the mount's correction, the prediction
        at its capture time, the detector's judge, the consistency monitor, the situation,
        fusion's restart at the fix on the kit's own arrays, the counts and ``last_fix``).

        True when the outcome is quiet: the fix applied (accepted and taken by the
        estimator), no alert, no mode change, the calm the kit's with its key unchanged
        (the fix path's findings: nothing ahead found anew), the kit's arrays the engine's
        (no ring grown) and its inputs holding (``_kit_inputs_hold``); no other object made,
        the kit kept: the caller calls :func:`quiet_tick_nb` again on the same tick (rows
        and time: it returns :data:`QUIET` with the tick's thrust and record, the tick's end
        done compiled) and its stretch goes on. Else False, the tick finished in Python as
        :meth:`finish_tick` finishes it (the stretch's objects made, the thrust sent through
        the link, the rest of the tick after its frame: the journal, the loop statistics),
        the kit dropped. A detection with further lines (a wall across the way or a corner
        the situation would read, which a turn may act on), a frame or more than one is not
        tried: finished in Python at once (False).

        Parameters
        ----------
        det : SonarDetection (or a sequence of the tick's detections)
        rows : ndarray, shape (>= m, 8)
            The tick's rows, as given to :func:`quiet_tick_nb`.
        m : int
        counts : callable or None
            Called (no argument) before the tick is finished in Python, never when the fix is
            quiet: a stretch driver's bringing the link's counts up to date with its kit
            (``SimLink.count_now``), which the Python finish's send needs and the fix's own
            work does not read (it reads no link figure but ``armed``). None: the driver
            brought them up to date before the call.

        Returns
        -------
        bool
        """
        kit = self._live_kit("stretch_fix")
        ke = kit[8]
        t = float(ke[K_T])
        c0 = _perf_counter()
        frames = _delivered(ke, det)
        if len(frames) != 1 or type(frames[0]) is not SonarDetection or frames[0].others:
            return self._fix_in_python(counts, rows, m, t, c0, frames)
        alerts, calm = self.alerts, self._kit_calm
        n_alerts, last_alert = len(alerts), (alerts[-1] if alerts else None)
        accepted, rejected = self.fixes_accepted, self.fixes_rejected
        self.t = t   # (the tick's time: an alert's stamp)
        self.estimate = self.fusion._estimate()   # (the tick's, as Engine.tick's frame reads it
        self._process_frame(frames[0])            # after its law: the sonar's outranking's)
        if (self.fixes_accepted == accepted + 1 and self.fixes_rejected == rejected
                and len(alerts) == n_alerts and (alerts[-1] if alerts else None) is last_alert
                and self._calm is calm and self.fusion._ring is kit[1]
                and self._kit_inputs_hold(calm)):
            ke[K_RESUME] = _RESUME_FIX
            return True
        return self._fix_in_python(counts, rows, m, t, c0, ())   # (the rest after its frame)

    def _fix_in_python(self, counts, rows: np.ndarray, m: int, t: float, c0: float,
                       frames: tuple) -> bool:
        """:meth:`stretch_fix`'s tick not quiet: the driver's ``counts`` (if any), the
        stretch's objects made and the tick finished in Python from after its law, its
        ``frames`` (the detections not yet processed) processed after it. Returns False."""
        if counts is not None:
            counts()
        self.end_stretch()
        self._finish_from(BREAK_FIX, rows, m, t, c0, None, frames)
        return False

    def _finish_from(self, code: int, rows: np.ndarray, m: int, t: float, c0: float,
                     link_problem: str | None, frames=()) -> np.ndarray:
        """:meth:`finish_tick` after the stretch's objects were made: the kit dropped, the
        tick done in Python from its stage ``code``, its sonar ``frames`` (the delivered
        detections not yet processed) processed after its law. Returns tau (4,)."""
        kit = self._kit
        ke = kit[8]
        fu = self.fusion
        self._kit = None
        self._tick_clock(t)
        if code == BREAK_INTAKE:
            return self._tick_from(t, samples_of_rows(rows, m, frames=frames), c0)
        self._tick_samples = (int(ke[K_N_DVL]), int(ke[K_N_GYRO]), int(ke[K_N_ATT]),
                              int(ke[K_N_DEPTH]), int(ke[K_N_SONAR]))
        if code == BREAK_HEALTH:   # a link problem: the ladder walks on it
            est = self.estimate = fu._estimate()
            self._look = None
            self._ladder(t, est, link_problem)
            return self._tick_after_ladder(t, est, frames, (), c0)
        est = fu.propagate(t) if code == BREAK_PROPAGATE else fu._estimate()
        self.estimate = est
        if code == BREAK_PROPAGATE:
            return self._tick_after_intake(t, est, frames, (), c0)
        if code == BREAK_CALM:   # (after the health check, if it was due: run above)
            self._look = None
            self._ladder(t, est, None)
            return self._tick_after_ladder(t, est, frames, (), c0)
        # within the law's look (the calm held: the ladder left the look to the law or ran
        # it as its one tick look, the same monitor's step before the same law; the thrust
        # on: the kit's)
        self._journal_t, self._thrust_on = t, True
        if code == BREAK_LOOK:
            look = self._surge_look(t, est)   # (the arguments the compiled step had)
            return self._tick_law(t, est, self._follow_news,
                                  (int(ke[K_LOOK_CODE]), look, est), frames, (), c0)
        if code != BREAK_LAW and code != BREAK_FIX:
            raise ValueError(f"finish_tick: unknown stage code {code!r}")
        # after the law (BREAK_LAW: saturated or not finite; BREAK_FIX: quiet, a detection
        # delivered): its outputs made, the rest of the tick as Engine.tick's
        f = self.follower
        e_x, e_psi, e_z, e_ydot = ke[K_E_X:K_E_YDOT + 1].tolist()
        out = (np.array(ke[K_LAW_TAU:K_LAW_TAU + 4]), f._tau_raw, SATURATION_FLAGS[int(ke[K_FLAGS])],
               None, None, e_x, e_psi, e_z, e_ydot, f._f_I)
        hold = self._kit_law[3]   # (the hold-off: its own x_d, the journal's tick after it)
        return self._tick_law(t, est, self._follow_took,
                              (out, est, float(ke[K_HOLD_XD]) if hold else None,
                               self._kit_law[2], None if hold else kit[7]), frames,
                              (), c0)

    def quiet_tick(self, rows: np.ndarray, m: int) -> bool:
        """One tick from the sample rows ``rows[:m]`` (the link's samples of this tick as
        rows: the module docstring's layout) for a driver without a compiled loop (replay,
        tests): compiled (:func:`quiet_tick_nb`) when it can be, else, or from where it
        breaks, in Python; its thrust sent through the link, the engine's objects made as
        ``Engine.tick`` leaves them. Returns True when the tick was quiet (compiled all
        through)."""
        link = self.link
        c0 = _perf_counter()
        try:
            t = float(link.now())
        except Exception:
            t = self.t
        kit = self.stretch_kit()   # (the stretch's own while no Python tick nor command came)
        if kit is None:
            self._tick_clock(t)
            self._tick_from(t, samples_of_rows(rows, m), c0)
            return False
        tau = np.empty(4)
        code = quiet_tick_nb(kit, rows, m, t, tau, np.empty(9))
        if code:
            self.finish_tick(code, rows, m)
            return self._kit is not None   # (kept: the tick went on compiled after its health check)
        self.end_stretch()
        try:
            link.send_tau(self.tau)
        except Exception as exc:
            self._link_error(f"send_tau failed: {exc}")
        return True
