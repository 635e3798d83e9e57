"""Device limits: the one home of what each device's physics allows, and their validator.

Every value a codec hands on (``core.protocols.*.to_<x>_sample`` / ``to_sonar_frame``) is
checked here before anything uses it (docs/PROTOCOLS.md §6): a record outside its device's
physics is refused with :class:`OutOfBounds` (a :class:`core.protocols.DecodeError`), naming
the record, the field, the value and the bound; the driver counts it as a decode error and
hands the operator an alert (:class:`core.messages.DeviceRefusal`), and the loop goes on.
The wall detector checks every frame against :data:`SONAR_FRAME` again, whatever made it
(defence in depth: a simulated frame, a replayed file).

Each :class:`Limit` names its source: the maker's figure where there is one, else the
physical reason. Limits are deliberately a little wider than the data sheets (a margin
for a unit that reads a little past its rated range), and far narrower than what the wire
types allow (an f64 range resolution of 1e300 m, a u16 of 655 m of cell).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.protocols import DecodeError
from core.validate import ParameterError, bounded

__all__ = ["Limit", "OutOfBounds", "check", "check_sonar_beam", "check_sonar_frame", "SonarFrameLimits"]


class OutOfBounds(DecodeError):
    """A record that decodes (framing and checksum valid) but holds a value outside its
    device's physics: refused whole, never clipped."""


@dataclass(frozen=True, slots=True)
class Limit:
    """The interval a device's value must lie in.

    Attributes
    ----------
    key : str
        The field as the wire or the record names it ("rangeResolution").
    lo, hi : float
        Bounds, in ``unit`` (closed unless ``lo_open`` / ``hi_open``).
    unit : str
    source : str
        Why: the data sheet's figure or the physical reason (shown in docs/PROTOCOLS.md §6).
    """

    key: str
    lo: float
    hi: float
    unit: str
    source: str
    lo_open: bool = False
    hi_open: bool = False


def check(limit: Limit, value: Any, record: str = "") -> float:
    """``value`` as a float if it is a finite number within ``limit``; else
    :class:`OutOfBounds` with the one-line message
    ``"<record>: <key>: <value> is out of bounds [lo, hi] unit (<source>)"``.

    Parameters
    ----------
    limit : Limit
    value : number
        NaN and inf are refused (``is not a finite number``).
    record : str
        What the value came in ("Oculus ping 12"), put first in the message.
    """
    try:
        return bounded(limit.key, value, limit.lo, limit.hi, limit.lo_open, limit.unit,
                       hi_open=limit.hi_open)
    except ParameterError as e:
        where = f"{record}: " if record else ""
        raise OutOfBounds(f"{where}{e} ({limit.source})") from None


def check_all(limit: Limit, values: Any, record: str = "") -> np.ndarray:
    """Every element of ``values`` within ``limit`` (as :func:`check`; the first one
    outside is named with its index). Returns the values as a float64 array."""
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    lo_ok = a > limit.lo if limit.lo_open else a >= limit.lo
    hi_ok = a < limit.hi if limit.hi_open else a <= limit.hi
    bad = np.flatnonzero(~(lo_ok & hi_ok))  # NaN fails both
    if bad.size:
        i = int(bad[0])
        check(Limit(f"{limit.key}[{i}]", limit.lo, limit.hi, limit.unit, limit.source,
                    limit.lo_open, limit.hi_open), float(a[i]), record)
    return a


# ------------------------------------------------------------------------------------------
# sonar frames, whatever the sonar (the detector's own bounds, and every sonar codec's)
@dataclass(frozen=True, slots=True)
class SonarFrameLimits:
    """Bounds of a beamformed sonar frame (:class:`core.messages.SonarFrame`).

    ``samples`` bounds the detector's work (its search is linear in the image, its Hough
    accumulator in the range, its RANSAC in the beams); ``range_m`` the reach of the frame's
    last bin, ``range_start_m`` its first.
    """

    samples: int
    beams: int
    bin_m: Limit
    range_m: Limit
    range_start_m: Limit
    bearing: Limit


