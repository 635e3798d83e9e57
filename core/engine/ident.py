"""IDENT, the identification manoeuvre: its start (the ``ident`` command), its end, its
thrust and its telemetry.
"""
from __future__ import annotations

import math

import numpy as np

from core.control import FLOOR_MARGIN_M, depth_limit_py, nearest_wall_py as nearest_wall, saturate
from core.fusion import Estimate
from core.manoeuvre import AXES, IdentPlan, ident_step, ident_thrust, parse_ident
from core.modes import CORNER, DISARMED, FAILSAFE, IDENT, TOO_NEAR
from core.engine.config import IDENT_CLEARANCE_M
from core.engine.ladder import contradicts
from core.engine.machine import IdentEnd, IdentRun, Situation, action, guard
from core.engine.telemetry import _f


#: the step of :func:`heave_excursion`'s integration, s
_EXCURSION_DT = 0.05


def heave_excursion(plan: IdentPlan, model) -> float:
    """How far below where its heave block begins the plan's open-loop heave script takes the
    vehicle, m (0 without a heave block), on the controller's ``model`` (:class:`core.control.
    NominalModel`): its heave row ``M_33 w' = tau_Z - (Dl_3 + Dq_3 |w|) w + W - B`` from rest,
    integrated (semi-implicit Euler, :data:`_EXCURSION_DT`) over the block's doublets and
    sweep; the deepest depth reached. What IDENT's start judges against the floor
    (:meth:`Ident._ident_floor_unfit`; safety review 20, finding 2: the 3 m basin's doublets
    reached the floor 16 times)."""
    if "heave" not in plan.axes:
        return 0.0
    t0 = plan.lead_s + plan.axes.index("heave") * plan.axis_s
    m, dl, dq = float(model.M[2, 2]), float(model.Dl[2]), float(model.Dq[2])
    g, i = float(model.W - model.B), AXES["heave"]
    z = w = deepest = 0.0
    for k in range(int(math.ceil(plan.axis_s / _EXCURSION_DT))):
        tau = ident_thrust(plan, t0 + k * _EXCURSION_DT, model.tau_max)[i]
        w += _EXCURSION_DT * (tau - (dl + dq * abs(w)) * w + g) / m
        z += _EXCURSION_DT * w
        deepest = max(deepest, z)
    return deepest


