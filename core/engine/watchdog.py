"""The navigation and link watchdog (stale devices, links down, a link call raising), the
estimator's consistency and the saturation alert; the guard and action of the ladder's
watchdog stage (core.modes.TRANSITIONS).
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace

import numpy as np

from core.detect import WallFix
from core.modes import FAILSAFE
from core.engine.config import NAV_DEVICES
from core.engine.machine import (CALM_MARGIN_S, Calm, FailsafeState, Situation, action, guard,
                                 quiet)


def _age_from(last: float | None, armed_t: float | None) -> float | None:
    """When a navigation device's age counts from, s: its last sample, but from arming at the
    earliest (a link just armed has had no time to speak: the later of the two); None when
    neither."""
    return last if armed_t is None or (last is not None and not armed_t > last) else armed_t


#: how a navigation FAILSAFE keeps clear of the wall (``FailsafeState.keep_clear``): on the
#: sonar (eqs. 7-8 holding off the wall of the fixes, ``ControlLaws._keep_clear_on_sonar``), or
#: zero thrust while the sonar has no fresh fix either, keeping clear again on its next one
ON_SONAR, SONAR_LOST = "sonar", "sonar lost"
#: the keep-clear sub-states whose FAILSAFE flies (thrust sent): the lost-wall hold-off and
#: the sonar's
FLYING_KEEP_CLEAR = ("hold", ON_SONAR)


def _is_link_key(key: str) -> bool:
    """A stale alert's key of a link device (``"link:<device>"``), not a navigation one's."""
    return key.startswith("link:")


class Watchdog:
    """The engine's watchdog (a part of :class:`core.engine.Engine`)."""

    def _nav_problem(self, t: float, excused: tuple = ()) -> str | None:
        """The first navigation device older than ``nav_stale_timeout_s`` (counted from
        arming at the earliest), as the FAILSAFE's reason; the devices in ``excused`` not
        judged (the arm's: a DVL whose samples only the sonar's verdict refuses)."""
        armed_t, limit = self._armed_t, self.config.nav_stale_timeout_s
        nav_t, alerted = self._nav_t, self._stale_alerted
        for dev in NAV_DEVICES:
            if dev in excused:
                continue
            last = nav_t.get(dev)
            ref = _age_from(last, armed_t)
            age = math.inf if ref is None else t - ref
            if age > limit:
                if dev not in alerted:
                    alerted.add(dev)
                    self._alert("warning", f"{dev} stale ({age:.2f} s)" if last is not None else f"no {dev} data")
                return (f"navigation stale: {dev} "
                        + (f"{age:.2f} s old" if last is not None else "never received")
                        + self._stale_because(dev))
            if dev in alerted:
                alerted.discard(dev)
        return None

    def _stale_because(self, dev: str) -> str:
        """What made the stale navigation device ``dev`` stale when this core did (its words
        for the FAILSAFE's reason, "" otherwise): a DVL whose samples the sonar's verdict
        refuses (core.fusion: ``WallEstimator.dvl_verdict_words``), or a gyro likewise
        (``gyro_verdict_words``) or whose samples since the last taken were refused (beyond
        the gyros' rated range: ``last_gyro_refusal``)."""
        fu = self.fusion
        words = ""
        if dev == "dvl":
            words = fu.dvl_verdict_words()
        elif dev == "gyro":
            words = fu.gyro_verdict_words()
            if not words and fu.last_gyro_refusal_t >= self._nav_t.get("gyro", -math.inf):
                words = fu.last_gyro_refusal
        return f", its samples refused: {words}" if words else ""

    def _nav_stale(self, dev: str, t: float) -> bool:
        """The navigation device ``dev`` older than ``nav_stale_timeout_s`` (counted from
        arming at the earliest; never heard: stale), or its link down."""
        ref = _age_from(self._nav_t.get(dev), self._armed_t)
        return (ref is None or t - ref > self.config.nav_stale_timeout_s
                or dev in self._down_since)

    def _sonar_cannot_keep_clear(self, s: Situation, link: bool = False) -> str | None:
        """Why a navigation FAILSAFE cannot keep clear of the wall on the sonar (None: it
        can): no fix accepted within ``lost_wall_timeout_s`` (the estimate's fix age; a change
        of the detector's settings since that fix named, as LOST WALL's reason names it:
        ``Commands.detector_change_note``), or no wall (x, psi) to hold off; with ``link`` (the FAILSAFE's start) also the sonar's
        link disconnected (later its fixes' age says so)."""
        if link and "sonar" in self._down_since:
            return "the sonar's link down"
        age = s.fix_age
        if not age <= self.config.lost_wall_timeout_s:
            return ("no sonar fix since arming" if not math.isfinite(age)
                    else f"no accepted sonar fix for {age:.1f} s" + self.detector_change_note(age))
        est = s.est
        if not (math.isfinite(est.x) and math.isfinite(est.psi)):
            return "no wall estimate"
        return None

    def _keeping_clear_on_sonar_words(self, s: Situation) -> str:
        """The words of a reason for keeping clear of the wall on the sonar (it can)."""
        est = s.est
        return (f"keeping clear of the wall on the sonar (a fix {s.fix_age:.1f} s old puts it "
                f"{est.x:.2f} m away): holding off it at {self._hold_off_said(est)}, zero "
                f"thrust if the sonar goes too")

    def _link_problem(self, t: float) -> str | None:
        """The link's health check (the ladder's, at 4 Hz): an alert for each device newly
        stale (once, until it is fresh again), the reason ``"link down: <device>"`` once a
        device has been disconnected for ``link_down_timeout_s``, else None.

        A link that judges its health itself (``health_ok()``: True when every device is
        fresh and connected, the simulated link's, :meth:`sim.link.SimLink.health_ok`) is
        asked that first while no device of its is alerted stale nor down: True, and the
        check's finding is None with nothing to change, without the per-device objects of
        ``health()``; else (False or None) ``health()`` is read as always. A wrapper that
        hands on another link's ``health_ok`` (``__getattr__``) is read by ``health()``."""
        link = self.link
        quick = self._quick_health()
        if quick is not None:
            try:
                if quick():
                    return None
            except Exception as exc:  # (what health() would raise: counted once)
                return f"link health unavailable: {exc}"
        try:
            health = link.health()
        except Exception as exc:  # a broken link must not stop the loop
            return f"link health unavailable: {exc}"
        for name, h in health.items():
            key = f"link:{name}"
            if h.stale and key not in self._stale_alerted and math.isfinite(h.age_s):
                self._stale_alerted.add(key)
                self._alert("warning", f"{name} stale ({h.age_s:.2f} s since last sample)"
                            + (f": {h.detail}" if h.detail else ""))  # the device's own reason
            elif not h.stale:
                self._stale_alerted.discard(key)
            if not h.connected:
                since = self._down_since.setdefault(name, t)
                if t - since >= self.config.link_down_timeout_s:
                    return f"link down: {name}" + (f" ({h.detail})" if h.detail else "")
            else:
                self._down_since.pop(name, None)
        return None

    def _quick_health(self):
        """The link's own ``health_ok`` when the health check may take its True for a
        finding of None (:meth:`_link_problem`: no device of the link alerted stale nor down,
        the method the link's own, not a wrapper's), else None."""
        link = self.link
        quick = getattr(link, "health_ok", None)
        if (quick is not None and not self._down_since
                and getattr(quick, "__self__", None) is link
                and not any(map(_is_link_key, self._stale_alerted))):
            return quick
        return None

    def _link_error(self, text: str) -> None:
        """A link call raised: failsafe (zero thrust, try to disarm), keep the loop running
        (an event: the next tick walks the ladder)."""
        self._calm = None
        self.tau = np.zeros(4)
        ms = self.mode_state
        ms.operator_armed = False
        was_latched = ms.failsafe.latched
        # zero thrust, whatever it was
        ms.failsafe = FailsafeState(latched=True, action="zero", keep_clear=None)
        if not was_latched or ms.mode != FAILSAFE:
            self.set_mode(FAILSAFE, f"link error: {text}")
        try:
            self.link.disarm()
        except Exception:
            pass

    def _watch_consistency(self, fix: WallFix) -> None:
        """The consistency monitor takes every fix judged on its innovation; an alert when
        its mean NIS first exceeds the limit, and again after it recovered."""
        c = self.consistency
        c.add(fix.nis)
        alert = c.alert   # (read once: its mean is numpy's of the window)
        if alert and not self._consistency_alerted:
            self._consistency_alerted = True
            self._alert("warning", f"estimator inconsistent: mean NIS {c.mean:.1f} over "
                                   f"{len(c._nis)} fixes > {c.limit:g}")
        elif not alert:
            self._consistency_alerted = False

    def _saturation_alert(self, t: float) -> None:
        if True in self.saturated.tolist() and self.armed:
            if self._sat_since is None:
                self._sat_since = t
            if not self._sat_alerted and t - self._sat_since >= self.config.saturation_alert_s:
                self._sat_alerted = True
                axes = ",".join(n for n, s in zip("XYZN", self.saturated) if s)
                self._alert("warning", f"thrust saturated ({axes}) for {t - self._sat_since:.1f} s")
        else:
            self._sat_since = None
            self._sat_alerted = False


