"""The engine's configuration (:class:`EngineConfig`, validated) and its constants."""
from __future__ import annotations

from dataclasses import dataclass

from core.control import (DEFAULT_STANDOFF_M, GAIN_BOUNDS, SETPOINT_BOUNDS, Gains, NominalModel,
                          Setpoint, check_floor, check_reach, check_standoff)
from core.detect import DetectorConfig
from core.detect.scan import ScanConfig
from core.fossen import SONAR_LEVER_ARM
from core.limits import DVL_BOTTOM_RANGE, SONAR_MAX_RANGE_M
from core.fields import Rule, setting, validate
from core.validate import ParameterError
from core.manoeuvre import IdentPlan
from core.mount import MountConfig

WALL_END_ACTIONS = ("hold", "reverse", "turn")
CORNER_ACTIONS = ("turn", "hold")
FAILSAFE_ACTIONS = ("zero", "surface", "hold")
CORNER_ANGLE_DEG = (60.0, 120.0)   # a second wall at this angle to the first is a corner
CORNER_END_TOL_M = 0.5             # a corner lies within this of the wall's visible end
CORNER_GAP_M = 0.5                 # and the new wall's returns start within this of it
CORNER_AGREE_M = 0.3               # a corner is confirmed over sightings each within this (and
CORNER_AGREE_DEG = 10.0            # this) of the one before: EngineConfig.corner_seen_s
CORNER_MISS_S = 1.5                # a run of corner sightings survives fixes that miss it this
                                   # long (one frame or sweep that misses the wall's end)
WALL_END_HOLD_INSIDE_M = 0.2       # WALL END holds the end this much inside the look-ahead
END_AGREE_M = 0.3                  # WALL END's end near in fixes each within this of the one
                                   # before (a real end stays put): EngineConfig.wall_end_seen_s
CORNER_DONE_DEG = 5.0              # the turn is done when |psi - psi_d| is below this
TOO_NEAR_HYSTERESIS_M = 0.2        # TOO NEAR is left beyond min_standoff_m + this
WALL_END_HYSTERESIS_M = 0.5        # WALL END is left when the end is beyond lookahead + this
IDENT_CLEARANCE_M = 0.5            # IDENT ends with the wall nearer than min_standoff_m + this
#: a strong fix: at least this many times the detector's ``min_inliers`` (the sonar that
#: sees the wall so well may outrank an estimate the gate defends: ModeLadder._sonar_outranks)
STRONG_FIX_FACTOR = 2
#: how core.detect.gating.FixGate's reasons begin for a fix rejected only for disagreeing
#: with the estimate (its innovation, its jump from the prediction); every other rejection
#: is the fix's own weakness (too few points or inliers, no fit, no wall in front)
COMPARISON_REJECTIONS = ("innovation ", "jump ")
DETECTOR_KEYS = ("threshold", "min_range_m", "ransac_tol_m", "ransac_iters", "min_inliers",
                 "fit", "smooth_px")
SETPOINT_KEYS = tuple(SETPOINT_BOUNDS)
GAIN_KEYS = tuple(GAIN_BOUNDS)
NAV_DEVICES = ("dvl", "gyro", "depth")
HEALTH_CHECK_S = 0.25  # link health (connected flags) is polled at 4 Hz, not every tick
DVL_FRESH_S = 0.5      # the surge monitor takes DVL velocities no older than this
EVADE_SIDE_DEG = 10.0  # an evasion turns the way the vehicle already points beyond this
FOREIGN_ARM_REASON = "vehicle armed by another station; the core is disarmed until its operator arms"
FOREIGN_ARM_ALERT_S = 10.0  # the warning for FOREIGN_ARM_REASON at most this often
#: The vehicle still armed by this core's own arm after the operator's arm ended (a link fault
#: outlasting LINK_FAULT_RESUME_S, a disarm not acknowledged): not another station's
CORE_ARM_REASON = ("vehicle still armed from this core's own arm, which has ended; the core is "
                   "disarmed until its operator arms")