class Ident:
    """The identification manoeuvre (a part of :class:`core.engine.Engine`)."""

    def _ident_floor_near(self, est: Estimate | None) -> str | None:
        """Why IDENT stops for the floor (None: clear of it): the depth (the estimate's, else
        the depth last taken) at or below the depth law's floor, :func:`core.control.
        depth_limit` of the water's depth the core knows (its open-loop heave, or a sinking
        vehicle's drift, is held by no depth law)."""
        water, whence = self.water_depth()
        lim = depth_limit_py(water)
        z = est.z if est is not None and math.isfinite(est.z) else self.fusion.depth_taken
        if not z >= lim:
            return None
        return (f"IDENT stopped: the floor: {z:.2f} m deep, at or below {lim:.2f} m "
                f"({FLOOR_MARGIN_M:g} m above the floor, the water {water:.2f} m deep, {whence})")

    def _ident_floor_unfit(self, plan: IdentPlan) -> str | None:
        """Why the plan may not start for the floor (None: it may): its heave block's excursion
        (:func:`heave_excursion`, on the controller's model) below where the block begins (the
        present depth, or z_d if deeper and held before it) passes the depth law's floor of
        the water's depth the core knows (none known: it may; its guard judges the floor
        once one is)."""
        water, whence = self.water_depth()
        if water == math.inf or "heave" not in plan.axes:
            return None
        lim = depth_limit_py(water)
        z = self.fusion.depth_taken
        start = z if math.isfinite(z) else 0.0
        if plan.hold_depth:
            start = max(start, self.follower.z_d_held())
        exc = heave_excursion(plan, self.model)
        if start + exc <= lim:
            return None
        return (f"the plan's heave reaches about {start + exc:.2f} m deep ({exc:.2f} m below "
                f"{start:.2f} m, on the model), below {lim:.2f} m ({FLOOR_MARGIN_M:g} m above the "
                f"floor, the water {water:.2f} m deep, {whence}): lower its heave amplitudes or "
                f"fly it in deeper water")

    def _ident_wall(self, est: Estimate | None, since: float) -> float | None:
        """The wall's distance, m, when a fix captured at ``since`` or later, accepted or a
        strong one the gate rejected for contradicting the estimate (``ladder.contradicts``:
        the sonar sees a wall the estimate does not, as when the DVL misreads the script's
        surge), or the estimate (:meth:`_ident_estimate_wall`), valid, or dead-reckoned from a
        fix captured before ``since`` (at the start: a wall lost, LOST WALL's; in the guard,
        ``since`` IDENT's start: the wall known when it began, carried on the DVL), puts it
        nearer than ``min_standoff_m`` + ``IDENT_CLEARANCE_M``; else None. An estimate begun
        during IDENT on a fix of clutter (``sonarservo run ident``: a return at 1.7 m, the wall
        37 m away, then dead-reckoned towards 1.5 m: stopped at 68 s on no wall) is not one:
        the fixes themselves stop it if the wall is there."""
        near = math.inf
        fix = self.last_fix
        if (fix is not None and fix.t >= since and math.isfinite(fix.x)
                and (fix.accepted or contradicts(self, fix))):
            near = fix.x
        if est is not None and (est.valid or self.t - self.fusion.fix_age(self.t) < since):
            near = min(near, self._ident_estimate_wall(est))
        return near if near < self.config.min_standoff_m + IDENT_CLEARANCE_M else None

    @staticmethod
    def _ident_estimate_wall(est: Estimate | None) -> float:
        """The estimate's word on the wall's distance, m, for IDENT's start and guard: x while
        the estimate is valid (its sigma the last fix's noise: where a healthy IDENT always
        stopped); past the fix's age, on dead reckoning (LOST WALL: the sonar blank, the DVL
        and gyro live), ``x - 2 sigma_x`` (:func:`core.control.nearest_wall`, as the standoff
        rules take it: nearer the longer it coasts); inf when it says nothing (no wall seen,
        no dead reckoning)."""
        if est is None or not math.isfinite(est.x):
            return math.inf
        if est.valid:
            return float(est.x)
        if est.dead_reckoning:
            near = nearest_wall(est.x, est.var_x)
            if math.isfinite(near):
                return near
        return math.inf

    def _ident_wall_unknown(self, est: Estimate | None, since: float) -> str | None:
        """Why IDENT may not start on what is known of the wall (None: it may): a wall seen
        since arming (the estimate's x a number) that neither a fix captured at ``since`` or
        later nor the estimate (valid or dead-reckoned) places now, as when the DVL or the
        gyro is lost too in LOST WALL: the script's doublets would fly blind towards it. (No
        wall seen since arming, as an identification trial far from any wall: it may start,
        its guard stopping it on the first fix within the clearance.)"""
        if est is None or not math.isfinite(est.x) or est.valid or est.dead_reckoning:
            return None
        fix = self.last_fix
        if fix is not None and fix.t >= since and math.isfinite(fix.x) and fix.accepted:
            return None
        return (f"the wall's distance unknown: no accepted fix for {self.fusion.fix_age(self.t):.1f} s "
                f"and no dead reckoning ({est.status})")

    def _ident_control(self, est: Estimate) -> np.ndarray:
        """IDENT's thrust: the plan's open-loop script at the time since the start
        (:func:`core.manoeuvre.ident_thrust`); with the plan's ``hold_depth``, outside the
        heave block the heave row is station keeping's depth hold (:meth:`_station_keep`),
        the other rows still the script. The wall integrators hold."""
        idn = self.mode_state.ident
        plan, el = idn.plan, self.t - idn.t0
        tau_raw = ident_thrust(plan, el, self.model.tau_max)
        tau_i, e_z = np.zeros(3), None
        if plan.hold_depth and ident_step(plan, el)[0] != "heave":
            self._station_keep(est)          # the depth hold; only its heave row is flown
            tau_raw[2] = self.tau_raw[2]
            tau_i, e_z = self.tau_i, self.errors["e_z"]
        tau, sat = saturate(tau_raw, self.model.tau_max)
        self.tau_raw, self.saturated, self.tau_i = tau_raw, sat, tau_i
        self.errors = {"e_x": None, "e_psi_deg": None, "e_z": e_z, "e_ydot": None}
        return tau

    def _start_ident(self, cmd: dict) -> dict:
        """The ``ident`` command: validate the plan (nothing applied on a bad value), check the
        mode and the wall, start IDENT."""
        extra = [k for k in cmd if k not in ("op", "plan")]
        if extra:
            return {"ok": False, "op": "ident", "error": f"{extra[0]}: unknown key of ident "
                                                         f"(plan overrides go in 'plan')"}
        why = {DISARMED: "disarmed: arm first", FAILSAFE: "in FAILSAFE: arm again first",
               TOO_NEAR: "TOO NEAR the wall: wait until it has backed off",
               CORNER: "turning a corner: wait until it is turned",
               IDENT: "already flying it (ident_stop first)"}
        if not self.armed or not self.mode_table.props[self.mode].ident_from:
            reason = why.get(self.mode) or (why[DISARMED] if not self.armed
                                             else f"not from {self.mode}")
            return {"ok": False, "op": "ident", "error": f"identification manoeuvre refused: {reason}"}
        over = cmd.get("plan", {})
        if not isinstance(over, dict):
            return {"ok": False, "op": "ident", "error": f"plan: {over!r} must be a table of "
                                                         f"overrides of the configured plan"}
        try:  # the configured plan (EngineConfig.ident), the command's overrides on top
            plan = parse_ident({**self.config.ident.as_dict(), **over})
        except ValueError as exc:
            return {"ok": False, "op": "ident", "error": f"plan: {exc}"}
        since = self.t - self.config.lost_wall_timeout_s
        unknown = self._ident_wall_unknown(self.estimate, since)
        if unknown is not None:
            return {"ok": False, "op": "ident", "error": f"identification manoeuvre refused: {unknown}"}
        unfit = self._ident_floor_unfit(plan)
        if unfit is not None:
            return {"ok": False, "op": "ident", "error": f"identification manoeuvre refused: {unfit}"}
        near = self._ident_wall(self.estimate, since)
        if near is not None:
            return {"ok": False, "op": "ident", "error": (
                f"identification manoeuvre refused: wall {near:.1f} m away, nearer than "
                f"min_standoff_m + {IDENT_CLEARANCE_M:g} m")}
        self.mode_state.ident, self.mode_state.ident_end = IdentRun(plan, self.t), None
        self.set_mode(IDENT, f"identification manoeuvre started ({plan.duration_s:g} s, "
                              f"{', '.join(plan.axes)})")
        return {"ok": True, "op": "ident", "applied": {"mode": self.mode, **plan.as_dict(),
                                                       "duration_s": plan.duration_s}}

    def ident_status(self) -> dict | None:
        """Telemetry ``ident``: the manoeuvre under way (``active`` True, ``axis``, ``step``,
        ``elapsed_s``, ``total_s``, ``axes``), how the last one ended (``active`` False,
        ``reason``, ``elapsed_s``, ``total_s``), or None (none since arming: the telemetry
        then has no ``ident`` key, so its layout is what it was before IDENT)."""
        idn, end = self.mode_state.ident, self.mode_state.ident_end
        if idn is not None:
            plan, el = idn.plan, self.t - idn.t0
            axis, step = ident_step(plan, el)
            return {"active": True, "axis": axis, "step": step, "elapsed_s": _f(el),
                    "total_s": _f(plan.duration_s), "axes": list(plan.axes)}
        if end is not None:
            return {"active": False, "reason": end.reason, "elapsed_s": _f(end.elapsed_s),
                    "total_s": _f(end.total_s)}
        return None