# -- 3. the watchdog stage (core.modes.TRANSITIONS) -----------------------------------------

@guard
def navigation_or_link_down(e, s: Situation) -> str | None:
    """Navigation stale (DVL, gyro or depth older than ``nav_stale_timeout_s``) or a link
    down for ``link_down_timeout_s``: the problem, and how the FAILSAFE keeps clear of the
    wall (:func:`keep_clear_after_navigation_loss`), its reason."""
    problem = s.problem
    if not problem:
        return None
    return f"{problem}: {keep_clear_after_navigation_loss(e, s)[1]}"


def keep_clear_after_navigation_loss(e, s: Situation) -> tuple[str, str]:
    """How a FAILSAFE whose navigation (or a link) is gone keeps clear of the wall, and the
    words saying so: :data:`ON_SONAR` while the sonar has a fresh fix (the gyro and the fixes
    are what a wall's distance and bearing need: with zero thrust a current sets the vehicle
    onto the wall it still sees; a surge evasion under way flown on, its words
    ``Evasion._evading_on_sonar_words``), else :data:`SONAR_LOST`, zero thrust until it has one.
    Found once a tick (``s.found``: the guard's words are its enter action's choice)."""
    found = s.found.get("keep_clear")
    if found is None:
        why = e._sonar_cannot_keep_clear(s, link=True)
        found = s.found["keep_clear"] = (
            (ON_SONAR, e._keeping_clear_on_sonar_words(s) if e.mode_state.evasion is None
             else e._evading_on_sonar_words(s)) if why is None else
            (SONAR_LOST, f"zero thrust ({why}: nothing to keep clear of the wall on; on the "
                         f"sonar again at its next fix)"))
    return found