#: Greatest reach of any imaging sonar the codecs serve, m: the Oculus M370s' 200 m (the
#: M750d reaches 120 m low frequency, 40 m high; the Gemini 720i 120 m).
SONAR_MAX_RANGE_M = 200.0

SONAR_FRAME = SonarFrameLimits(
    samples=4 * 1024 * 1024,  # 5x a Gemini 720i image (1024 beams x 800 ranges)
    beams=2048,               # twice the 720i's 1024 (Oculus M-series: 256 or 512)
    bin_m=Limit("bin_m", 1e-4, 1.0, "m", "no imaging sonar bins finer than 0.1 mm or coarser than 1 m"),
    range_m=Limit("range_max", 0.0, SONAR_MAX_RANGE_M, "m",
                  "no imaging sonar served reaches past 200 m (Oculus M370s)", lo_open=True),
    range_start_m=Limit("range_start", 0.0, SONAR_MAX_RANGE_M, "m",
                        "a fan starts between the head and its greatest range"),
    bearing=Limit("bearing", -math.pi / 2, math.pi / 2, "rad",
                  "a forward-looking fan lies within 90 deg of the head's axis"),
)


def _increasing_within(b: np.ndarray, limit: Limit) -> bool:
    """Whether the 1-D ``b`` increases strictly and its first and last values (so all of
    them) lie within ``limit``: one pass over ``b`` where :func:`check_all` and the
    increase take several (False for NaN, and for anything but integers and reals)."""
    if b.dtype.kind not in "iuf":
        return False
    a = b.astype(np.float64, copy=False)
    first, last = float(a[0]), float(a[-1])
    return bool((first > limit.lo if limit.lo_open else first >= limit.lo)
                and (last < limit.hi if limit.hi_open else last <= limit.hi)
                and (a[1:] > a[:-1]).all())


def check_sonar_frame(frame: Any, record: str = "sonar frame",
                      limits: SonarFrameLimits = SONAR_FRAME) -> None:
    """Refuse a :class:`core.messages.SonarFrame` a sonar cannot have made, before any work
    on it: image 2-D uint8 of at most ``limits.samples`` samples and ``limits.beams`` beams,
    bearings one per beam, finite, within +-90 deg and increasing, ``bin_m``,
    ``range_start`` and the last bin's range within their limits.

    Raises
    ------
    OutOfBounds
        Naming ``record``, the field and the bound (a ValueError, as the engine expects of a
        malformed frame).
    """
    img = frame.image
    if not isinstance(img, np.ndarray) or img.ndim != 2:
        raise OutOfBounds(f"{record}: image: expected a 2-D (n_bins, n_beams) array, got "
                          f"{getattr(img, 'shape', type(img).__name__)}")
    if img.dtype != np.uint8:
        raise OutOfBounds(f"{record}: image: expected dtype uint8, got {img.dtype}")
    n_bins, n_beams = img.shape
    if n_bins < 1 or n_beams < 1:
        raise OutOfBounds(f"{record}: image of {n_bins} bins x {n_beams} beams is empty")
    if n_beams > limits.beams:
        raise OutOfBounds(f"{record}: image: {n_beams} beams is more than {limits.beams}")
    if n_bins * n_beams > limits.samples:
        raise OutOfBounds(f"{record}: image of {n_bins} x {n_beams} samples is more than "
                          f"{limits.samples}")
    b = np.asarray(frame.bearings)
    if b.ndim != 1 or b.shape[0] != n_beams:
        raise OutOfBounds(f"{record}: bearings: expected shape ({n_beams},) to match "
                          f"image {img.shape}, got {b.shape}")
    if not np.issubdtype(b.dtype, np.number):
        raise OutOfBounds(f"{record}: bearings: expected numbers, got {b.dtype}")
    if not _increasing_within(b, limits.bearing):   # else which bearing, and why
        check_all(limits.bearing, b, record)
        if not np.all(np.diff(b) > 0.0):
            raise OutOfBounds(f"{record}: bearings: must increase with the column (rad)")
    bin_m = check(limits.bin_m, frame.bin_m, record)
    start = check(limits.range_start_m, frame.range_start, record)
    check(limits.range_m, start + n_bins * bin_m, record)


