"""Sound speed and the sonar head's mounting: how the sonar's ranges and bearings become the
vehicle's (docs/DETECTION.md "Range conversion", docs/HARDWARE.md ``[mount]``).

A sonar measures the two-way travel time ``t`` of an echo and reports the range
``r_head = c_head t / 2`` at the sound speed ``c_head`` it was told or assumes (1500 m/s unless
told: the Gemini, the Ping360's host and the Oculus all default to it). In water whose sound
speed is ``c`` the echo's true range is ``c t / 2 = r_head c / c_head``: a 2 % error of
``c_head`` is a 2 % error of the wall distance ``x``. The first bin above the threshold is the
leading edge of the wall's echo, which reads a little short of the wall (about 1.7 cm with the
simulated Gemini); the head's yaw on the frame is never exactly the DVL's. So every frame
is read through

    r = s (c / c_head) r_head + r_0        (range scale s, offset r_0)
    b = b_head + delta                     (bearing in the vehicle frame; delta the head's yaw
                                            from the vehicle's x axis, clockwise positive)

with ``c`` from the ``[mount]`` table (a value, or temperature, salinity and depth through
:func:`mackenzie_sound_speed`) and ``s``, ``r_0``, ``delta`` measured by ``sonarservo
calibrate`` (:mod:`tools.calibrate`). With nothing set the frame is used as it comes (the
default is today's behaviour, exactly).
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.fields import Rule, parse_table, setting, validate
from core.limits import SOUND_SPEED
from core.messages import DetectedLine, SonarDetection, SonarFrame
from core.validate import ParameterError

#: The sound speed a sonar converts its ranges at unless told otherwise, m/s (the Gemini's,
#: the Oculus's and the Ping360's default): a frame that does not say is taken at it.
SOUND_SPEED_DEFAULT = 1500.0
#: Mackenzie (1981)'s range of validity: temperature (deg C), salinity (ppt), depth (m).
MACKENZIE_T_C = (-2.0, 30.0)
MACKENZIE_S_PPT = (0.0, 40.0)
MACKENZIE_D_M = (0.0, 8000.0)


def mackenzie_sound_speed(T: float, S: float, D: float) -> float:
    """Speed of sound in sea water by Mackenzie's nine-term equation.

    K. V. Mackenzie, "Nine-term equation for sound speed in the oceans", J. Acoust. Soc. Am.
    70(3), 807-812 (1981)::

        c = 1448.96 + 4.591 T - 5.304e-2 T^2 + 2.374e-4 T^3 + 1.340 (S - 35)
            + 1.630e-2 D + 1.675e-7 D^2 - 1.025e-2 T (S - 35) - 7.139e-13 T D^3

    Its stated range is T 2-30 deg C, S 25-40 ppt, D 0-8000 m (standard error 0.070 m/s);
    the paper's check value is 1550.744 m/s at 25 deg C, 35 ppt, 1000 m. Outside its salinity
    range, in fresh water (S = 0), it stays within 1 m/s (0.07 %) of the pure-water speed
    (Del Grosso and Mader 1972: 1482.34 m/s at 20 deg C; tests/test_mount.py), far inside the
    0.3 % the fix needs; a tank crew may give ``sound_speed`` directly instead.

    Parameters
    ----------
    T : float
        Temperature, deg C.
    S : float
        Salinity, parts per thousand (PSU).
    D : float
        Depth, m.

    Returns
    -------
    float
        Sound speed, m/s.
    """
    dS = S - 35.0
    return (1448.96 + 4.591 * T - 5.304e-2 * T ** 2 + 2.374e-4 * T ** 3 + 1.340 * dS
            + 1.630e-2 * D + 1.675e-7 * D ** 2 - 1.025e-2 * T * dS - 7.139e-13 * T * D ** 3)


def _one_source(cfg: "MountConfig", key) -> None:
    if cfg.temperature_from and (cfg.sound_speed is not None or cfg.temperature_c is not None):
        raise ParameterError(f"{key('temperature_from')}: {cfg.temperature_from!r} with "
                             f"sound_speed or temperature_c: give one source of the sound speed")
    if cfg.sound_speed is not None and cfg.temperature_c is not None:
        raise ParameterError(f"{key('temperature_c')}: give sound_speed or temperature_c, not "
                             f"both (sound_speed {cfg.sound_speed:g} m/s, temperature_c "
                             f"{cfg.temperature_c:g} C)")
    c = cfg.water_sound_speed()
    if c is not None and not SOUND_SPEED.lo <= c <= SOUND_SPEED.hi:
        raise ParameterError(f"{key('temperature_c')}: {cfg.temperature_c:g} C, "
                             f"{cfg.salinity_psu:g} PSU, {cfg.depth_m:g} m give {c:.1f} m/s, "
                             f"outside [{SOUND_SPEED.lo:g}, {SOUND_SPEED.hi:g}] m/s")


#: :class:`MountConfig`'s cross-field rules.
MOUNT_RULES = (Rule("one sound speed", "sound_speed or temperature_c, not both; the speed "
                    "within core.limits.SOUND_SPEED", _one_source),)


@dataclass(frozen=True, slots=True)
class MountConfig:
    """``[mount]``: the water's sound speed and the sonar head's range calibration and yaw
    (link file or scenario; ``sonarservo calibrate`` writes the last three)."""

    sound_speed: float | None = setting(None, lo=SOUND_SPEED.lo, hi=SOUND_SPEED.hi, unit="m/s",
                                        shown_default="unset",
                                        doc="the water's sound speed; unset: the head's own")
    temperature_c: float | None = setting(None, lo=MACKENZIE_T_C[0], hi=MACKENZIE_T_C[1],
                                          unit="C", shown_default="unset",
                                          doc="water temperature: sound speed by Mackenzie (1981)")
    salinity_psu: float = setting(0.0, lo=MACKENZIE_S_PPT[0], hi=MACKENZIE_S_PPT[1], unit="PSU",
                                  doc="salinity with temperature_c (0 fresh, 35 sea water)")
    depth_m: float = setting(1.0, lo=MACKENZIE_D_M[0], hi=MACKENZIE_D_M[1], unit="m",
                             doc="depth with temperature_c")
    range_scale: float = setting(1.0, lo=0.9, hi=1.1,
                                 doc="every range times this (after the sound speed's ratio)")
    range_offset_m: float = setting(0.0, lo=-0.2, hi=0.2, unit="m",
                                    doc="then this added (the echo's leading edge reads short)")
    yaw: float = setting(0.0, lo=-30.0, hi=30.0, unit="deg", deg=True,
                         doc="the head's yaw from the vehicle (DVL) x axis, clockwise positive")
    temperature_from: str = setting("", choices=("", "depth"),
                                    doc='"depth": the Keller\'s temperature (TOB1), by Mackenzie, '
                                    "told to the Oculus as it changes")

    def __post_init__(self) -> None:
        validate(self, MOUNT_RULES)

    def water_sound_speed(self) -> float | None:
        """The water's sound speed, m/s: ``sound_speed``, else Mackenzie's from
        ``temperature_c``, ``salinity_psu`` and ``depth_m``, else None (not known)."""
        if self.sound_speed is not None:
            return self.sound_speed
        if self.temperature_c is not None:
            return mackenzie_sound_speed(self.temperature_c, self.salinity_psu, self.depth_m)
        return None

    @property
    def identity(self) -> bool:
        """Nothing set: frames are used as they come."""
        # (the water's sound speed not known: neither it nor the temperature set,
        # :meth:`water_sound_speed` None, read off the fields without the call)
        return (self.range_scale == 1.0 and self.range_offset_m == 0.0 and self.yaw == 0.0
                and self.sound_speed is None and self.temperature_c is None)

    def range_factor(self, head_sound_speed: float) -> float:
        """``s c / c_head``: a head range (converted at ``head_sound_speed``, m/s; 0 = not
        known, taken as :data:`SOUND_SPEED_DEFAULT`) times this, plus the offset, is the
        range."""
        c = self.water_sound_speed()
        c_head = head_sound_speed if head_sound_speed > 0 else SOUND_SPEED_DEFAULT
        return self.range_scale * (1.0 if c is None else c / c_head)

    def correct(self, fr: SonarFrame) -> SonarFrame:
        """The frame in the vehicle's ranges and bearings (the module's equations); the frame
        itself when nothing is set. Bin k of the result is centred at ``range_start + (k +
        0.5) bin_m`` as before, with ``range_start`` and ``bin_m`` corrected."""
        if self.identity:
            return fr
        k = self.range_factor(fr.sound_speed)
        return dataclasses.replace(fr, range_start=k * fr.range_start + self.range_offset_m,
                                   bin_m=k * fr.bin_m,
                                   bearings=np.asarray(fr.bearings, float) + self.yaw,
                                   sound_speed=k * (fr.sound_speed if fr.sound_speed > 0
                                                    else SOUND_SPEED_DEFAULT))

    def correct_detection(self, det: SonarDetection) -> SonarDetection:
        """A detection made without an image (the simulator's fix fidelity) in the vehicle's
        ranges and bearings, as :meth:`correct` puts a frame's: every return's range times
        ``k`` (:meth:`range_factor`) plus the offset and its bearing plus ``delta`` move a
        line ``n . p = c`` to ``c' = k c + r_0`` with its normal turned by ``delta`` (so
        ``psi' = psi - delta``); along-wall coordinates and corners scale by ``k`` (the offset
        taken as a shift of the line only). The detection itself when nothing is set."""
        if self.identity:
            return det
        k, r0, d = self.range_factor(det.sound_speed), self.range_offset_m, self.yaw
        cd, sd = math.cos(d), math.sin(d)

        def point(p: tuple[float, float]) -> tuple[float, float]:
            return (k * (cd * p[0] - sd * p[1]), k * (sd * p[0] + cd * p[1]))

        others = tuple(DetectedLine(x=k * ln.x + r0, psi=ln.psi - d, inliers=ln.inliers,
                                    angle=ln.angle, corner=point(ln.corner),
                                    corner_s=k * ln.corner_s, corner_gap_m=k * ln.corner_gap_m)
                       for ln in det.others)
        c = det.sound_speed if det.sound_speed > 0 else SOUND_SPEED_DEFAULT
        return dataclasses.replace(det, x=k * det.x + r0, psi=det.psi - d,
                                   rms_m=k * det.rms_m,
                                   extent=(k * det.extent[0], k * det.extent[1]),
                                   others=others, sound_speed=k * c)


def parse_mount(data: dict, where: str, base: Path | None = None,
                error: type[Exception] = ParameterError) -> MountConfig:
    """A ``[mount]`` table: its keys, or ``file = "mount.toml"`` (``sonarservo calibrate``'s
    output, relative to ``base``) whose ``[mount]`` keys the table's own override.

    Errors are one line: ``link.toml: [mount] range_scale: 1.5 is out of bounds [0.9, 1.1]``.
    """
    if not isinstance(data, dict):
        raise error(f"{where}: [mount] must be a table, got {data!r}")
    data = dict(data)
    name = data.pop("file", None)
    if name is not None:
        if not isinstance(name, str) or not name:
            raise error(f"{where}: [mount] file: {name!r} must be a file name (a string)")
        p = (base or Path(".")) / name
        try:
            doc = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as e:
            raise error(f"{where}: [mount] file: cannot read {p}: {e.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise error(f"{where}: [mount] file: {p} is not valid TOML: {e}") from None
        inner = doc.get("mount")
        if not isinstance(inner, dict):
            raise error(f"{where}: [mount] file: {p} has no [mount] table")
        parse_table(MountConfig, inner, str(p), "mount", error=error)
        data = {**inner, **data}
    return parse_table(MountConfig, data, where, "mount", error=error)


def mount_toml(cfg: MountConfig, comment: str = "") -> str:
    """A ``[mount]`` table with the range scale, offset and yaw (and the sound speed if set)
    that :func:`parse_mount` reads back."""
    out = [f"# {line}" for line in comment.splitlines()] + ["[mount]"]
    if cfg.sound_speed is not None:
        out.append(f"sound_speed = {cfg.sound_speed!r}")
    out += [f"range_scale = {cfg.range_scale:.6f}", f"range_offset_m = {cfg.range_offset_m:.5f}",
            f"yaw_deg = {math.degrees(cfg.yaw):.4f}"]
    return "\n".join(out) + "\n"
