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


def _is_link_key(key: str) -> bool:
    """A stale alert's key of a link device (``"link:<device>"``), not a navigation one's."""
    return key.startswith("link:")


class Watchdog:
    """The engine's watchdog (a part of :class:`core.engine.Engine`)."""

    def _nav_problem(self, t: float) -> str | None:
        armed_t, limit = self._armed_t, self.config.nav_stale_timeout_s
        nav_t, alerted = self._nav_t, self._stale_alerted
        for dev in NAV_DEVICES:
            last = nav_t.get(dev)
            ref = _age_from(last, armed_t)
            age = math.inf if ref is None else t - ref
            if age > limit:
                if dev not in alerted:
                    alerted.add(dev)
                    self._alert("warning", f"{dev} stale ({age:.2f} s)" if last is not None else f"no {dev} data")
                return f"navigation stale: {dev} " + (f"{age:.2f} s old" if last is not None else "never received")
            if dev in alerted:
                alerted.discard(dev)
        return None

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
        quick = getattr(link, "health_ok", None)
        if (quick is not None and not self._down_since
                and getattr(quick, "__self__", None) is link
                and not any(map(_is_link_key, self._stale_alerted))):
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
    down for ``link_down_timeout_s``: the problem, the FAILSAFE's reason."""
    return s.problem or None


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


@action
def latch_failsafe(e, s: Situation | None) -> None:
    """Latched, zero thrust (the failsafe action in force kept), any evasion over."""
    ms = e.mode_state
    ms.failsafe = _replace(ms.failsafe, latched=True, keep_clear=None)
    ms.evasion = None