#: Speed of sound in water, m/s: 1402 m/s fresh at 0 deg C to about 1560 m/s in warm sea
#: water at depth; with a margin (every sonar and DVL reports or assumes one).
SOUND_SPEED = Limit("speed of sound", 1350.0, 1650.0, "m/s",
                    "sound in water travels at 1400-1600 m/s")

# ------------------------------------------------------------------------------------------
# Oculus M-series (docs/PROTOCOLS.md §4.2): M370s, M750d, M1200d, M3000d
#: Most beams an M-series head forms (M750d and M1200d: 512; M370s: 256).
OCULUS_MAX_BEAMS = 512
OCULUS_RANGE = Limit("nRanges x rangeResolution", 0.0, SONAR_MAX_RANGE_M, "m",
                     "an M-series head reaches 200 m at most (M370s; M750d 120 m)", lo_open=True)
OCULUS_RANGE_RESOLUTION = Limit("rangeResolution", SONAR_FRAME.bin_m.lo, SONAR_FRAME.bin_m.hi, "m",
                                SONAR_FRAME.bin_m.source)
OCULUS_FREQUENCY = Limit("frequency", 1e5, 4e6, "Hz",
                         "M-series heads ping at 375 kHz (M370s) to 3 MHz (M3000d)")
OCULUS_SOUND_SPEED = Limit("speedOfSoundUsed", SOUND_SPEED.lo, SOUND_SPEED.hi, "m/s", SOUND_SPEED.source)

# ------------------------------------------------------------------------------------------
# Tritech Gemini 720i GLF images (docs/PROTOCOLS.md §4.1)
GEMINI_RANGE = Limit("range", 0.0, 120.0, "m", "the Gemini 720i reaches 120 m", lo_open=True)
GEMINI_SOUND_SPEED = Limit("sound speed", SOUND_SPEED.lo, SOUND_SPEED.hi, "m/s", SOUND_SPEED.source)

# ------------------------------------------------------------------------------------------
# Teledyne RDI DVL, PD0 and PD6 (docs/PROTOCOLS.md §1)
#: A bottom-track velocity component, m/s: RDI rate their DVLs' velocity range at +-10 m/s
#: (Pathfinder, Explorer) to +-20 m/s (WorkHorse); the int16 mm/s field reaches 32.8.
DVL_VELOCITY = Limit("bottom-track velocity", -20.0, 20.0, "m/s",
                     "an RDI DVL measures at most +-20 m/s")
#: The vehicle's physics bound the DVL's samples far more narrowly than the data sheet:
#: :func:`vehicle_velocity_bounds` (the estimator's physics gate, ``core.fusion.dvl_plausible``).
#: A body velocity over the ground is taken up to this many times the vehicle's terminal speed
#: on its axis (full thrust against the nominal model's damping: a 20 % model error and a
#: wave's push are within it) ...
VEHICLE_SPEED_MARGIN = 1.5
#: ... plus the fastest water it is carried by, m/s (twice the scenarios' strongest current,
#: 0.5 m/s; beyond what its 0.72 m/s of surge holds against)
WATER_SPEED_MAX_MPS = 1.0
#: One DVL sample's noise allowance on a change of velocity, m/s (the Explorer's single-ping
#: bottom-track noise is about 5 mm/s at low speed; ten times it)
DVL_SAMPLE_NOISE_MPS = 0.05


