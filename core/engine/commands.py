"""The operator's commands: a registry of handlers by ``op`` (:data:`COMMANDS`), each a
method ``_cmd_<op>`` taking the command dict and returning its ack.
"""
from __future__ import annotations

from dataclasses import replace as _replace
from pathlib import Path
from typing import Any

import numpy as np

import math

from core.control import (SETPOINT_BOUNDS, SONAR_REACH_FRACTION, check_reach, check_standoff,
                          sonar_reach)
from core.limits import PING360_RANGE
from core.validate import ParameterError
from core.jsonable import jsonable
from core.modes import ARM_FROM, DISARMED, FAILSAFE, IDENT, SEARCHING
from core.engine.defaults_file import defaults_toml
from core.engine.config import DETECTOR_KEYS, GAIN_KEYS, SETPOINT_KEYS
from core.control import (FLOOR_MARGIN_M, check_floor, check_floor_age,   # (the floor's rules)
                          depth_limit_py)


#: the operator's commands: op -> the name of its handler (a method of the engine), in the
#: order the unknown-op error lists them. The core's own ``record`` and ``record_stop`` are
#: the core service's (core.server, :data:`core.server.SERVICE_COMMANDS`), handled before
#: these.
COMMANDS = {op: f"_cmd_{op}" for op in ("set", "arm", "disarm", "stop", "revert",
                                        "save_defaults", "step", "ident", "ident_stop")}


def _settings(det, keys) -> str:
    """``"threshold 0, min_inliers 30"``: the settings ``keys`` of the detector config ``det``."""
    return ", ".join(f"{k} {v:g}" if isinstance(v := getattr(det, k), float) else f"{k} {v}" for k in keys)


