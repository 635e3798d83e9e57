"""Perception of the wall's situation from each accepted fix: its visible end ahead, a wall
across the way, an inner corner to turn (CORNER is entered here, on the fix path), and WALL
END's along-wall speed.
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace


from core.detect import WallFix, WallLine
from core.fusion import _HEAD, _N, along_wall_rate
from core.modes import CORNER, FAILSAFE, SERVOING, WALL_END
from core.engine.config import (CORNER_AGREE_DEG, CORNER_AGREE_M, CORNER_ANGLE_DEG,
                                CORNER_END_TOL_M, CORNER_GAP_M, CORNER_MISS_S, END_AGREE_M,
                                WALL_END_HOLD_INSIDE_M, WALL_END_HYSTERESIS_M)
from core.fossen import wrap
from core.engine.telemetry import _f

#: CORNER_ANGLE_DEG in rad: the angles between the walls that make a corner
_CORNER_ANGLE = tuple(math.radians(a) for a in CORNER_ANGLE_DEG)

#: WALL END's station integral (:meth:`Perception._hold_station`) answers at most this
#: along-wall speed, m/s: what a current along the wall asks of the speed loop to hold still
#: (its clamp: no wind-up)
WALL_END_HOLD_I_MAX_MPS = 0.5
#: ... and integrates at most this long between two fixes, s (a gap's error counted once)
WALL_END_HOLD_DT_MAX_S = 1.0


class Perception:
    """Wall-end and corner perception (a part of :class:`core.engine.Engine`)."""

    def _travel(self) -> int:
        """+1 / -1: the direction of travel along the wall (sign of ydot_d); 0 standing."""
        yd = self.follower.setpoint.ydot_d
        return 1 if yd > 0.0 else (-1 if yd < 0.0 else 0)

    def _read_situation(self, fix: WallFix, sweep: bool = False) -> None:
        """From an accepted fix: the distance to the visible end ahead (None if the fan does
        not see past it) and an inner corner ahead: a second line at 60-120 deg closing an
        inner corner on the side of travel, at the wall's visible extent (within
        ``CORNER_END_TOL_M``), its own returns starting at the corner (within
        ``CORNER_GAP_M``), and no nearer than the standoff, with ``corner_min_inliers``
        (not on a scanning sonar's ``sweep``), confirmed over fixes for ``corner_seen_s``
        (:meth:`_corner_confirmed`; unconfirmed it is a wall across the way). Either one near (the end within
        the look-ahead + ``WALL_END_HYSTERESIS_M``, a wall across the way within
        ``max(x_d, look-ahead)`` + that) restarts the run of clear fixes that ends WALL END.

        WALL END's thresholds are times on the fixes' capture times (``fix.t``), so that they
        mean the same whatever a fix is (a 2 Hz frame, a Ping360 sweep of any length): the
        run of agreeing fixes with the end within the look-ahead began at
        ``_end_near_since``, the run of clear fixes at ``_clear_since`` (None: the last fix
        was not one), the last fix read at ``_situation_t`` (:meth:`_end_seen_for`,
        :meth:`_clear_for`; EngineConfig ``wall_end_seen_s``, ``wall_end_clear_s``)."""
        side = self._travel()
        cfg = self.config
        prev_end = self._end_ahead
        self._end_ahead, self._corner, self._candidate = None, None, None
        t = float(fix.t)
        self._situation_t = t
        if side == 0:
            self._end_near_since = None
            self._corner_run = None
            self._note_clear(t, True)
            self._hold_station(fix)
            return
        lo, hi = fix.extent
        if side > 0 and fix.end_seen[1] and math.isfinite(hi):
            self._end_ahead = float(hi)
        elif side < 0 and fix.end_seen[0] and math.isfinite(lo):
            self._end_ahead = float(-lo)
        end, look = self._end_ahead, cfg.wall_end_lookahead_m
        clear = not (end is not None and end <= look + WALL_END_HYSTERESIS_M)
        near = end is not None and end <= look
        agrees = prev_end is not None and near and abs(end - prev_end) <= END_AGREE_M
        if not (agrees and self._end_near_since is not None):
            self._end_near_since = t if near else None   # a run of agreeing near ends begins
        a0, a1 = _CORNER_ANGLE
        reach = hi if side > 0 else -lo
        floor = 0 if sweep else cfg.corner_min_inliers
        sighted = None
        for ln in fix.others:
            if (ln.inner_corner_side == side and a0 <= abs(ln.angle) <= a1
                    and math.isfinite(reach) and abs(side * ln.corner_s - reach) <= CORNER_END_TOL_M
                    and ln.corner_gap_m <= CORNER_GAP_M):
                if self._candidate is None or ln.x < self._candidate.x:
                    self._candidate = ln        # a wall across the way
                if sighted is None and ln.x >= cfg.min_standoff_m and ln.inliers >= floor:
                    sighted = ln                # ... that can be turned, once confirmed
        if self._corner_confirmed(t, sighted):
            self._corner = sighted
        # a wall across the way near its hold point keeps WALL END as a near end does: one
        # frame that misses the second line does not end the hold
        held_at = self._cross_held_m()
        if self._candidate is not None and self._candidate.x <= held_at + WALL_END_HYSTERESIS_M:
            clear = False
        self._note_clear(t, clear)
        self._hold_station(fix)

    def _corner_confirmed(self, t: float, ln: WallLine | None) -> bool:
        """The corner sighted in the fix at ``t`` s (``ln``; None: none) goes on the run of
        agreeing sightings (``_corner_run``: the first's time, the last's time, x and angle):
        it agrees within ``CORNER_AGREE_M`` and ``CORNER_AGREE_DEG`` of the last sighting and
        comes no more than ``CORNER_MISS_S`` after it, else it begins a run. True when the
        run with this sighting spans ``corner_seen_s`` (a real corner stays put; one frame's
        false line is never turned). A fix without a sighting neither counts nor breaks the
        run but after ``CORNER_MISS_S``."""
        run = self._corner_run
        if ln is None:
            if run is not None and t - run[1] > CORNER_MISS_S:
                self._corner_run = None
            return False
        since = t
        if (run is not None and t - run[1] <= CORNER_MISS_S and abs(ln.x - run[2]) <= CORNER_AGREE_M
                and abs(wrap(ln.angle - run[3])) <= math.radians(CORNER_AGREE_DEG)):
            since = run[0]
        self._corner_run = (since, t, float(ln.x), float(ln.angle))
        return t - since >= self.config.corner_seen_s

    def _note_clear(self, t: float, clear: bool) -> None:
        """A fix at ``t`` s with nothing near (``clear``) goes on the run of clear fixes (its
        first when there is none); one with the end or a wall across the way near ends it."""
        if not clear:
            self._clear_since = None
        elif self._clear_since is None:
            self._clear_since = t

    def _end_seen_for(self) -> float:
        """How long agreeing fixes have seen the end within the look-ahead, s: from the first
        of the run to the last fix (NaN: the last fix did not see it there)."""
        if self._end_near_since is None or self._situation_t is None:
            return math.nan
        return self._situation_t - self._end_near_since

    def _clear_for(self) -> float:
        """How long the fixes have seen neither the end nor a wall across the way near, s:
        from the first clear fix of the run to the last fix (NaN: the last fix saw one)."""
        if self._clear_since is None or self._situation_t is None:
            return math.nan
        return self._situation_t - self._clear_since

    def _cross_held_m(self) -> float:
        """How far off a wall across the way (an inner corner ahead) WALL END holds and a
        corner is turned, m: max(x_d, the look-ahead ``wall_end_lookahead_m``), the
        look-ahead at most the sonar's reach (``Engine.reach_m``: x_d is held to it when set;
        a look-ahead up to 20 m beyond it would back the station off until the wall across
        left the fan)."""
        x_d, look = self.follower.setpoint.x_d, self.config.wall_end_lookahead_m
        return x_d if look <= x_d else max(x_d, min(look, self.reach_m()))

    def _corner_to_turn(self) -> WallLine | None:
        """The inner corner to turn now: its wall within max(x_d, lookahead), turning wanted
        (``corner_action`` "turn"; or WALL END with ``wall_end_action`` "turn"), armed and
        steering on the wall."""
        ln = self._corner
        if ln is None or not self.armed or self.mode not in (SERVOING, WALL_END):
            return None
        cfg = self.config
        wants = cfg.corner_action == "turn" or (self.mode == WALL_END and cfg.wall_end_action == "turn")
        reach = self._cross_held_m()
        return ln if wants and ln.x <= reach else None

    def _revert_turn(self, fix: WallFix) -> bool:
        """A turn not confirmed by the fixes after it: the accepted ``fix`` (before the
        estimate takes it) was taken by the detector's re-acquisition rule (its angle beyond
        ``max_jump_psi_deg`` of the prediction on the new wall: fixes that agreed with each
        other refused for more than ``reacquire_frames``) and its angle is the wall's the
        engine turned from (``_pre_turn``: the new wall's predicted angle plus the corner's,
        within ``max_jump_psi_deg``). The vehicle is back on the previous wall: CORNER becomes
        SERVOING (in another mode the ladder goes on from the estimate this fix restarts, an
        alert says why), the integrators start over, the turn is forgotten. True when it
        reverts."""
        pre = self._pre_turn
        if pre is None or not fix.accepted:
            return False
        dcfg = self.detector.config
        lim = math.radians(dcfg.max_jump_psi_deg)
        psi_new = self.fusion.predicted_at(fix.t)[1]
        if not (math.isfinite(psi_new) and abs(wrap(fix.psi - psi_new)) > lim):
            return False   # the new wall's own fix
        psi_old = wrap(psi_new + pre[1])
        if abs(wrap(fix.psi - psi_old)) > lim:
            return False   # re-acquired on some third wall: not a revert
        self._pre_turn = None
        self._corner, self._candidate, self._corner_run = None, None, None
        self.follower.reset_integral(self.t)
        why = (f"corner not confirmed: {dcfg.reacquire_frames + 1} fixes agree with the previous "
               f"wall ({fix.x:.2f} m, {math.degrees(fix.psi):.1f} deg), not the new one turned "
               f"onto {fix.t - pre[0]:.1f} s ago: following it again")
        if self.mode == CORNER:
            self._set_mode(SERVOING, why)
        elif self.mode != FAILSAFE or not self.mode_state.failsafe.latched:
            self._alert("warning", why)
        return True

    def _turn_onto(self, fix: WallFix, ln: WallLine) -> WallFix:
        """CORNER: the fix is re-referenced to the new wall (the estimate follows it from now
        on), the integrators start over (their {I} axes turned with the wall), the detector
        forgets the old wall and the corner's findings are spent (the wall across the way and
        the run of sightings were the corner's: the new wall is no longer across the way)."""
        self._set_mode(CORNER, f"inner corner {math.degrees(abs(ln.angle)):.0f} deg, new wall "
                               f"{ln.x:.2f} m: turning onto it")
        self.follower.reset_integral(self.t)
        self.detector.reset()
        self._corner, self._end_ahead, self._candidate, self._corner_run = None, None, None, None
        self._pre_turn = (float(fix.t), float(ln.angle))   # the wall turned from: _revert_turn
        return _replace(fix, x=ln.x, psi=ln.psi, inliers=ln.inliers, inlier_mask=ln.inlier_mask,
                        extent=(math.nan, math.nan), end_seen=(False, False), others=(),
                        nis=math.nan)

    def _hold_target(self) -> tuple[float | None, str | None]:
        """WALL END's along-wall error in the last fix's findings: (how far the held point is
        ahead of where it should be, m, positive towards it; None: nothing to hold on in
        them) and what is held ("cross", "end"; None). A wall across the way is held at
        ``max(x_d, look-ahead)``, before the visible end, held ``WALL_END_HOLD_INSIDE_M``
        inside the look-ahead."""
        if self._travel() == 0:
            return None, None
        cross = self._candidate or self._corner
        if cross is not None:   # a wall across the way: hold it at the reach
            return cross.x - self._cross_held_m(), "cross"
        end = self._end_ahead
        if end is None:
            return None, None
        return end - (self.config.wall_end_lookahead_m - WALL_END_HOLD_INSIDE_M), "end"

    def _hold_station(self, fix: WallFix) -> None:
        """WALL END's station along the wall, at each accepted fix (after its situation is
        read): a steady current along the wall pushes the vehicle on at a speed the
        proportional law ``k_x (end - hold)``, bounded by |ydot_d|, cannot answer, and the
        along-wall loop's own integrator is out of its band (:data:`core.control.INTEGRAL_BAND`)
        while the current wins by more than 5 cm/s: the vehicle drifts past the end. So the
        held point's error ``e`` (:meth:`_hold_target`) is integrated, fix to fix on their
        capture times (at most ``WALL_END_HOLD_DT_MAX_S`` a gap), with gain
        :meth:`_hold_ki`, clamped to +-``WALL_END_HOLD_I_MAX_MPS`` and held while the speed it
        adds to is at its bound the same way (anti-windup): :meth:`_hold_speed` adds it.

        ``_end_hold`` = (the fix's capture time, ``e`` then, m, or None, the integral, m/s
        towards the held point, what is held: "cross", "end" or None, the last fix that saw
        it, s) or None. ``e`` is the nearer of a wall across the way and the end
        (:meth:`_held_error`); a fix that sees neither (the end out of sight): ``e`` carried
        from the last one by the DVL's along-wall travel since (:meth:`_along_wall_travel`);
        one that misses a wall across the way held within ``CORNER_MISS_S``: the carried
        ``e`` while it is nearer than the end behind it. Started at WALL END's first fix (the
        integral 0: until the next one the law is as it was); a fix in any other mode resets
        it, with an alert saying so and what it held."""
        hold = self._end_hold
        if self.mode != WALL_END:
            if hold is not None:
                self._end_hold = None
                self._alert("info", f"WALL END left ({self.mode}: "
                                    f"{self.mode_reason}): its along-wall hold reset (it held "
                                    f"{hold[2]:+.3f} m/s against the current)")
            return
        t, side = float(fix.t), self._travel()
        e, kind = self._held_error()
        if hold is None:
            self._end_hold = (t, e, 0.0, kind, t)
            return
        t0, e0, integral, kind0, seen = hold
        carried = None if e0 is None or side == 0 else e0 - side * self._along_wall_travel(t0, t)
        if carried is not None and (e is None or (kind0 == "cross" and kind != "cross"
                                                  and carried < e and t - seen <= CORNER_MISS_S)):
            e, kind = carried, kind0   # not seen (or the end behind a missed wall across)
        else:
            seen = t
        self._end_hold = (t, e, integral, kind, seen)
        if e is None:
            return
        vmax = abs(self.follower.setpoint.ydot_d)
        dt = min(max(t - t0, 0.0), WALL_END_HOLD_DT_MAX_S)
        u = self._hold_speed(e, vmax, integral)
        if abs(u) >= vmax + WALL_END_HOLD_I_MAX_MPS and u * e > 0.0:
            return   # at its bound the same way: held (anti-windup)
        lim = WALL_END_HOLD_I_MAX_MPS
        integral = min(lim, max(-lim, integral + self._hold_ki() * e * dt))
        self._end_hold = (t, e, integral, kind, seen)

    def _hold_ki(self) -> float:
        """WALL END's station integral gain, 1/s^2: ``k_x / (4 tau_v)``, ``tau_v = m_y /
        (k_v + Y_v)`` the along-wall speed loop's time constant (eq. 8's feedback on the
        nominal model's sway mass and linear damping: 3.2 s with the defaults).

        The hold's speed is a command to that loop, which follows it ``tau_v`` late (a fix's
        step has no rate for eq. 8 to feed forward), so the station is ``tau_v s^3 + s^2 +
        k_x s + k_i`` and stable only for ``k_i < k_x / tau_v``. Session 17's ``k_x^2 / 4``
        (critical damping for a loop that follows at once) is 0.12, over half that bound: the
        held speed rang at ~12 s (tests/test_scoring.py's short-end hold, calm: the true
        speed's spread 58 mm/s, its command's 83); a quarter of the bound (0.055) damps it
        (32 and 48 mm/s) and still holds a 0.2 m/s current within 0.21 m (session 17:
        0.21-0.48 m), now that the speed loop's own integrator takes a steady current
        (core.control ``ALONG_WALL_STEADY_S``)."""
        f = self.follower
        m = f.model
        tau_v = float(m.M[1][1]) / (f.gains.kv + float(m.Dl[1]))
        return f.gains.kx / (4.0 * tau_v)

    def _held_error(self) -> tuple[float | None, str | None]:
        """The held point's error in the last fix's findings, m, and what it is: the nearer of
        a wall across the way and the visible end (:meth:`_hold_target`'s two, whichever
        stops the vehicle first: a far false line does not pull it past the end)."""
        e, kind = self._hold_target()
        if kind == "cross" and self._end_ahead is not None:
            e_end = self._end_ahead - (self.config.wall_end_lookahead_m - WALL_END_HOLD_INSIDE_M)
            if e_end < e:
                return e_end, "end"
        return e, kind

    def _hold_speed(self, e: float | None, vmax: float, integral: float) -> float:
        """WALL END's speed towards the end, m/s, for the held point's error ``e`` (m; None:
        none known) and the station's integral (m/s): ``k_x e`` no faster than |ydot_d| +
        |integral| (|ydot_d| alone, the approach's bound, while no current is held; in a
        current the station pushes back as hard as it holds against it), plus the integral,
        no faster than |ydot_d| + ``WALL_END_HOLD_I_MAX_MPS``."""
        p = 0.0
        if e is not None:
            b = vmax + abs(integral) if e > 0.0 else vmax + WALL_END_HOLD_I_MAX_MPS
            p = min(b, max(-b, self.follower.gains.kx * e))
        if integral == 0.0:
            return p
        top = vmax + WALL_END_HOLD_I_MAX_MPS
        return min(top, max(-top, p + integral))

    def _along_wall_travel(self, t0: float, t1: float) -> float:
        """CO's travel along the wall from ``t0`` to ``t1`` s on the estimator's tick history
        (the DVL's velocity and the attitude of each tick, eq. 2's second row:
        :func:`core.fusion.along_wall_rate`; trapezoids between the ticks within), m."""
        fu = self.fusion
        h, n = int(fu._st[_HEAD]), int(fu._st[_N])
        rows = [r for r in fu._ring[h:h + n].tolist() if t0 <= r[0] <= t1]
        dy, prev = 0.0, None
        for t, vx, vy, vz, _, phi, theta, _, psi, _ in rows:
            yd = along_wall_rate(psi, phi, theta, (vx, vy, vz))
            if prev is not None:
                dy += 0.5 * (yd + prev[1]) * (t - prev[0])
            prev = (t, yd)
        return dy

    def _wall_end_speed(self) -> float:
        """WALL END's along-wall speed, m/s: the visible end held ``WALL_END_HOLD_INSIDE_M``
        inside the look-ahead, ``k_x (end - hold)`` towards it, no faster than |ydot_d|
        (a wall across the way: held at ``max(x_d, look-ahead)``), plus the station's
        integral against a current (:meth:`_hold_station`; the sum no faster than |ydot_d| +
        ``WALL_END_HOLD_I_MAX_MPS``). The end out of sight: held where the dead reckoning
        carried it; none known: the integral alone (0 before WALL END's second fix). A
        function of the fix path's findings, the setpoint and the gains: constant from fix to
        fix (the stretch's calm flies it compiled, core.engine.stretch)."""
        side = self._travel()
        if side == 0:
            return 0.0
        hold, vmax = self._end_hold, abs(self.follower.setpoint.ydot_d)
        if hold is None:   # (WALL END's first ticks, before its first fix)
            u = self._hold_speed(self._hold_target()[0], vmax, 0.0)
        else:
            u = self._hold_speed(hold[1], vmax, hold[2])
        return side * u if u != 0.0 else 0.0

    def situation(self) -> dict:
        """What the mode logic sees (telemetry ``situation``): the visible end and an inner
        corner ahead (m, from the last accepted fix; None if not seen), corners turned, time
        in LOST WALL and its alert level, the failsafe action in force and the settings."""
        cfg, ln, lost = self.config, self._corner, self.mode_state.lost
        return {"end_ahead_m": _f(self._end_ahead),
                "corner_ahead_m": _f(ln.x) if ln is not None else None,
                "corners_turned": self.corners_turned,
                "lost_for_s": _f(self.t - lost.since) if lost.since is not None else None,
                "lost_level": lost.level, "failsafe_action": self.mode_state.failsafe.action,
                "wall_end_action": cfg.wall_end_action, "corner_action": cfg.corner_action,
                "wall_end_lookahead_m": cfg.wall_end_lookahead_m,
                "min_standoff_m": cfg.min_standoff_m, "lost_hold_s": cfg.lost_hold_s,
                "lost_failsafe_s": cfg.lost_failsafe_s}