def vehicle_velocity_bounds(model) -> tuple[tuple[float, ...], tuple[float, ...], float]:
    """The DVL's physics gate's figures from the nominal model (``core.control.NominalModel``:
    its M, Dl, Dq and tau_max): per body axis x, y, z the speed bound over the ground, m/s,
    ``v_b = VEHICLE_SPEED_MARGIN v_t + WATER_SPEED_MAX_MPS`` with ``v_t`` the terminal speed
    under full thrust (``core.fossen.terminal_speed``), and the acceleration bound, m/s^2,
    ``(tau_max + D(v_b) v_b) / M_ii + r_t v_b'``: full thrust and the drag at the speed bound
    together, plus the body frame's turn at the terminal yaw rate ``r_t`` carrying the other
    horizontal axis' bound ``v_b'`` (eq. 3's Coriolis term; none on z); and
    :data:`DVL_SAMPLE_NOISE_MPS`. Reference vehicle: 2.08, 1.48, 1.66 m/s; about 7.5, 6.4,
    5.8 m/s^2 (1.5 m/s in a 5 Hz ping's 0.2 s)."""
    from core.fossen import terminal_speed   # (numba's import only where the bound is made)
    M, Dl, Dq, tau = (np.asarray(a, dtype=float) for a in (model.M, model.Dl, model.Dq,
                                                           model.tau_max))
    speed = [VEHICLE_SPEED_MARGIN * terminal_speed(tau[i], Dl[i], Dq[i]) + WATER_SPEED_MAX_MPS
             for i in range(3)]
    r_t = terminal_speed(tau[3], Dl[5], Dq[5])
    turn = (r_t * speed[1], r_t * speed[0], 0.0)
    accel = [float((tau[i] + (Dl[i] + Dq[i] * speed[i]) * speed[i]) / M[i, i] + turn[i])
             for i in range(3)]
    return tuple(speed), tuple(accel), DVL_SAMPLE_NOISE_MPS


#: Range to the bottom per beam, m: the 600 kHz Pathfinder/Explorer track to about 90 m, a
#: 75 kHz Ocean Surveyor to about 700 m (tests/data/dvl/vmdas02_os.ENR: 314-479 m); 0 means
#: no detection (not a sample).
DVL_BOTTOM_RANGE = Limit("bottom range", 0.0, 1000.0, "m",
                         "no RDI instrument tracks the bottom beyond 1000 m (38 kHz)")
DVL_HEADING = Limit("heading", 0.0, 360.0, "deg", "a compass heading is 0-360 deg")
DVL_PITCH = Limit("pitch", -90.0, 90.0, "deg", "a pitch is within +-90 deg")
DVL_ROLL = Limit("roll", -180.0, 180.0, "deg", "a roll is within +-180 deg")
DVL_TEMPERATURE = Limit("temperature", -5.0, 45.0, "deg C",
                        "the DVL's water temperature sensor reads -5 to 45 deg C")
DVL_SOUND_SPEED = Limit("speed of sound", SOUND_SPEED.lo, SOUND_SPEED.hi, "m/s", SOUND_SPEED.source)
DVL_DEPTH = Limit("depth of transducer", -10.0, 6000.0, "m",
                  "the deepest-rated RDI DVL housing is 6000 m")
#: Beams of a Janus head (4; the Sentinel V has a fifth, vertical beam).
DVL_BEAMS = Limit("number of beams", 3, 5, "", "an RDI DVL has 3 to 5 beams")

# ------------------------------------------------------------------------------------------
# KVH DSP-3000 fibre-optic gyro (docs/PROTOCOLS.md §2)
GYRO_RATE = Limit("rate", -375.0, 375.0, "deg/s", "the DSP-3000's input rate is +-375 deg/s")

# ------------------------------------------------------------------------------------------
# Keller Series 30 / 33X (docs/PROTOCOLS.md §3)
#: P1, bar absolute: a 33X reads 0 to its range (1000 bar the largest, PAA-33X); underwater
#: never below the air's (about 0.9 bar in a tank at altitude).
KELLER_PRESSURE = Limit("P1", 0.0, 1000.0, "bar", "a Keller 33X reads 0-1000 bar absolute")
KELLER_TEMPERATURE = Limit("TOB1", -40.0, 120.0, "deg C",
                           "a Keller 33X's temperature sensor works from -40 to 120 deg C")