class Commands:
    """Operator commands (a part of :class:`core.engine.Engine`)."""

    # ``_detector_change`` (set in the engine's __init__): the last change of the detector's
    # settings, ``(t, "threshold 0, ...")`` (None: none since the start); LOST WALL's reason
    # names it when no fix was accepted since (:meth:`detector_change_note`); engine state
    # (core.engine.state)

    def command(self, cmd: dict) -> dict:
        """Apply one operator command; returns an ack stating what was applied.

        ``{"op": "set", "key": K, "value": V}`` (K a setpoint, gain or detector key), or
        ``{"op": "set", "values": {K: V, ...}}`` (all applied or none), ``arm``, ``disarm``,
        ``stop``, ``revert`` (setpoint, gains, detector back to the defaults), and
        ``save_defaults`` with ``path`` (writes them as TOML; they become the defaults).
        ``{"op": "step", "key": K, "size": S, "hold_s": H}``: a step test (:mod:`core.tuning`).
        ``{"op": "ident"}`` (optionally ``"plan": {...}``, overrides of the configured plan,
        ``EngineConfig.ident``) starts the identification manoeuvre (IDENT),
        ``{"op": "ident_stop"}`` ends it.
        """
        ack = self._command(cmd)
        if self.recorder is not None:
            self.recorder.write("command", self.t, {"command": jsonable(cmd), "ack": ack})
        return ack

    def _command(self, cmd: Any) -> dict:
        if not isinstance(cmd, dict):
            return {"ok": False, "error": f"command must be a dict, got {type(cmd).__name__}"}
        op = cmd.get("op")
        handler = COMMANDS.get(op) if isinstance(op, str) else None
        if handler is None:
            return {"ok": False, "op": op, "error": f"op: unknown operation {op!r}; known: "
                                                    f"{', '.join(COMMANDS)}"}
        return getattr(self, handler)(cmd)

    def _cmd_set(self, cmd: dict) -> dict:
        """``set``: one key (``key``, ``value``) or several (``values``), all or none."""
        if "values" in cmd:
            values = cmd["values"]
            if not isinstance(values, dict) or not values:
                return {"ok": False, "op": "set", "error": "values: expected a non-empty dict"}
            try:
                applied = self._apply_set(values)
            except ValueError as exc:
                return {"ok": False, "op": "set", "error": str(exc)}
            return {"ok": True, "op": "set", "applied": applied, **self._floor_note(values)}
        if "key" not in cmd or "value" not in cmd:
            return {"ok": False, "op": "set", "error": "set needs 'key' and 'value'"}
        key = cmd["key"]
        try:
            applied = self._apply_set({key: cmd["value"]})
        except ValueError as exc:
            return {"ok": False, "op": "set", "key": key, "error": str(exc)}
        return {"ok": True, "op": "set", "key": key, "applied": applied[key],
                **self._floor_note(applied)}

    def _cmd_arm(self, cmd: dict) -> dict:
        """``arm``: the operator arms; a new start (re-checks a latched failsafe's cause).
        Only out of DISARMED or FAILSAFE (:data:`core.modes.ARM_FROM`, the mode table's row): in any
        other mode the core is already armed, and a new start there would throw away what it
        flies on (the fusion's reference, the integrators, a surge evasion under way, the
        lost-wall clock), so it is refused with nothing changed."""
        ms = self.mode_state
        if ms.mode not in ARM_FROM:
            return {"ok": False, "op": "arm",
                    "error": f"already armed in {ms.mode}: arm starts afresh only from "
                             f"{' or '.join(ARM_FROM)} (disarm first); nothing changed"}
        against = {"DVL": self.fusion.dvl_contradicted_t,
                   "gyro": self.fusion.gyro_contradicted_t}   # (the sonar's verdicts in force)
        excused = tuple(dev.lower() for dev, t in against.items() if t is not None)
        if ms.failsafe.latched:
            # the sonar's verdict on the DVL or the gyro (core.fusion) refuses its samples until
            # the operator's arm: a device stale for that alone is this core's doing, not the device's,
            # and this arm ends it (the DVL's age then counts from the arm, as every device's:
            # the watchdog trips again if it does not answer); else no arm could end the verdict
            problem = self._nav_problem(self.t, excused) or self._link_problem(self.t)
            if problem:
                return {"ok": False, "op": "arm", "error": f"cannot arm: {problem}"}
        refusal = getattr(self.link, "arm_refusal", None)   # (a hardware link's pre-arm check)
        why = refusal(self.model.tau_max) if refusal is not None else None
        if why:
            return {"ok": False, "op": "arm", "error": f"cannot arm: {why}; nothing changed"}
        try:
            self.link.arm()
        except Exception as exc:
            return {"ok": False, "op": "arm", "error": f"link refused arm: {exc}"}
        ms.operator_armed = True
        ms.fix_since_arm = False
        self._armed_t = self.t
        # a new start: no fix, estimate, integral, corner or lost-wall history survives, but
        # a wall still dead-reckoned within the hold-off distance is kept off (core.engine.lost)
        keep_out = self._station_keep_out()
        self.detector.reset()
        self.fusion.reset(self.t)
        self.estimate = self.fusion.propagate(self.t)
        self.follower.reset_integral(self.t)
        self.consistency.reset()
        self._consistency_alerted = False
        self.surge_monitor.reset()
        ms.evasion = None
        self._reset_situation()   # (the failsafe unlatched, the lost-wall clock stopped)
        why = ""
        if keep_out is not None:
            self.station_hold, why = keep_out
        for dev, t in against.items():
            if t is not None:   # (fusion.reset above ended it)
                why += (f"; the {dev} taken again: the sonar's verdict of {t:.2f} s against it "
                        f"ended by this arm (the next fixes judge it again)")
        self.set_mode(SEARCHING, "armed by operator" + why)
        ms.ident = ms.ident_end = None
        return {"ok": True, "op": "arm", "applied": {"armed": self.armed, "mode": self.mode}}

    def _cmd_disarm(self, cmd: dict) -> dict:
        """``disarm``: zero thrust, the link disarmed; leaves a latched FAILSAFE."""
        ms = self.mode_state
        ms.operator_armed = False  # first: nothing in between thrusts
        self.link.disarm()
        self.link.send_tau(np.zeros(4))
        ms.failsafe = _replace(ms.failsafe, latched=False)
        self.set_mode(DISARMED, "disarmed by operator")
        return {"ok": True, "op": "disarm", "applied": {"armed": self.armed, "mode": self.mode}}

    def _cmd_stop(self, cmd: dict) -> dict:
        """``stop``: zero thrust, the link disarmed, FAILSAFE latched."""
        ms = self.mode_state
        ms.operator_armed = False
        self.link.send_tau(np.zeros(4))
        self.link.disarm()
        self.tau = np.zeros(4)
        ms.failsafe = _replace(ms.failsafe, latched=True, keep_clear=None)   # zero thrust
        self.set_mode(FAILSAFE, "stop command")
        return {"ok": True, "op": "stop", "applied": {"armed": self.armed, "mode": self.mode}}

    def _cmd_revert(self, cmd: dict) -> dict:
        """``revert``: setpoint, gains and detector back to the defaults, judged as a ``set``
        of them is (:meth:`_check_settings`: x_d within the sonar's reach now, a detector
        that keeps the wall's fix): refused with nothing changed otherwise."""
        sp, g, det = self._defaults
        cur = self.detector.config
        det_changes = {k: v for k, v in det.as_dict().items() if v != getattr(cur, k)}
        try:
            now = self.follower.setpoint
            self._check_settings(sp, det if det_changes else None, det_changes,
                                 {k for k in ("x_d", "z_d") if getattr(sp, k) != getattr(now, k)})
        except ValueError as exc:
            return {"ok": False, "op": "revert", "error": f"revert refused, nothing changed: {exc}"}
        self.follower.setpoint, self.follower.gains = sp, g
        if det != self.detector.config:
            self._detector_change = (self.t, "the detector's defaults restored (revert)")
        self.detector.update(**det.as_dict())
        return {"ok": True, "op": "revert", "applied": self._params_dict()}

    def _cmd_save_defaults(self, cmd: dict) -> dict:
        """``save_defaults``: write the defaults file (:mod:`core.engine.defaults_file`) to ``path``; they become the defaults."""
        path = cmd.get("path")
        if not isinstance(path, str) or not path:
            return {"ok": False, "op": "save_defaults", "error": "path: expected a file path string"}
        try:
            Path(path).write_text(self._defaults_toml())
        except OSError as exc:
            return {"ok": False, "op": "save_defaults", "error": f"path: cannot write {path!r}: {exc}"}
        self._defaults = (self.follower.setpoint, self.follower.gains, self.detector.config)
        return {"ok": True, "op": "save_defaults", "applied": {"path": path, **self._params_dict()}}

    def _cmd_step(self, cmd: dict) -> dict:
        """``step``: a step test (core.tuning), refused unless SERVOING."""
        return self.tuning.start_step(cmd, self.t, self.mode, self.follower.setpoint.as_dict(),
                                      self.config.min_standoff_m, self._apply_set)

    def _cmd_ident(self, cmd: dict) -> dict:
        """``ident``: start the identification manoeuvre (IDENT, :mod:`core.engine.ident`)."""
        return self._start_ident(cmd)

    def _cmd_ident_stop(self, cmd: dict) -> dict:
        """``ident_stop``: end the identification manoeuvre (back to SEARCHING). With none
        under way nothing changes, and that is no failure: the ack is ok, ``changed`` False,
        with a ``note`` saying so (an operator's stop is never refused)."""
        if self.mode != IDENT:
            return {"ok": True, "op": "ident_stop", "changed": False,
                    "note": f"nothing to stop: no identification manoeuvre under way (mode {self.mode})",
                    "applied": {"mode": self.mode}}
        self.set_mode(SEARCHING, "identification stopped by operator")
        return {"ok": True, "op": "ident_stop", "applied": {"mode": self.mode, **self.ident_status()}}

    def _apply_set(self, values: dict) -> dict:
        """Validate every key first, then apply all (nothing half-applied)."""
        sp, g = self.follower.setpoint, self.follower.gains
        gain_changes, det_changes = {}, {}
        for key, value in values.items():
            if key in SETPOINT_KEYS:
                sp = sp.with_key(key, value)
            elif key in GAIN_KEYS:
                gain_changes[key] = value
            elif key in DETECTOR_KEYS:
                det_changes[key] = value
            else:
                known = ", ".join(SETPOINT_KEYS + GAIN_KEYS + DETECTOR_KEYS)
                raise ValueError(f"{key}: unknown key; known: {known}")
        g = g.replace(**gain_changes) if gain_changes else g
        det = self.detector.config.replace(**det_changes) if det_changes else None
        self._check_settings(sp, det, det_changes, set(values))
        # all validated: apply
        self.follower.setpoint, self.follower.gains = sp, g
        if det is not None:
            if det != self.detector.config:
                self._detector_change = (self.t, _settings(det, det_changes))
            self.detector.update(**det_changes)
        applied = {}
        for key in values:
            if key in SETPOINT_KEYS:
                applied[key] = sp.as_dict()[key]
            elif key in GAIN_KEYS:
                applied[key] = getattr(g, key)
            else:
                applied[key] = getattr(self.detector.config, key)
        return applied

    def sonar_range(self, det=None) -> tuple[float, str]:
        """The sonar's range as the core knows it, m, and whence (``inf``, "": not known): the
        least of the configured ``sonar_range_m``, the detector's ``max_range_m`` (``det``'s,
        the settings about to be applied, else the detector's), the latest imaging frame's last
        bin (``range_start + n_bins bin_m``, as the head was set) and, once a scanning sonar's
        beams have come, a Ping360's rated range. What x_d is bounded by
        (:func:`core.control.check_reach`)."""
        det = det if det is not None else self.detector.config
        known = []
        if self.config.sonar_range_m is not None:
            known.append((self.config.sonar_range_m, "as configured (sonar_range_m)"))
        if det.max_range_m is not None:
            known.append((det.max_range_m, "the detector's max_range_m"))
        latest = self.latest_frame()
        if latest is not None:
            fr = latest[1]
            known.append((fr.range_start + fr.image.shape[0] * fr.bin_m, "its latest frame's last bin"))
        if self.sonar_beams:
            known.append((PING360_RANGE.hi, "a Ping360's rated range"))
        return min(known) if known else (math.inf, "")

    def reach_m(self) -> float:
        """The sonar's usable reach as the core knows it now, m
        (:func:`core.control.sonar_reach` of :meth:`sonar_range`: 0.9 of the range, at most
        30 m): the farthest distance off the wall any law asks (the hold-off distance, WALL
        END's hold off a wall across the way, the evasion's clear distance), as x_d is held
        to it when set."""
        return sonar_reach(self.sonar_range()[0])

    def _judge_reach(self) -> None:
        """x_d in force judged again against the sonar's reach (:meth:`reach_m`) once the reach
        may have fallen at run time (``Engine._take_fix``, at each imaging frame: its last bin is
        the head's range now, set shorter by the sonar's own application or a link file):
        beyond it, x_d is bounded to the reach (no nearer than the minimum standoff), the
        operator told in a warning naming the x_d asked, the one in force, the reach and whence
        (the new x_d in the telemetry's parameters; set x_d again to change it). The frames
        are the one way the reach falls at run time (the configured range and the detector's
        ``max_range_m`` are not set at run time; a ``set`` of x_d is judged when made,
        :meth:`_check_settings`). Before, an x_d
        in force was judged only when set: paper-calm in 0.1 m/s with x_d 7 and the head set
        from 8 to 5 m went LOST WALL every 8 s (the law backed off to 7 m, beyond the fan, the
        hold-off brought it in to the reach, SERVOING backed it off again) and nothing said
        why. Nothing while x_d is within the reach (every healthy run: unchanged)."""
        sp = self.follower.setpoint
        range_m, whence = self.sonar_range()
        reach = sonar_reach(range_m)
        if sp.x_d <= reach:
            return
        x_d = max(reach, self.config.min_standoff_m, SETPOINT_BOUNDS["x_d"][0])
        if not x_d < sp.x_d:   # (held at the standoff already: said when it was bounded)
            return
        self.follower.setpoint = sp.with_key("x_d", x_d)
        within = (f"; the reach is within the minimum standoff {self.config.min_standoff_m:g} "
                  f"m: the wall may leave the fan" if x_d > reach else "")
        self._alert("warning", f"x_d {sp.x_d:g} m bounded to {x_d:g} m: the sonar's usable "
                               f"reach fell to {reach:g} m ({SONAR_REACH_FRACTION:g} x its range "
                               f"{range_m:g} m, {whence}){within}; set x_d again to change it")

    def _steers_on_fixes(self) -> bool:
        """Whether the mode in force steers on the sonar's fixes, so that a detector change
        that loses the wall is refused (:meth:`_detector_blinds`): every mode whose control
        law (:data:`core.engine.laws.CONTROL_LAWS`, the mode table's map) is not the zero law,
        a FAILSAFE while it keeps clear of a wall (its ``keep_clear`` sub-state: on the
        sonar, waiting for the sonar's next fix, the lost-wall hold-off or its guarded zero;
        not the latched zero of ``stop`` or a fault). So the wall modes, SEARCHING's station
        keeping (its next fix is the wall's), LOST WALL (re-acquired on the next fix) and
        IDENT (its guard reads the fixes)."""
        ms = self.mode_state
        if self.control_laws[ms.mode] == "_law_zero":
            return False
        return ms.mode != FAILSAFE or ms.failsafe.keep_clear is not None

    def _check_settings(self, sp, det, det_changes: dict, changed: set) -> None:
        """The operator's settings about to be in force judged against the evidence, before
        anything is applied (``set``, ``revert``): x_d beyond the minimum standoff, and within
        the sonar's reach when it changes; z_d above the floor when it changes (a value in
        force is not judged again by a change of another key: ``changed``, the keys set); the
        detector's ``det`` (None: unchanged; ``det_changes`` its keys changed) with its
        minimum range inside the standoff and keeping the wall's fix
        (:meth:`_detector_blinds`). Raises ValueError (ParameterError) naming the first."""
        check_standoff(sp.x_d, self.config.min_standoff_m)
        if "z_d" in changed:   # (the floor: as x_d's reach)
            check_floor(sp.z_d, *self.water_depth())
            if self.fusion.floor_stated_m == math.inf:   # (the DVL's floor alone: its age)
                check_floor_age(sp.z_d, self.fusion.depth_taken, self.fusion.floor_seen, self.t)
        if "x_d" in changed:
            check_reach(sp.x_d, *self.sonar_range(det if det is not None else self.detector.config))
        if det is not None and det.min_range_m > self.config.min_standoff_m:
            raise ParameterError(f"min_range_m: {det.min_range_m:g} m is beyond the minimum "
                                 f"standoff {self.config.min_standoff_m:g} m")
        if det is not None and det != self.detector.config:
            blinds = self._detector_blinds(det, det_changes)
            if blinds:
                raise ParameterError(blinds)

    def _detector_blinds(self, det, det_changes: dict) -> str | None:
        """While the mode steers on the sonar's fixes (:meth:`_steers_on_fixes`): the new
        detector settings ``det`` tried on what the sonar last showed, and why they are refused
        if the wall's fix disappears with them (None: kept). Tried in a throwaway detector
        (``det``'s own generators, no gate history: the engine's detector is untouched):

        - the latest imaging frame (``Engine.latest_frame``, mount-corrected), when its fix was
          accepted: detected again with ``det``;
        - else the last accepted fix's own figures (its points, inliers and inlier ratio:
          a detection without an image, a scanning sonar's sweep) judged by ``det``'s gates.

        Whatever their age: in SERVOING they are fresh; in LOST WALL (or the navigation
        FAILSAFE waiting for the sonar) they are the wall the mode holds on and waits to see
        again, which a change that loses it would never give back.
        No such evidence (no fix accepted since the detector last forgot its wall, or not
        steering on fixes): kept, and the reason of LOST WALL or of the navigation FAILSAFE's
        zero thrust will name the change (:meth:`detector_change_note`)."""
        if not self._steers_on_fixes():
            return None
        from core.detect import WallDetector
        from core.detect.gating import FixGate
        frame = self._frame
        what = _settings(det, det_changes)
        if frame is not None and frame[2].accepted:
            old = frame[2]
            try:
                trial = WallDetector(det, compare_fits=False).detect(frame[1])
            except Exception as exc:  # noqa: BLE001 - a setting the frame cannot take
                reason = f"{type(exc).__name__}: {exc}"
            else:
                reason = trial.reason if not trial.accepted else None
            seen = f"the latest frame at {frame[1].t:.2f} s"
        else:
            old = self.detector.last_accepted
            if old is None:
                return None
            N = max(len(old.points), old.inliers)
            reason = FixGate().judge(det, N, old.inliers, old.inlier_ratio, old.x, old.psi, None)
            reason = None if reason == "ok" else reason
            seen = f"the last accepted fix at {old.t:.2f} s"
        if reason is None:
            return None
        return (f"{what}: refused while {self.mode}: with it the wall of {seen} ({old.inliers} inliers "
                f"at {old.x:.2f} m) is lost: {reason}; nothing changed")

    def detector_change_note(self, fix_age: float) -> str:
        """``"; the detector's settings changed at T s (...) since the last accepted fix"``
        when they were changed after the last accepted fix (``fix_age`` s before now) was
        captured, else "": what LOST WALL's reason adds (core.engine.ladder, wall_lost)."""
        ch = self._detector_change
        if ch is None or not ch[0] >= self.t - fix_age:
            return ""
        return f"; the detector's settings were changed at {ch[0]:.1f} s ({ch[1]}) since the last accepted fix"

    def _params_dict(self) -> dict:
        return {"setpoint": self.follower.setpoint.as_dict(), "gains": self.follower.gains.as_dict(),
                "detector": jsonable(self.detector.config.as_dict())}

    def _defaults_toml(self) -> str:
        return defaults_toml(self.follower.setpoint, self.follower.gains, self.detector.config)

    def water_depth(self) -> tuple[float, str]:
        """The water's depth as the core knows it, m, and whence (``inf``, "": not known): the
        shallower of the floor the DVL last showed (the depth of CO then plus its altitude,
        :func:`core.fusion.note_floor`) and the configured ``floor_depth_m``. What z_d is
        bounded by (:func:`core.control.check_floor`) and the depth law held above
        (:meth:`_hold_depth`)."""
        fu = self.fusion
        seen, stated = fu.floor_seen, fu.floor_stated_m
        if seen is not None and seen[0] <= stated:
            return seen[0], f"as the DVL's altitude showed it at {seen[1]:.2f} s"
        if stated < math.inf:
            return stated, "as configured (floor_depth_m)"
        return math.inf, ""

    def _floor_note(self, applied: dict) -> dict:
        """A set's ack's ``note`` when it set z_d with no floor known (nothing refused it but
        the bound of 100 m), else nothing."""
        if "z_d" not in applied or self.fusion.water_depth < math.inf:
            return {}
        return {"note": "no floor known yet (no DVL altitude taken, no floor_depth_m "
                        "configured): z_d is bounded by 100 m only"}

    def _hold_depth(self) -> None:
        """The depth law held above the floor (every tick's estimate; a quiet stretch's end,
        core.engine.stretch): the follower's ``depth_limit`` the water's depth known less
        :data:`core.control.FLOOR_MARGIN_M`, so that a floor risen under the vehicle since z_d
        was set holds the law off it (the setpoint itself unchanged). Alerted once as the
        hold begins (a warning, with the floor and whence) and as it ends (info)."""
        f = self.follower
        lim = f.depth_limit = depth_limit_py(self.fusion.water_depth)
        z_d = f.setpoint.z_d
        held = lim if z_d > lim else None
        if (held is None) != (self._floor_hold is None):
            if held is not None:
                water, whence = self.water_depth()
                self._alert("warning", f"z_d {z_d:g} m held at {held:.2f} m: the floor is "
                                       f"{water:.2f} m deep ({whence}), z_d at most "
                                       f"{FLOOR_MARGIN_M:g} m above it")
            else:
                self._alert("info", f"z_d {z_d:g} m no longer held off the floor")
        self._floor_hold = held