@quiet("navigation_or_link_down")
def navigation_or_link_down_calm(e, s: Situation, calm: Calm) -> float | None:
    """No problem now, none of the navigation devices alerted stale (its recovery is said on
    the walk): while each is younger than ``nav_stale_timeout_s`` (watched every tick on
    their sample times; one not heard from yet: until arming + the timeout); the link's
    problem is judged by the health check, which a calm tick runs on its schedule as the
    walk does (a problem: the tick walks)."""
    if s.problem or s.link_problem:
        return None
    alerted = e._stale_alerted
    if any(dev in alerted for dev in NAV_DEVICES):
        return None
    nav_t, armed_t, limit = e._nav_t, e._armed_t, e.config.nav_stale_timeout_s
    if not nav_t or any(dev not in NAV_DEVICES for dev in nav_t):
        return None
    refs = [_age_from(nav_t.get(dev), armed_t) for dev in NAV_DEVICES]
    if None in refs:
        return None
    calm.watch_nav(nav_t, armed_t, limit)
    return math.inf if len(nav_t) == len(NAV_DEVICES) else min(refs) + limit - CALM_MARGIN_S


def keep_clear_after(e, s: Situation, keep: str, **changes) -> None:
    """The FAILSAFE's sub-state keeping clear of the wall as ``keep`` says (:data:`ON_SONAR`,
    :data:`SONAR_LOST`), with ``changes``. Waiting for the sonar without dead reckoning (the
    DVL or the gyro gone too), the wall's estimate is forgotten, as arming forgets it: its x
    and psi are the last fix's while the vehicle drifts on unseen, and fixes judged on them
    would be rejected by the innovation gate as long as they disagree (a 0.1 m/s current
    for 8 s of blackout: every fix of the sonar's return); the sonar's next fix starts it
    again (:func:`sonar_back`)."""
    ms = e.mode_state
    ms.failsafe = _replace(ms.failsafe, keep_clear=keep, **changes)
    if keep == SONAR_LOST and not s.est.dead_reckoning and math.isfinite(e.fusion.fix_age(s.t)):
        e.detector.reset()
        e.fusion.reset(s.t)