#: Depth below the surface the pressure gives, m: above the surface by a little (a vehicle
#: lifted out, a wave), and no deeper than the deepest water (Challenger Deep, 10.9 km).
DEPTH = Limit("depth", -5.0, 11000.0, "m", "water is no deeper than 11 km")

# ------------------------------------------------------------------------------------------
# Blue Robotics Ping360 scanning sonar (docs/PROTOCOLS.md §4.3): the ranges Blue Robotics'
# ping-protocol definitions (ping360.json) give each field, and Ping Viewer's firmware
# constants (src/sensor/ping360.cpp)
PING360_GAIN = Limit("gain_setting", 0, 2, "", "the Ping360's gain settings are 0 low, 1 normal, 2 high")
PING360_ANGLE = Limit("angle", 0, 399, "grad", "a turn of the Ping360's head is 400 gradians, 0-399")
PING360_TRANSMIT_DURATION = Limit("transmit_duration", 1, 1000, "us", "the Ping360 transmits for 1-1000 us")
PING360_SAMPLE_PERIOD = Limit("sample_period", 80, 40000, "ticks of 25 ns",
                              "the Ping360 samples every 2-1000 us (80 ticks is its firmware's minimum)")
PING360_FREQUENCY = Limit("transmit_frequency", 500, 1000, "kHz", "the Ping360 transmits at 500-1000 kHz (750 nominal)")
PING360_SAMPLES = Limit("number_of_samples", 200, 1200, "samples", "a Ping360 ping has 200-1200 samples")
PING360_NUM_STEPS = Limit("num_steps", 1, 10, "grad", "an auto-transmit scan steps 1-10 gradians a ping")
PING360_DELAY = Limit("delay", 0, 100, "ms", "an auto-transmit scan waits 0-100 ms between pings")
#: The head's rated range, m (Blue Robotics' Ping360 specifications: 50 m, 1200 samples, 0.9 deg
#: motor steps, a 2 deg beam; discuss.bluerobotics.com/t/understanding-the-ping-360-specifications).
PING360_RANGE = Limit("range", 0.3, 50.0, "m", "the Ping360 ranges to 50 m (and samples no nearer than "
                      "200 samples of 2 us at 1500 m/s, 0.3 m)")
PING360_SOUND_SPEED = Limit("speed of sound", SOUND_SPEED.lo, SOUND_SPEED.hi, "m/s", SOUND_SPEED.source)

#: Bounds of a scanning sonar's beam (:class:`core.messages.SonarBeam`), whatever made it (the
#: Ping360 codec, the simulator, a replayed file): :func:`check_sonar_beam`.
BEAM_ANGLE = Limit("angle", -2.0 * math.pi, 2.0 * math.pi, "rad",
                   "a head angle lies within one turn of the head's mark")
BEAM_RANGES = Limit("ranges", 0.0, SONAR_MAX_RANGE_M, "m",
                    "a beam's samples lie between the head and the greatest reach of any sonar served")
BEAM_SAMPLES = Limit("samples", 1, PING360_SAMPLES.hi, "samples", PING360_SAMPLES.source)


#: How far past the tick a beam's time may lie, s: a driver stamps a beam before it hands it on
#: (the Ping360's: its arrival less the transfer and half the listening), on the clock the tick
#: reads; the allowance is for a clock read a little apart, not for a beam from the future.
BEAM_LEAD_S = 1.0


