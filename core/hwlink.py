"""``HardwareLink``: the :class:`core.link.Link` the core uses on a real (or virtual) vehicle.

Built from a link file (:mod:`core.linkfile`): one driver per configured device, each with
its own reader thread, plus the MAVLink autopilot that carries thrust, arming and attitude.

* ``now()`` is ``time.monotonic()``; every sample is stamped on arrival on that clock
  (sonar frames: arrival minus the configured latency).
* ``poll()`` merges what every driver decoded since the last call, sorted by time.
* ``send_tau(tau)`` -> MANUAL_CONTROL (scaled per axis, see :mod:`core.drivers.mavlink`);
  zero whenever the autopilot does not report armed.
* ``arm()`` / ``disarm()`` -> COMMAND_LONG 400 checked against COMMAND_ACK (``arm`` first sets
  the link file's ``mode``, MANUAL by default, with DO_SET_MODE when needed). ``arm`` raises
  :class:`core.drivers.LinkError` when refused or unanswered; ``disarm`` never raises (it
  zeroes thrust at once and records a failed acknowledgement in the thrusters' health).
* ``armed`` is the autopilot's fresh heartbeat (sysid/compid of the target only) saying armed
  in the link file's ``mode``. ``fault`` names why not while the vehicle is armed still (its
  heartbeat lost, another flight mode: :func:`autopilot_fault`), ``armed_by_core`` that the
  vehicle's arm is this core's own: the engine holds neutral through a fault and resumes
  when it clears (core.engine.ladder's ``note_disarmed``); ``takes_commands`` while the
  heartbeat is lost but the ATTITUDE still arrives: the engine keeps clear of the wall on the
  sonar then, and ``send_tau`` passes its thrust.
* ``health()`` -> {"dvl", "gyro", "depth", "sonar", "attitude", "thrusters"} for the
  configured devices. Without a [gyro] the autopilot is the yaw-rate source (ATTITUDE's
  yawspeed, "autopilot AHRS"); without a [depth] the depth source (SCALED_PRESSURE2, the Bar30,
  "Bar30 via autopilot"); both stamped at arrival minus ``[autopilot] nav_latency_s``, and the
  fusion is given the source's yaw-rate noise (:attr:`HardwareLink.fusion_noise`). So a
  BlueROV2's link file needs only [autopilot], [dvl] (kind = "waterlinked") and [sonar]
  (kind = "ping360"). The Ping360's beams (:class:`core.messages.SonarBeam`) are followed
  (:mod:`core.engine.scanning`), its sector steered by the engine (:meth:`HardwareLink.set_sonar_scan`).
* ``report(status)`` (optional in :class:`core.link.Link`; the engine calls it each tick) ->
  the wall state for a ground station on the autopilot link: DISTANCE_SENSOR,
  NAMED_VALUE_FLOAT and STATUSTEXT (:meth:`core.drivers.mavlink.MavlinkAutopilot.report`).
* The autopilot's GCS heartbeat stops when ``send_tau`` has not come for the link file's
  ``loop_timeout_s`` (a hung core), so the vehicle's own GCS failsafe fires.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from core.drivers import LinkError
from core.drivers.mavlink import ManualScaling, MavlinkAutopilot, OpenError, load_signing_key
from core.linkfile import SONAR_DEFAULT_PORT, LinkFile, load_linkfile
from core.messages import DepthSample, GyroSample, LinkHealth, Sample, WallStatus

#: What the links panel names each navigation source by (the ``detail`` of its health row).
SOURCE_NAMES = {"gyro": "autopilot AHRS (ATTITUDE yawspeed)", "depth": "Bar30 via autopilot (SCALED_PRESSURE2)"}
#: The dead-reckoning yaw-rate noise the fusion is given per gyro source, deg/s
#: (core.fusion.WallEstimator's ``dr_sigma_r_deg_s``): the DSP-3000's 0.05 (its default), and
#: for the autopilot's MEMS gyro (ArduSub's EKF-corrected yawspeed) 0.2 -- an ICM-20602's
#: 0.004 deg/s/sqrt(Hz) noise density is 0.03 deg/s at ArduSub's 10 Hz ATTITUDE, and the EKF's
#: bias estimate wanders by a few tenths of a deg/s after a turn (docs/HARDWARE.md).
DR_SIGMA_R_DEG_S = {"gyro": 0.05, "autopilot": 0.2}


def mode_mismatch(mode: str, wanted: str) -> bool:
    """The autopilot's reported flight ``mode`` is known and not the link file's ``wanted``
    one ("": any mode, nothing checked)."""
    return bool(wanted) and bool(mode) and mode != wanted


def autopilot_fault(vehicle_armed: bool, hb_age_s: float, stale_s: float, sysid: int, mode: str,
                    wanted: str, mode_age_s: float) -> tuple[str, float] | None:
    """The autopilot link's fault while the vehicle is armed, as the engine reads it
    (``Link.fault``: core.link): ``(reason, lasted_s)``, or None.

    * its heartbeat lost: the last one said armed and is older than ``stale_s`` -- no news,
      not a disarm (the autopilot may be armed still); lasted since the heartbeat went stale;
    * its flight mode not ``wanted`` (the link file's ``mode``): another station or ArduSub's
      own failsafe switched it mid-flight; MANUAL_CONTROL scaled for MANUAL means something
      else in STABILIZE or DEPTH_HOLD, nothing in SURFACE. Lasted since the mode came.

    Parameters
    ----------
    vehicle_armed : bool
        What the last heartbeat said (:attr:`MavlinkAutopilot.vehicle_armed`).
    hb_age_s, stale_s : float
        The heartbeat's age and its timeout, s.
    sysid : int
        The autopilot's system id (named in the reason).
    mode, wanted : str
        The mode its heartbeats give (ArduSub's names) and the link file's.
    mode_age_s : float
        Since the heartbeats first gave ``mode``, s.
    """
    if not vehicle_armed:
        return None
    if hb_age_s > stale_s:
        return (f"autopilot heartbeat lost (none from sysid {sysid} for over {stale_s:g} s; "
                f"the last said armed)", hb_age_s - stale_s)
    if mode_mismatch(mode, wanted):
        return f"the autopilot is in {mode} mode, not {wanted}", mode_age_s
    return None


class HardwareLink:
    """The vehicle's devices behind the :class:`core.link.Link` protocol.

    Parameters
    ----------
    linkfile : LinkFile or path
        A validated link file, or the path of one.
    """

    def __init__(self, linkfile: LinkFile | str | Path) -> None:
        lf = linkfile if isinstance(linkfile, LinkFile) else load_linkfile(linkfile)
        self.linkfile = lf
        self.devices: dict[str, object] = {}
        self.disarm_error = ""
        #: the sound speed last told to the Oculus from the Keller's temperature, m/s (0: none)
        self.sound_speed_told = 0.0
        try:
            ap = lf.autopilot
            key = load_signing_key(ap.signing_key_file) if ap.signing_key_file else None
            try:
                self.autopilot = MavlinkAutopilot(
                    ap.url, baud=ap.baud, sysid=ap.sysid, compid=ap.compid, target_system=ap.target_system,
                    target_component=ap.target_component,
                    scaling=ManualScaling(ap.X_full, ap.Y_full, ap.Z_full, ap.N_full),
                    signing_key=key, manual_hz=ap.manual_hz, ack_timeout_s=ap.ack_timeout_s,
                    loop_timeout_s=ap.loop_timeout_s, rho=ap.rho, p_atm_bar=ap.p_atm_bar,
                    latency_s=ap.nav_latency_s)
            except OpenError as e:  # one line naming the link file, the table and the key
                raise LinkError(f"{lf.path or '<link file>'}: [autopilot] url: {e.url!r}: {e.reason}") from None
            if lf.dvl is not None and lf.dvl.kind == "waterlinked":
                from core.drivers.waterlinked import WaterlinkedDvlClient, WaterlinkedSerialDvl
                c = lf.dvl
                if c.host:
                    self.devices["dvl"] = WaterlinkedDvlClient(c.host, c.tcp_port, model=c.model,
                                                               mounting_deg=c.mounting_deg, stale_s=c.stale_s)
                else:
                    self.devices["dvl"] = WaterlinkedSerialDvl(c.port, c.baud, model=c.model,
                                                               mounting_deg=c.mounting_deg, stale_s=c.stale_s)
            elif lf.dvl is not None:
                from core.drivers.dvl import DvlDriver
                c = lf.dvl
                self.devices["dvl"] = DvlDriver(c.port, c.baud, c.format, c.mounting_deg, c.stale_s)
            if lf.gyro is not None:
                from core.drivers.gyro import GyroDriver
                c = lf.gyro
                self.devices["gyro"] = GyroDriver(c.port, c.baud, c.sign, c.stale_s)
            if lf.depth is not None:
                from core.drivers.depth import KellerDepthDriver
                c = lf.depth
                self.devices["depth"] = KellerDepthDriver(
                    c.port, c.baud, address=c.address, echo=c.echo, rho=c.rho, p_atm_bar=c.p_atm_bar,
                    poll_hz=c.poll_hz, tob1_every=c.tob1_every, stale_s=c.stale_s)
            if lf.sonar is not None:
                from core.drivers.sonar import GlfSource, OculusClient
                c = lf.sonar
                port = c.port or SONAR_DEFAULT_PORT.get(c.kind, 0)
                # the water's sound speed ([mount]; None: the head's own / the [sonar] key's)
                c_w = lf.mount.water_sound_speed() if lf.mount is not None else None
                if c.kind == "ping360":
                    from core.drivers.ping360 import Ping360Driver
                    self.devices["sonar"] = Ping360Driver(
                        c.transport, host=c.host, port=port, path=c.path, baud=c.baud, range_m=c.range_m,
                        speed_of_sound=c_w or c.speed_of_sound, gain_setting=c.gain_setting, sector_deg=c.sector_deg,
                        heading_deg=c.heading_deg, step_grad=c.step_grad, stale_s=c.stale_s)
                elif c.kind == "oculus":
                    self.devices["sonar"] = OculusClient(
                        c.host, port, range_m=c.range_m, rate=c.rate, latency_s=c.latency_s,
                        gain_pct=c.gain_pct, master_mode=c.master_mode, stale_s=c.stale_s,
                        speed_of_sound=c_w or 0.0)
                else:
                    self.devices["sonar"] = GlfSource(c.path, loop=c.loop, stale_s=c.stale_s)
        except Exception:
            self.close()  # nothing half-started
            raise

    @property
    def fusion_noise(self) -> dict[str, float]:
        """The fusion's noise for this link's navigation sources (:data:`DR_SIGMA_R_DEG_S`):
        keyword arguments of :class:`core.fusion.WallEstimator`, read by the engine."""
        return {"dr_sigma_r_deg_s": DR_SIGMA_R_DEG_S["gyro" if "gyro" in self.devices else "autopilot"]}

    # ----------------------------------------------------------------------------- Link
    def now(self) -> float:
        """Monotonic clock, s."""
        return time.monotonic()

    def _tell_sound_speed(self) -> None:
        """``[mount] temperature_from = "depth"``: the Keller's latest temperature through
        Mackenzie's equation told to the Oculus when it moves the speed by 0.5 m/s or more
        (0.03 %; none before the first TOB1 reading)."""
        m, depth, sonar = self.linkfile.mount, self.devices.get("depth"), self.devices.get("sonar")
        if m is None or m.temperature_from != "depth" or depth is None \
                or not hasattr(sonar, "set_speed_of_sound"):
            return
        T = getattr(depth, "temperature_c", math.nan)
        if T is None or not math.isfinite(T):
            return
        from core.limits import SOUND_SPEED
        from core.mount import MACKENZIE_T_C, mackenzie_sound_speed
        T = min(max(T, MACKENZIE_T_C[0]), MACKENZIE_T_C[1])
        c = min(max(mackenzie_sound_speed(T, m.salinity_psu, m.depth_m), SOUND_SPEED.lo), SOUND_SPEED.hi)
        if abs(c - self.sound_speed_told) >= 0.5:
            sonar.set_speed_of_sound(c)
            self.sound_speed_told = c

    def poll(self) -> list[Sample]:
        """Every sample decoded since the previous call, from all devices, oldest first."""
        self._tell_sound_speed()
        out: list = []
        for d in self.devices.values():
            out.extend(d.drain())
        ap = self.autopilot.drain()
        if "depth" in self.devices:  # the Keller is the depth source; ignore the autopilot's
            ap = [s for s in ap if not isinstance(s, DepthSample)]
        if "gyro" in self.devices:   # the DSP-3000 is the yaw-rate source; ignore the autopilot's
            ap = [s for s in ap if not isinstance(s, GyroSample)]
        out.extend(ap)
        out.sort(key=lambda s: s.t)
        return out

    def send_tau(self, tau: np.ndarray) -> None:
        """tau = (X, Y, Z, N), N and N m, shape (4,). Zero thrust unless armed, or the vehicle
        taking the core's commands through a heartbeat loss (:attr:`takes_commands`: the
        engine keeping clear of the wall on the sonar)."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (4,):
            raise ValueError(f"send_tau: tau must have shape (4,), got {tau.shape}")
        if not (self.armed or self.takes_commands):
            tau = np.zeros(4)
        self.autopilot.send_tau(tau)

    def set_sonar_scan(self, plan) -> None:
        """The sector the engine wants a scanning sonar to sweep (:class:`core.detect.scan.ScanPlan`),
        handed to the Ping360 driver (:meth:`core.drivers.ping360.Ping360Driver.set_scan`);
        nothing for an imaging sonar. Raises ValueError for a sector the head cannot sweep."""
        son = self.devices.get("sonar")
        if son is None or not hasattr(son, "set_scan"):
            return
        lo, hi, step = plan.as_grad()
        son.set_scan(lo, hi, step, plan.range_m)

    def arm(self) -> None:
        """Put the autopilot in the link file's mode (DO_SET_MODE, if it is not already), then
        arm it (COMMAND_LONG 400); each step ACK-checked. Raises LinkError on failure."""
        mode = self.linkfile.autopilot.mode
        if mode and self.autopilot.mode != mode:
            self.autopilot.set_mode(mode)
        self.autopilot.arm()
        self.disarm_error = ""

    def arm_refusal(self, tau_max) -> str | None:
        """Why the link cannot fly the law's thrust box ``tau_max`` (X, Y, Z, N; N, N m), or
        None: the most it delivers on each axis is the link file's full scale (at pilot gain 1)
        times the vehicle's JS_GAIN_DEFAULT (JS_THR_GAIN on heave) as ArduSub applies them
        (:class:`core.drivers.mavlink.ManualScaling`), read first (up to the ACK timeout; until
        read, gain 1 is assumed, as the driver does). The engine refuses the arm on it
        (:func:`core.control.authority_shortfall`): ArduSub's default gain 0.5 with a full
        scale equal to the law's box delivers half of it."""
        from core.control import authority_shortfall
        ap = self.autopilot
        ap.wait_params(ap.ack_timeout_s)
        sc = ap.effective_scaling
        short = authority_shortfall(tau_max, (sc.X_full, sc.Y_full, sc.Z_full, sc.N_full))
        if not short:
            return None
        full = self.linkfile.autopilot
        axes = "; ".join(f"{a} at most {d:.1f} of {m:.1f} {'N m' if a == 'N' else 'N'} "
                         f"({a}_full {getattr(full, a + '_full'):g})" for a, d, m in short)
        return (f"the vehicle cannot deliver the law's thrust (tau_max): {axes}, at "
                f"JS_GAIN_DEFAULT {ap.gain:g}: set JS_GAIN_DEFAULT (and JS_GAIN_MAX) to 1.0 "
                f"on the vehicle, or the link file's full scale to the force it gives at full "
                f"stick at gain 1, or lower the model's tau_max to what it delivers")

    def disarm(self) -> None:
        """Zero thrust at once, then disarm; a missing acknowledgement is recorded, not raised."""
        try:
            self.autopilot.send_tau(np.zeros(4))
            self.autopilot.disarm()
            self.disarm_error = ""
        except (LinkError, OSError) as e:
            self.disarm_error = str(e)

    @property
    def armed(self) -> bool:
        """The autopilot's fresh heartbeat says armed, and in the link file's mode (a flight
        mode switched mid-flight is a :attr:`fault`: neutral thrust, MANUAL_CONTROL is scaled
        for MANUAL)."""
        ap = self.autopilot
        return ap.armed and not mode_mismatch(ap.mode, self.linkfile.autopilot.mode)

    @property
    def armed_by_core(self) -> bool:
        """The vehicle's arm is this core's own (:attr:`MavlinkAutopilot.armed_by_core`)."""
        return self.autopilot.armed_by_core

    @property
    def fault(self) -> tuple[str, float] | None:
        """Why thrust is held neutral though the autopilot last said armed -- its heartbeat
        lost, or its flight mode not the link file's -- and for how long, s; None without one
        (:func:`autopilot_fault`)."""
        ap = self.autopilot
        now = ap.clock()
        return autopilot_fault(ap.vehicle_armed, ap.heartbeat_age(now), ap.hb.stale_s, ap.target_system,
                               ap.mode, self.linkfile.autopilot.mode, ap.mode_age(now))

    @property
    def takes_commands(self) -> bool:
        """The evidence that the vehicle still takes the core's thrust through a heartbeat
        loss: the last heartbeat said armed in the link file's mode, and the autopilot's
        ATTITUDE still arrives fresh (a one-way loss: a router dropping one direction, a
        heartbeat filtered; ArduSub armed obeys MANUAL_CONTROL). Not through a mode switch
        (MANUAL_CONTROL means something else there)."""
        ap = self.autopilot
        now = ap.clock()
        return (ap.vehicle_armed and ap.heartbeat_age(now) > ap.hb.stale_s
                and not mode_mismatch(ap.mode, self.linkfile.autopilot.mode)
                and ap.att.age(now) <= ap.att.stale_s)

    def report(self, status: WallStatus) -> None:
        """The engine's wall state to the autopilot link, for a ground station (never raises);
        DISTANCE_SENSOR's range is the sonar's (0.1 m to ``range_m``)."""
        sonar = self.linkfile.sonar
        max_m = sonar.range_m if sonar is not None and sonar.kind in ("oculus", "ping360") else 50.0
        self.autopilot.report(status, min_distance_m=0.1, max_distance_m=max_m)

    def health(self) -> dict[str, LinkHealth]:
        now = time.monotonic()
        out = {name: d.health_at(now) for name, d in self.devices.items()}
        ap = self.autopilot.health(now)
        thr = ap["thrusters"]
        if self.disarm_error:
            thr = LinkHealth(thr.name, thr.rate_hz, thr.age_s, thr.decode_errors, thr.stale,
                             thr.connected, f"disarm not acknowledged: {self.disarm_error}")
        att = ap["attitude"]
        # attitude rides on the autopilot's transport: connected means the autopilot is
        att = LinkHealth(att.name, att.rate_hz, att.age_s, att.decode_errors, att.stale,
                         thr.connected, att.detail)
        out["attitude"] = att
        for name, key in (("depth", "autopilot_depth"), ("gyro", "autopilot_gyro")):
            if name not in self.devices:  # the autopilot is this source: its own row, named so
                d = ap[key]
                why = f"; {d.detail}" if d.detail else ""
                out[name] = LinkHealth(name, d.rate_hz, d.age_s, d.decode_errors, d.stale,
                                       thr.connected, SOURCE_NAMES[name] + why)
        son = out.get("sonar")
        if son is not None and self.linkfile.sonar.kind == "ping360":
            out["sonar"] = LinkHealth(son.name, son.rate_hz, son.age_s, son.decode_errors, son.stale,
                                      son.connected, "Ping360 beams followed, the sector steered by the core"
                                      + (f"; {son.detail}" if son.detail else ""))
        out["thrusters"] = thr
        return out

    def close(self) -> None:
        """Neutral thrust, then stop every driver (idempotent)."""
        ap = getattr(self, "autopilot", None)
        if ap is not None:
            ap.close()
        for d in self.devices.values():
            d.close()