# -- 5. the ident stage's guards and IDENT's exit (core.modes.TRANSITIONS, stage "ident") ----

@guard
def in_ident(e, s: Situation) -> str | None:
    return "IDENT" if e.mode == IDENT else None


@guard
def ident_wall_near(e, s: Situation) -> str | None:
    """An accepted fix since the start, a strong one contradicting the estimate, or the
    estimate (valid: x; dead-reckoned: x - 2 sigma_x), puts the wall within the clearance."""
    near = e._ident_wall(s.est, e.mode_state.ident.t0)
    return f"wall {near:.1f} m away: identification stopped" if near is not None else None


@guard
def ident_floor_near(e, s: Situation) -> str | None:
    """The depth at or below the depth law's floor (:meth:`Ident._ident_floor_near`)."""
    return e._ident_floor_near(s.est)


@guard
def ident_complete(e, s: Situation) -> str | None:
    plan = e.mode_state.ident.plan
    if s.t - e.mode_state.ident.t0 >= plan.duration_s - 1e-9:
        return f"identification manoeuvre complete ({plan.duration_s:g} s)"
    return None


@action
def end_ident(e, s: Situation | None) -> None:
    """IDENT's exit, however it ends (complete, stopped, the wall, a failsafe, disarmed): the
    script stops; how it ended is kept for the telemetry."""
    ms = e.mode_state
    ms.ident_end = IdentEnd(reason=ms.reason, elapsed_s=e.t - ms.ident.t0,
                            total_s=ms.ident.plan.duration_s)
    ms.ident = None