def check_sonar_beam(beam: Any, record: str = "sonar beam", after_t: float = -math.inf,
                     until_t: float = math.inf) -> None:
    """Refuse a :class:`core.messages.SonarBeam` a scanning sonar cannot have sent, before
    any work on it (the engine's intake, a replay: defence in depth behind
    :func:`core.protocols.ping360.check_ping360`, which bounds the wire's fields): its time
    finite, not before ``after_t`` (the last beam taken: a head's pings come in order) nor
    after ``until_t`` (the tick's time and :data:`BEAM_LEAD_S`: one beam stamped in the future
    would otherwise refuse every beam after it until that time), its
    angle within a turn, its ranges a 1-D array of 1-1200 finite samples increasing within
    ``[0, 200]`` m, its intensities uint8 of the same length, its speed of sound water's and
    its gain setting the head's.

    Parameters
    ----------
    beam : SonarBeam
    record : str
        What to call it in the message ("sonar beam at 12.30 s").
    after_t, until_t : float
        s; the last beam's time (``-inf``: none yet), the latest a beam may be stamped
        (``inf``: not judged, as in a replay's reading of a file).

    Raises
    ------
    OutOfBounds
        Naming ``record``, the field, its value and the bound.
    """
    try:
        t = float(beam.t)
    except (TypeError, ValueError):
        t = math.nan
    if not math.isfinite(t):
        raise OutOfBounds(f"{record}: t: {beam.t!r} is not a finite number of seconds")
    if t < after_t:
        raise OutOfBounds(f"{record}: t: {t:.6f} s is before the last beam's {after_t:.6f} s "
                          f"(a head's pings come in order)")
    if t > until_t:
        raise OutOfBounds(f"{record}: t: {t:.6f} s is after the tick's {until_t - BEAM_LEAD_S:.6f} s "
                          f"by more than {BEAM_LEAD_S:g} s (a beam is stamped before it is polled)")
    check(BEAM_ANGLE, beam.angle, record)
    r, v = beam.ranges, beam.intensities
    if not isinstance(r, np.ndarray) or r.ndim != 1 or r.dtype.kind not in "iuf":
        raise OutOfBounds(f"{record}: ranges: expected a 1-D array of numbers, got "
                          f"{getattr(r, 'shape', type(r).__name__)} {getattr(r, 'dtype', '')}".rstrip())
    check(BEAM_SAMPLES, r.shape[0], f"{record}: ranges")
    if not isinstance(v, np.ndarray) or v.dtype != np.uint8 or v.shape != r.shape:
        raise OutOfBounds(f"{record}: intensities: expected uint8 of shape {r.shape} to match "
                          f"the ranges, got {getattr(v, 'shape', type(v).__name__)} "
                          f"{getattr(v, 'dtype', '')}".rstrip())
    if not _increasing_within(r, BEAM_RANGES):   # else which range, and why
        check_all(BEAM_RANGES, r, record)
        raise OutOfBounds(f"{record}: ranges: must increase with the sample (m)")
    check(SOUND_SPEED, beam.speed_of_sound, record)
    check(PING360_GAIN, beam.gain, record)


# ------------------------------------------------------------------------------------------
# Water Linked DVL A50 / A125 (docs/PROTOCOLS.md §7): Water Linked's DVL comparison table
# (docs.waterlinked.com/dvl/overview, "under ideal conditions")
WATERLINKED_VELOCITY = {
    "a50": Limit("velocity", -3.75, 3.75, "m/s", "the DVL A50 measures up to 3.75 m/s"),
    "a125": Limit("velocity", -9.0, 9.0, "m/s", "the DVL A125 measures up to 9 m/s"),
}
#: Water tracking measures up to 7.5 m/s, whichever the model (docs.waterlinked.com/dvl/water-tracking).
WATERLINKED_WATER_VELOCITY = Limit("velocity", -7.5, 7.5, "m/s", "water tracking measures up to 7.5 m/s")
WATERLINKED_ALTITUDE = {
    "a50": Limit("altitude", 0.05, 50.0, "m", "the DVL A50 tracks the bottom from 5 cm to 50 m"),
    "a125": Limit("altitude", 0.05, 125.0, "m", "the DVL A125 tracks the bottom from 5 cm to 125 m"),
}


def dvl_rated_altitude_m(kind: str, model: str = "a50") -> float:
    """The highest altitude over the floor the DVL ``kind`` ("waterlinked", its ``model``
    "a50" or "a125"; "rdi") tracks the bottom from, m: the one home of a DVL's rated range
    (``EngineConfig.dvl_max_altitude_m``; an altitude beyond it is no floor,
    core.fusion.note_floor). An RDI's is its family's widest (:data:`DVL_BOTTOM_RANGE`)."""
    if kind == "waterlinked":
        return WATERLINKED_ALTITUDE[model].hi
    return DVL_BOTTOM_RANGE.hi