#: How long a link fault (the autopilot's heartbeat lost, its flight mode switched: the link's
#: ``fault``) may last, the vehicle armed, with the operator's arm kept, s: neutral thrust
#: throughout, and the flight resumes (through the ladder's guards: not a new start) when the
#: link reports armed in its mode again; once the link faults add up to more than it within
#: any LINK_FAULT_WINDOW_S (a heartbeat that flaps adds up too), the operator's arm ends. Long enough for a tether's Ethernet or a
#: companion's MAVLink router to come back (seconds), and under ArduSub's GCS failsafe's
#: reach (FS_GCS_TIMEOUT, 5 s by default: a vehicle that stops hearing the core disarms itself,
#: and its heartbeat comes back saying so). A fault longer than this is no hiccup: the
#: operator looks before the thrusters start again.
LINK_FAULT_RESUME_S = 15.0
#: the window the link faults' time is counted over, s (LINK_FAULT_RESUME_S in it at most)
LINK_FAULT_WINDOW_S = 60.0
LINK_FAULT_PREFIX = "link fault: "
#: how a link fault's reason ends while the operator's arm is kept (core.engine.ladder)
LINK_FAULT_RESUMES = (f"neutral thrust; the flight resumes if the link reports armed again "
                      f"within {LINK_FAULT_RESUME_S:g} s of link faults in any "
                      f"{LINK_FAULT_WINDOW_S:g} s")


def _standoff_outside_min_range(cfg: "EngineConfig", key) -> None:
    if cfg.min_standoff_m < cfg.detector.min_range_m:
        raise ParameterError(f"{key('min_standoff_m')}: {cfg.min_standoff_m:g} m is below the "
                             f"sonar's minimum range (detector min_range_m "
                             f"{cfg.detector.min_range_m:g} m)")


def _x_d_within_reach(cfg: "EngineConfig", key) -> None:
    ranges = [r for r in (cfg.sonar_range_m, cfg.detector.max_range_m) if r is not None]
    if ranges:
        check_reach(cfg.setpoint.x_d, min(ranges), "sonar_range_m or detector max_range_m")


def _z_d_above_floor(cfg: "EngineConfig", key) -> None:
    if cfg.floor_depth_m is not None:
        check_floor(cfg.setpoint.z_d, cfg.floor_depth_m, "floor_depth_m")


#: EngineConfig's cross-field rules (core.fields): the standoff the sonar can see, an x_d
#: outside it and within the sonar's reach, a z_d above the floor stated.
ENGINE_RULES = (
    Rule("standoff seen", "min_standoff_m >= detector.min_range_m", _standoff_outside_min_range),
    Rule("x_d outside standoff", "setpoint x_d >= min_standoff_m",
         lambda cfg, key: check_standoff(cfg.setpoint.x_d, cfg.min_standoff_m)),
    Rule("x_d within reach", "setpoint x_d <= 0.9 min(sonar_range_m, detector.max_range_m)",
         _x_d_within_reach),
    Rule("z_d above the floor", "setpoint z_d <= floor_depth_m - 1 m", _z_d_above_floor),
)