@action
def latch_failsafe(e, s: Situation) -> None:
    """Latched (the failsafe action in force kept), keeping clear of the wall on the sonar
    or zero thrust until the sonar has a fix (:func:`keep_clear_after_navigation_loss`). A
    surge evasion under way goes on while the sonar keeps clear (``ControlLaws._law_failsafe``
    flies it: ``Evasion._evade_in_failsafe``; eqs. 7-8 cannot back off a stuck surge: X stuck
    at 61 s, 0.1 m/s from 62 s, the gyro invalid from 70 s, the evasion dropped here, 129
    contacts); zero thrust (the sonar has no fresh fix) ends it, as the sonar's loss later
    does (:func:`failsafe_wait_for_sonar`)."""
    keep = keep_clear_after_navigation_loss(e, s)[0]
    keep_clear_after(e, s, keep, latched=True)
    if keep != ON_SONAR:
        e.mode_state.evasion = None


# -- 2. latched: the navigation FAILSAFE on the sonar ----------------------------------------

@guard
def sonar_gone_too(e, s: Situation) -> str | None:
    """Keeping clear of the wall on the sonar, and the sonar can no longer (no fix accepted
    for ``lost_wall_timeout_s``; a surge evasion stuck ahead flown on, that and the blind spell
    of its turns back, ``Evasion._evasion_turning_blind``): zero thrust."""
    if e.mode_state.failsafe.keep_clear != ON_SONAR:
        return None
    why = e._sonar_cannot_keep_clear(s)
    if why is None or e._evasion_turning_blind(s):
        return None
    problem = s.problem
    over = "; the surge evasion over" if e.mode_state.evasion is not None else ""
    return (f"{why}" + (f" and {problem}" if problem else "") + ": zero thrust (nothing left "
            f"to keep clear of the wall on{over}; on the sonar again at its next fix)")


@quiet("sonar_gone_too")
def sonar_gone_too_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not on the sonar (the key: the failsafe's sub-state): none; on it, until the last fix
    is ``lost_wall_timeout_s`` old (a fix since only puts that later: the walk then judges
    it again)."""
    if e.mode_state.failsafe.keep_clear != ON_SONAR:
        return math.inf
    if e._sonar_cannot_keep_clear(s) is not None:
        return None
    return s.t - s.fix_age + e.config.lost_wall_timeout_s - CALM_MARGIN_S


@action
def failsafe_wait_for_sonar(e, s: Situation) -> None:
    """Zero thrust until the sonar has a fix; a surge evasion flown on the sonar
    (:func:`latch_failsafe`) ends: the sonar's loss is what ends it."""
    keep_clear_after(e, s, SONAR_LOST, action="zero")
    e.mode_state.evasion = None


@guard
def sonar_back(e, s: Situation) -> str | None:
    """Zero thrust waiting for the sonar (a navigation FAILSAFE), and a fresh fix: keeping
    clear of the wall on it."""
    if e.mode_state.failsafe.keep_clear != SONAR_LOST or e._sonar_cannot_keep_clear(s):
        return None
    return "sonar fix again: " + e._keeping_clear_on_sonar_words(s)


@quiet("sonar_back")
def sonar_back_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not waiting for the sonar (the key: the failsafe's sub-state): none; waiting, no calm
    (a calm watches no fix's arrival: the zero thrust's ticks walk)."""
    return math.inf if e.mode_state.failsafe.keep_clear != SONAR_LOST else None


@action
def failsafe_keep_clear_on_sonar(e, s: Situation) -> None:
    keep_clear_after(e, s, ON_SONAR, action="zero")