#: time_of_transmission - time_of_validity, s: a report leaves the DVL within a ping cycle of
#: its ping (2-15 Hz, so 0.5 s at most; 0.189 s in Water Linked's example), with a margin.
WATERLINKED_LATENCY = Limit("time_of_transmission - time_of_validity", 0.0, 1.0, "s",
                            "a report leaves the DVL within a ping cycle (0.5 s at 2 Hz) of its ping")
#: fom, m/s: the DVL's own figure of merit, "a measure of the accuracy of the velocities"
#: (Water Linked's JSON protocol; the serial protocol's field of the same name), the velocity's
#: standard error as the DVL judges it. A good bottom lock gives well under a millimetre a second
#: (0.00016 m/s in Water Linked's JSON example; the simulated A50's sigma x sqrt(3), 0.0017 m/s);
#: 0.05 m/s is half the 0.1 m/s current the station hold must hold against and twice the
#: along-wall setpoint (0.025 m/s): a velocity that uncertain does not measure this vehicle's
#: motion, whatever velocity_valid says.
WATERLINKED_FOM = Limit("fom", 0.0, 0.05, "m/s",
                        "a figure of merit beyond 0.05 m/s, half a 0.1 m/s current, is no velocity "
                        "to hold station on")
#: the covariance's diagonal, (m/s)^2: variances, never negative and no larger than the
#: figure of merit's bound squared (a component's standard error within 0.05 m/s, as the fom's;
#: its other entries, covariances, may be of either sign but are finite)
WATERLINKED_VARIANCE = Limit("covariance diagonal", 0.0, WATERLINKED_FOM.hi ** 2, "(m/s)^2",
                             "a variance is >= 0, and its standard error within the fom's 0.05 m/s")
#: the report's ``time``, ms since the previous report: finite and never negative
WATERLINKED_REPORT_TIME = Limit("time", 0.0, math.inf, "ms",
                                "the time since the previous report is never negative")
#: Valid beams a valid velocity needs: three of the A50's four transducers are the fewest that
#: give the three velocity components (Water Linked: a velocity from 3 beams when one is lost)
WATERLINKED_MIN_BEAMS = 3

# ------------------------------------------------------------------------------------------
# ArduSub's own navigation (docs/HARDWARE.md "A BlueROV2 on BlueOS"): the autopilot as gyro
# and depth source when the link file has no [gyro] / [depth]
#: ATTITUDE yawspeed, deg/s: ArduPilot runs its IMUs' gyros at +-2000 deg/s full scale
#: (AP_InertialSensor: every driver sets the 2000 dps range).
ARDUSUB_YAW_RATE = Limit("yawspeed", -2000.0, 2000.0, "deg/s",
                         "ArduPilot's gyros run at +-2000 deg/s full scale")
#: SCALED_PRESSURE2 press_abs, hPa: the Bar30 (MS5837-30BA) reads 0-30 bar absolute.
BAR30_PRESSURE = Limit("press_abs", 0.0, 30000.0, "hPa", "the Bar30 (MS5837-30BA) reads 0-30 bar absolute")

# ------------------------------------------------------------------------------------------
#: The yaw rate the estimator takes at its intake (``core.fusion.gyro_plausible``), rad/s: the
#: widest rated range of the gyros the core reads (ArduPilot's 2000 deg/s full scale, wider than
#: the DSP-3000's 375 deg/s), whatever source handed the sample on (a driver bounds its own
#: device's range before; a replay, the simulator or another source may not). A sample beyond
#: it is refused and counted: one of 1e308 rad/s makes the dead-reckoned psi, then x, NaN.
YAW_RATE_MAX_RAD_S = math.radians(max(GYRO_RATE.hi, ARDUSUB_YAW_RATE.hi))