@dataclass(frozen=True, slots=True)
class EngineConfig:
    """Engine settings (SI; validated).

    Attributes
    ----------
    control_rate_hz : float
        Control tick rate, Hz, in [1, 500] (default 50).
    lost_wall_timeout_s : float
        No accepted fix for this long while servoing -> LOST WALL, s (default 3.0 = 6 sonar
        periods at 2 Hz).
    nav_stale_timeout_s : float
        DVL, gyro or depth older than this -> FAILSAFE, s (default 1.0).
    link_down_timeout_s : float
        A device link reporting ``connected = False`` for this long -> FAILSAFE, s (default 0.5).
    approach_speed_mps : float
        Eq. 7's speed towards or away from the wall at most, m/s, in [0, 3]; 0 (default) =
        unbounded, the paper's (core.control.approach_saturated).
    current_observer_s : float
        SEARCHING's station hold learns the horizontal force of a current from the DVL and
        its own thrust with this time constant and cancels it (core.station.StationHold.observe),
        s, in [0, 60]; 0 (default) = off, eq. 8 and the position integral alone.
    search_yaw_rate_deg_s : float
        Yaw rate commanded in SEARCHING (and LOST WALL without dead reckoning), deg/s; 0 =
        hold heading (default). LOST WALL holds psi_d on the dead-reckoned heading.
    saturation_alert_s : float
        Saturation lasting this long raises an alert, s (default 2.0).
    wall_end_lookahead_m : float
        WALL END when the visible wall ends within this distance ahead, m, (0, 20] (1.5).
    wall_end_seen_s : float
        WALL END when the visible end is within the look-ahead in agreeing fixes (each within
        ``END_AGREE_M`` of the one before) that span this long, s, [0, 60] (default 0.9): the
        time from the first fix of the run to the latest, on the fixes' capture times. At the
        imaging sonar's steady 2 Hz, n fixes in a row span (n - 1) x 0.5 s, so the former "3
        fixes in a row" (the first and third 1.0 s apart) is any threshold in (0.5, 1.0] s;
        0.9 s is that, and a frame up to 0.1 s late still counts as it did. With a Ping360 a fix
        is a sweep (0.74-0.8 s at the BlueROV2 built-ins' sector), so it is the time that is
        kept, whatever the sweep's length: WALL END comes on the first sweep at least this
        long after the first that saw the end, so within one sweep more than this (a count
        of 3 sweeps waited two sweeps: 0.7 s of 0.35 s sweeps, 1.9 s of 0.96 s ones). Rejected
        fixes in a run neither count nor break it (as before); with one rejected, the time
        is reached a fix earlier than the count was. 0: the first fix that sees the end.
    wall_end_clear_s : float
        WALL END is left when the accepted fixes with neither the end within the look-ahead
        + ``WALL_END_HYSTERESIS_M`` nor a wall across the way near span this long, s, [0, 60]
        (default 0.9: the former 3 fixes in a row at 2 Hz, as ``wall_end_seen_s``; 0: the first
        such fix).
    wall_end_action : {"hold", "reverse", "turn"}
        What WALL END does (default "hold"; module docstring).
    corner_action : {"turn", "hold"}
        What an inner corner ahead does (default "turn").
    corner_seen_s : float
        An inner corner is turned (or held, ``corner_action`` "hold") only once it is
        confirmed: sighted in accepted fixes that span this long, s, [0, 60] (default 0.9: 3
        fixes at 2 Hz, as ``wall_end_seen_s``), each sighting within ``CORNER_AGREE_M`` and
        ``CORNER_AGREE_DEG`` of the one before and no more than ``CORNER_MISS_S`` after it
        (fixes that miss the corner in between neither count nor break the run). One frame's
        false second line never turns the vehicle (image campaign run 105: a phantom wall
        turned onto, then the real one's fixes refused, the current drifting it into the
        wall). A real corner is sighted from beyond the reach at which it is turned, so the
        confirmation is done before it is needed. 0: the first sighting.
    corner_min_inliers : int
        A second line sights a corner only with at least this many inliers, [0, 100000]
        (default 25): above the detector's floor ``min_inliers`` (20), which a false line
        just makes (run 105's had 20; a real corner's at the 2.5 m reach has 26-32 on the
        image path). A scanning sonar's sweep (its lines have 5-10 returns; its floor is
        ``scan.min_points``) is confirmed over sweeps by ``corner_seen_s`` alone.
    sonar_range_m : float or None
        The imaging sonar's range as set, m, in (0, 200]; an x_d beyond
        ``core.control.SONAR_REACH_FRACTION`` of it is refused (:meth:`Engine.sonar_range`
        also knows the range from the frames, the detector's ``max_range_m`` and a scanning
        sonar's beams). None (default): from those alone.
    floor_depth_m : float or None
        The water's depth where the vehicle works as stated (a link file's, a scenario's
        ``[world] depth_m``), m, in (0, 11000]; a z_d deeper than it less
        ``core.control.FLOOR_MARGIN_M`` is refused and the depth law is held above that
        (:meth:`Engine.water_depth` also knows the floor from the DVL's altitude: the
        shallower of the two). None (default): from the DVL alone.
    dvl_max_altitude_m : float
        The DVL's rated bottom-tracking altitude, m (``core.limits.dvl_rated_altitude_m``: an
        A50's 50 m, the simulator's DVL its own ``dvl_max_altitude``); an altitude beyond it
        shows no floor (:func:`core.fusion.note_floor`). Default 1000 m: the DVL unknown.
    min_standoff_m : float
        TOO NEAR when the wall may be nearer than this (estimated x - 2 sigma_x), m, in
        [detector.min_range_m, 10] (default 1.0); an x_d below it is refused.
    lost_hold_s : float
        LOST WALL for this long raises the alarm, s, (0, 3600] (default 10).
    lost_failsafe_s : float
        LOST WALL for this long -> FAILSAFE with ``failsafe_action``, s, (lost_hold_s, 3600]
        (default 30).
    failsafe_action : {"zero", "surface", "hold"}
        The lost-wall FAILSAFE (default "zero"): each keeps clear of the last known wall on
        dead reckoning (module docstring).
    setpoint, gains, detector : initial values (also the ``revert`` target until
        ``save_defaults``).
    model : NominalModel or None
        The controller's nominal model; None = the reference figures (docs/VEHICLE.md §2).
    lever_arm : (3,) sonar position from CO, m.
    scan : ScanConfig
        A scanning sonar's (Ping360) sector scan and fix (:mod:`core.engine.scanning`).
    ident : IdentPlan
        The identification manoeuvre ``{"op": "ident"}`` flies (the command's ``plan``
        overrides go on top of it); default :data:`core.manoeuvre.IDENT_DEFAULTS`. A
        scenario's ``[ident]`` or a link file's ``[ident]`` sets it (sized for the tank).
    """

    control_rate_hz: float = setting(50.0, lo=1.0, hi=500.0, unit="Hz", doc="control tick rate")
    lost_wall_timeout_s: float = setting(3.0, lo=0.0, lo_open=True, hi=600.0, unit="s",
                                         doc="no accepted fix for this long while servoing: LOST WALL")
    nav_stale_timeout_s: float = setting(1.0, lo=0.0, lo_open=True, hi=600.0, unit="s",
                                         doc="DVL, gyro or depth older than this: FAILSAFE")
    link_down_timeout_s: float = setting(0.5, lo=0.0, hi=600.0, unit="s",
                                         doc="a link disconnected for this long: FAILSAFE")
    search_yaw_rate_deg_s: float = setting(
        0.0, lo=-30.0, hi=30.0, unit="deg/s",
        doc="yaw rate in SEARCHING (LOST WALL holds psi_d); 0 = hold heading")
    saturation_alert_s: float = setting(2.0, lo=0.0, hi=600.0, unit="s",
                                        doc="saturation lasting this long raises an alert")
    approach_speed_mps: float = setting(
        0.0, lo=0.0, hi=3.0, unit="m/s",
        doc="eq. 7's speed towards or away from the wall at most; 0 = unbounded (the paper's)")
    current_observer_s: float = setting(
        0.0, lo=0.0, hi=60.0, unit="s",
        doc="SEARCHING learns a current's force with this time constant (core.station); 0 = off")
    wall_end_lookahead_m: float = setting(1.5, lo=0.0, lo_open=True, hi=20.0, unit="m",
                                          doc="WALL END when the visible wall ends within this ahead")
    wall_end_seen_s: float = setting(
        0.9, lo=0.0, hi=60.0, unit="s",
        doc="WALL END when agreeing fixes see the end within the look-ahead for this long "
            "(0.9: 3 fixes in a row at 2 Hz)")
    wall_end_clear_s: float = setting(
        0.9, lo=0.0, hi=60.0, unit="s",
        doc="WALL END is left when fixes see neither the end nor a wall across the way near "
            "for this long (0.9: 3 fixes in a row at 2 Hz)")
    wall_end_action: str = setting("hold", choices=WALL_END_ACTIONS, doc="what WALL END does")
    corner_action: str = setting("turn", choices=CORNER_ACTIONS,
                                 doc="what an inner corner ahead does")
    corner_seen_s: float = setting(
        0.9, lo=0.0, hi=60.0, unit="s",
        doc="an inner corner is turned (or held) once agreeing fixes sight it for this long "
            "(0.9: 3 fixes at 2 Hz); 0 = the first sighting")
    corner_min_inliers: int = setting(
        25, lo=0, hi=100000,
        doc="a second line sights a corner only with this many inliers (the detector's floor "
            "is min_inliers 20; a scanning sonar's sweep: corner_seen_s alone)")
    sonar_range_m: float | None = setting(
        None, lo=0.0, lo_open=True, hi=SONAR_MAX_RANGE_M, unit="m",
        doc="the imaging sonar's range as set (an x_d beyond 0.9 of it is refused); none = "
            "known from its frames")
    floor_depth_m: float | None = setting(
        None, lo=0.0, lo_open=True, hi=11000.0, unit="m",
        doc="the water's depth where the vehicle works, as stated (a z_d within 1 m of it is "
            "refused, the depth law held 1 m above it; the DVL's altitude too); none = known "
            "from the DVL")
    dvl_max_altitude_m: float = setting(
        DVL_BOTTOM_RANGE.hi, lo=0.0, lo_open=True, hi=DVL_BOTTOM_RANGE.hi, unit="m",
        doc="the DVL's rated bottom-tracking altitude (an A50's 50 m): an altitude beyond it "
            "shows no floor; default: the deepest any DVL the core reads tracks")
    min_standoff_m: float = setting(
        DEFAULT_STANDOFF_M, lo=0.0, lo_open=True, hi=10.0, unit="m",
        doc="TOO NEAR when x - 2 sigma_x is below this; an x_d below it is refused")
    lost_hold_s: float = setting(10.0, lo=0.0, lo_open=True, hi=3600.0, unit="s",
                                 doc="LOST WALL for this long raises the alarm")
    lost_failsafe_s: float = setting(30.0, lo="lost_hold_s", lo_open=True, hi=3600.0, unit="s",
                                     doc="LOST WALL for this long: FAILSAFE with failsafe_action")
    failsafe_action: str = setting("zero", choices=FAILSAFE_ACTIONS,
                                   doc="the lost-wall FAILSAFE, each keeping clear of the wall")
    setpoint: Setpoint = setting(default_factory=Setpoint, doc="initial setpoint (revert target)")
    gains: Gains = setting(default_factory=Gains, doc="initial gains (revert target)")
    detector: DetectorConfig = setting(default_factory=DetectorConfig,
                                       doc="initial detector settings (revert target)")
    model: NominalModel | None = None
    lever_arm: tuple[float, float, float] = SONAR_LEVER_ARM
    ident: IdentPlan = setting(default_factory=IdentPlan, doc="the IDENT manoeuvre")
    mount: MountConfig = setting(default_factory=MountConfig,
                                 doc="sound speed and the head's range scale, offset and yaw")
    scan: ScanConfig = setting(default_factory=ScanConfig,
                               doc="a scanning sonar's sector and fix (core.detect.scan)")

    def __post_init__(self) -> None:
        validate(self, ENGINE_RULES)

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz
