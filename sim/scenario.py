"""Scenarios: a TOML description of one closed-loop wall-following run, and how to build it.

Every table and key is optional; the defaults below are used for anything left out. Unknown
tables or keys, and bad values, raise :class:`ScenarioError` naming the file, table and key.

```toml
[run]       duration_s = 120.0   # simulated seconds, (0, 36000]
            seed = 1             # default seed (the runner's --seed overrides), >= 0
            settle_s = 40.0      # metrics are taken from this time on, [0, duration_s)
[setpoint]  x_d = 2.5            # m, sonar-to-wall distance
            psi_d_deg = 0.0      # deg, wall-relative yaw
            z_d = 0.75           # m, depth of CO
            ydot_d = 0.025       # m/s along the wall
[gains]     kx = 0.7  kz = 0.5  kpsi = 0.35  ku = 20  kv = 10  kw = 20  kr = 4   # SI (docs/SCENARIOS.md)
            ki_x = 2  ki_y = 2  ki_z = 3   # integral action (not in the paper; 0 = off)
[initial]   x = 4.0              # m, sonar-to-wall distance at t = 0
            psi_deg = 25.0       # deg, wall-relative yaw at t = 0
            z = 0.2              # m, depth of CO at t = 0
[model]     error = 0.2          # relative error of every term of the controller's model, [0, 0.9]
            params = "PARAMS.toml"   # the controller's model from this file (sonarservo identify;
                                     # relative to the scenario file), the error then applied to it
[ident]     axes = ["surge", "sway", "heave", "yaw"]   # the engine flies its IDENT mode from
            amplitudes = [0.1, 0.25, 0.5]  step_s = 8.0  rest_s = 6.0   # t = 0 (core.manoeuvre)
            sweep_s = 30.0  sweep_hz = [0.02, 0.4]  sweep_amplitude = 0.3  lead_s = 5.0
            hold_depth = true    # the depth held outside the heave block
[waves]     height_m = 0.15  period_s = 1.5  direction_deg = 0.0   # regular Airy; absent = calm
            reflection = 0.0     # coefficient R of the start wall's reflection, [0, 1] (docs/VEHICLE.md §5)
[current]   speed_mps = 0.0  direction_deg = 0.0                   # NED, towards
[sonar]     rate_hz = 2.0  range_m = 8.0  bin_m = 0.02
            kind = "imaging"     # or "ping360": a scanning head the core steers (sim.scanning)
[vehicle]   # any key of the reference parameter set (sim.params.DEFAULT_PARAMS); the TRUE
            # vehicle only -- the controller's nominal model stays the reference set (+ error)
[[schedule]] t_s = 60.0  x_d = 3.0   # timed changes of setpoint/gain keys
[world]     kind = "wall"         # "wall" (one straight wall) or "tank" (rectangular)
            length_m = 30.0       # wall: its length; tank: north-south, (0, 200] m
            width_m = 8.0         # tank: east-west, (0, 200] m
            depth_m = 4.0         # floor depth, (0.5, 100] m
            start_wall = "north"  # tank: the wall the vehicle starts beside (north, east, south, west)
            start_along_m = -3.0  # the start along that wall from its centre ({I} y), m
            posts = [[-1.0, 2.0, 0.1]]   # vertical cylinders: NED x, y and radius, m
[modes]     wall_end = "hold"  corner = "turn"  failsafe = "zero"   # core.engine.EngineConfig
            wall_end_lookahead_m = 1.5  min_standoff_m = 1.0  lost_hold_s = 10.0  lost_failsafe_s = 30.0
[run]       corner_settle_s = 40.0   # per-straight metrics start this long after each corner
[contact]   solid = true  hull_radius_m = 0.15  hull_half_axis_m = 0.20   # sim.world, docs/SIMULATOR.md
[scan]      fix = "deskew"  rate_hz = 2.0  servo_half_deg = 10.0   # a Ping360's sector and fix
            # (core.detect.scan.ScanConfig; "beam": per-beam updates, "naive": no de-skew)
[[faults]]  kind = "sonar_blackout"  start_s = 60.0  duration_s = 8.0   # sim.faults (kinds, keys)
            rearm_after_s = 2.0   # optional: the operator re-arms this long after it clears
```

The default world is a straight wall facing north (normal 0 deg) through the origin, 30 m
long, in a 4 m deep tank; the vehicle starts 3 m to the port end of the wall's centre, so at
the paper's start (4 m away, 25 deg off) the wall fills part of the 120 deg fan. A tank is
centred on the origin (:meth:`sim.world.World.tank`); the vehicle starts ``x`` from
``start_wall`` at ``start_along_m`` from its centre, ``psi_deg`` off its normal.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from core.control import (DEFAULT_STANDOFF_M, GAIN_BOUNDS, SETPOINT_BOUNDS, Gains, NominalModel,
                          Setpoint, check_floor, check_reach, check_standoff)
from core.fossen import SONAR_LEVER_ARM, wrap
from sim.world import HULL_HALF_AXIS_M, HULL_RADIUS_M
from core.fields import Rule, as_table, keys_of, parse_table, setting, validate
from core.detect.scan import ScanConfig
from core.limits import SOUND_SPEED
from core.validate import ParameterError, bounded, choice, number

LEVER_X = SONAR_LEVER_ARM[0]  # the sonar ahead of CO, m (its one home: core.fossen)
WALL_HALF_LENGTH_M = 15.0
START_ALONG_WALL_M = -3.0
FLOOR_DEPTH_M = 4.0


class ScenarioError(ValueError):
    """A scenario file is wrong; the message names file, table and key."""


PAPER_CALM = """\
# Paper section III-A: no disturbances.
[run]
duration_s = 120.0
seed = 1
settle_s = 40.0

[setpoint]
x_d = 2.5
psi_d_deg = 0.0
z_d = 0.75
ydot_d = 0.025

[gains]
# kinematic gains as printed in the paper (1/s)
kx = 0.7
kz = 0.5
kpsi = 0.35
# the paper's 0.5, 0.2, 0.5, 0.5 read as normalised thrust (x tau_max 40, 20, 40, 8),
# kv then raised from 4 to 10 N s/m for margin against the 20 % model error (docs/SCENARIOS.md)
ku = 20.0
kv = 10.0
kw = 20.0
kr = 4.0
# integral action, not in the paper (0 turns it off): buoyancy, thrust and damping errors
# would otherwise leave steady depth and along-wall speed errors (docs/SCENARIOS.md "Robustness sweeps")
ki_x = 2.0
ki_y = 2.0
ki_z = 3.0

[initial]
x = 4.0
psi_deg = 25.0
z = 0.2

[model]
error = 0.2

[sonar]
rate_hz = 2.0
"""

PAPER_WAVES = PAPER_CALM.replace("# Paper section III-A: no disturbances.",
                                 "# Paper section III-B: medium-height waves.") + """
[waves]
# the paper gives no direction: 30 deg off the wall normal (off the bow at the setpoint), so
# that the strip loads turn the vehicle by a couple of degrees as the paper's waves did,
# reflected by the concrete wall (docs/VEHICLE.md §5, docs/SIMULATOR.md)
height_m = 0.15
period_s = 1.5
direction_deg = 30.0
reflection = 0.9
"""

# The case, on purpose: one 30 m wall, x_d 3.0 then 2.5 m, ydot_d 0.05 m/s, light waves
# and a 0.03 m/s current; WALL END at about 320 s (seeds 1-3: 319.7-322.2 s), the end 1.44-1.47 m ahead.
WALL_END = PAPER_CALM.replace("# Paper section III-A: no disturbances.",
                              "# The wall ends: x_d 3.0 then 2.5 m, 0.05 m/s along a 30 m wall, light waves, current.") \
    .replace("duration_s = 120.0", "duration_s = 560.0").replace("x_d = 2.5", "x_d = 3.0") \
    .replace("ydot_d = 0.025", "ydot_d = 0.05") + """
[waves]
height_m = 0.05
period_s = 1.5
direction_deg = 0.0

[current]
speed_mps = 0.03
direction_deg = 90.0

[modes]
wall_end = "hold"

[[schedule]]
t_s = 200.0
x_d = 2.5
"""

# Once round a rectangular tank (16 m x 8 m x 4 m), the paper's setpoints and gains, corners
# turned; the start is beside the west wall, 2 m north of its centre, so the first corner
# (with the north wall) comes after the start's settle time.
TANK_CIRCUIT = PAPER_CALM.replace("# Paper section III-A: no disturbances.",
                                  "# Once round a 16 m x 8 m x 4 m tank, turning the corners.") \
    .replace("duration_s = 120.0", "duration_s = 1150.0") \
    .replace("settle_s = 40.0", "settle_s = 40.0\ncorner_settle_s = 40.0") + """
[world]
kind = "tank"
length_m = 16.0
width_m = 8.0
depth_m = 4.0
start_wall = "west"
start_along_m = 2.0

[modes]
corner = "turn"
"""

# Identification manoeuvres for `sonarservo identify` (core.manoeuvre, docs/SCENARIOS.md "Model
# identification"): the runner arms and sends the engine {"op": "ident"} with this [ident]
# plan, and the engine's IDENT mode flies thrust doublets and a sine sweep on each axis in turn,
# open loop but for the depth (held outside the heave block), 40 m from the wall (beyond the sonar's 8 m: no fix ends it), 1.5 m deep in a 6 m
# deep basin so the heave doublets (about 2.5 m down and back) stay clear of the floor. The
# plan takes 485 s; the run ends 5 s after it, back in SEARCHING (station keeping).
IDENT = """\
# Model identification: open-loop thrust steps and sine sweeps on each axis, away from the wall.
[run]
duration_s = 490.0
seed = 1
settle_s = 5.0

[initial]
x = 40.0
psi_deg = 0.0
z = 1.5

[world]
depth_m = 6.0

[model]
error = 0.0

[sonar]
# no wall in reach (IDENT would stop within min_standoff_m + 0.5 m of one); pinged slowly
# to spare the renderer
rate_hz = 0.5

[ident]
axes = ["surge", "sway", "heave", "yaw"]
amplitudes = [0.1, 0.25, 0.5]
step_s = 8.0
rest_s = 6.0
sweep_s = 30.0
sweep_hz = [0.02, 0.4]
sweep_amplitude = 0.3
lead_s = 5.0
"""

# The calibration manoeuvre for `sonarservo calibrate` (tools.calibrate, docs/HARDWARE.md
# "Calibrating in the tank"), flown in water at 1530 m/s read at the head's 1500 (a 2 % range
# scale) with the head mounted 3 deg to starboard of the body x axis, the controller assuming
# neither: it starts held 2.5 m (the measured standoff) square on to the wall, then yaws
# +-20 deg, steps the standoff to 4.0, 2.0, 4.0 and back to 2.5 m, and runs along
# the wall at 0.25 m/s, 10 m each way (the motions that make the range scale and the DVL-to-sonar
# yaw observable).
CALIBRATE = PAPER_CALM.replace("# Paper section III-A: no disturbances.",
                               "# The calibration manoeuvre: yaw sweep, standoff steps, along the wall.") \
    .replace("duration_s = 120.0", "duration_s = 250.0").replace("settle_s = 40.0", "settle_s = 20.0") \
    .replace("ydot_d = 0.025", "ydot_d = 0.0") \
    .replace("x = 4.0\npsi_deg = 25.0\nz = 0.2", "x = 2.5\npsi_deg = 0.0\nz = 0.75") \
    .replace("[sonar]\nrate_hz = 2.0", "[sonar]\nrate_hz = 2.0\nwater_sound_speed = 1530.0\nmount_yaw_deg = 3.0") + """
[[schedule]]
t_s = 20.0
psi_d_deg = 20.0

[[schedule]]
t_s = 40.0
psi_d_deg = -20.0

[[schedule]]
t_s = 60.0
psi_d_deg = 0.0

[[schedule]]
t_s = 80.0
x_d = 4.0

[[schedule]]
t_s = 100.0
x_d = 2.0

[[schedule]]
t_s = 120.0
x_d = 4.0

[[schedule]]
t_s = 140.0
x_d = 2.5

[[schedule]]
t_s = 160.0
ydot_d = 0.25

[[schedule]]
t_s = 200.0
ydot_d = -0.25

[[schedule]]
t_s = 240.0
ydot_d = 0.0
"""

# The BlueROV2 Heavy (sim.params.BLUEROV2_HEAVY_PARAMS, docs/VEHICLE.md) in a 10 m x 6 m x 3 m
# tank with a 0.1 m/s current across it, 2 m from the west wall and 0.75 m deep (the core's
# default z_d): what
# `sonarservo vehicle bluerov2` serves (sim.virtual.bluerov2). The core holds depth and heading
# there (its Ping360 beams are not yet followed: issue 23).
BLUEROV2 = """\
# A BlueROV2 Heavy in a tank with a current.
[run]
duration_s = 120.0
seed = 1
settle_s = 10.0

[setpoint]
x_d = 2.0
psi_d_deg = 0.0
z_d = 0.75
ydot_d = 0.0

[initial]
x = 2.0
psi_deg = 0.0
z = 0.75

[vehicle]
model = "bluerov2-heavy"

[current]
speed_mps = 0.1
direction_deg = 90.0

[world]
kind = "tank"
length_m = 10.0
width_m = 6.0
depth_m = 3.0
start_wall = "west"
start_along_m = 0.0
"""

# What the BlueROV2 built-ins share: the setpoint, the Heavy's gentler gains, the vehicle and
# its model error.
_BLUEROV2_SETPOINT_GAINS = """\
[setpoint]
x_d = 1.5
psi_d_deg = 0.0
z_d = 0.75
ydot_d = 0.1

[gains]
# gentler than the paper's kx 0.7, kz 0.5: the Heavy's 1 cm metacentric height cannot hold its
# pitch against the Munk moment of a fast approach and dive together (a 3.6 m start 0.6 m above
# z_d pitched it past 85 deg in 2.6 s: sim.params BLUEROV2_HEAVY_PARAMS)
kx = 0.4
kz = 0.25
"""
_BLUEROV2_VEHICLE = """\
[vehicle]
model = "bluerov2-heavy"

[model]
error = 0.2
"""

# The BlueROV2 Heavy following a straight wall with its Ping360 (issue 23): calm, x_d 1.5 m,
# 0.1 m/s along the 30 m wall; the core steers the head over a sector about the wall normal
# (core.detect.scan) and fits the de-skewed sweeps (core.engine.scanning).
BLUEROV2_WALL = """\
# A BlueROV2 Heavy follows a straight wall with its scanning sonar (Ping360), calm.
[run]
duration_s = 150.0
seed = 1
settle_s = 50.0

""" + _BLUEROV2_SETPOINT_GAINS + """
[initial]
x = 2.5
psi_deg = 15.0
z = 0.5

""" + _BLUEROV2_VEHICLE + """
[modes]
# the approach at 0.4 m/s at most (eq. 7 bounded: core.control.approach_saturated): a full-speed
# approach (1 m/s) with a dive pitched the Heavy over in 22 of 200 campaign runs
approach_speed_mps = 0.4
# SEARCHING learns a current's force (core.station): a 0.3 m/s current towards the wall
# carried the re-armed Heavy 0.5 m in 5 s against eq. 8 and the position integral alone
current_observer_s = 0.5

[sonar]
kind = "ping360"
"""

# Round a 12 m x 8 m x 3 m tank with the Ping360, the four inner corners turned, 0.1 m/s at 1.5 m.
BLUEROV2_TANK = """\
# A BlueROV2 Heavy once round a 12 m x 8 m tank with its Ping360, turning the corners.
[run]
duration_s = 420.0
seed = 1
settle_s = 40.0
corner_settle_s = 20.0

""" + _BLUEROV2_SETPOINT_GAINS + """
[initial]
x = 2.0
psi_deg = 10.0
z = 0.5

""" + _BLUEROV2_VEHICLE + """
[sonar]
kind = "ping360"

[world]
kind = "tank"
length_m = 12.0
width_m = 8.0
depth_m = 3.0
start_wall = "west"
start_along_m = -2.0

[modes]
approach_speed_mps = 0.4   # as bluerov2-wall: eq. 7 bounded (core.control.approach_saturated)
current_observer_s = 0.5   # as bluerov2-wall: SEARCHING learns a current's force (core.station)
corner = "turn"
"""

BUILTINS = {"paper-calm": PAPER_CALM, "paper-waves": PAPER_WAVES, "wall-end": WALL_END,
            "tank-circuit": TANK_CIRCUIT, "ident": IDENT, "bluerov2": BLUEROV2, "calibrate": CALIBRATE,
            "bluerov2-wall": BLUEROV2_WALL, "bluerov2-tank": BLUEROV2_TANK}
#: the SCENARIO argument's help, every built-in named (the commands' -h)
SCENARIO_HELP = f"built-in name ({', '.join(BUILTINS)}) or a TOML file"
WORLD_KINDS = ("wall", "tank")
START_WALLS = ("north", "east", "south", "west")   # World.tank's wall order
#: [modes] keys -> core.engine.EngineConfig fields
MODE_KEYS = {"wall_end": "wall_end_action", "corner": "corner_action", "failsafe": "failsafe_action",
             "wall_end_lookahead_m": "wall_end_lookahead_m", "min_standoff_m": "min_standoff_m",
             "lost_hold_s": "lost_hold_s", "lost_failsafe_s": "lost_failsafe_s",
             "approach_speed_mps": "approach_speed_mps", "wall_end_seen_s": "wall_end_seen_s",
             "wall_end_clear_s": "wall_end_clear_s", "current_observer_s": "current_observer_s",
             "corner_seen_s": "corner_seen_s", "corner_min_inliers": "corner_min_inliers"}


@dataclass(frozen=True, slots=True)
class WavesTable:
    """``[waves]``: regular Airy waves (absent = calm), docs/SIMULATOR.md."""

    height_m: float = setting(0.15, lo=0.0, lo_open=True, hi=1.0, unit="m", doc="wave height")
    period_s: float = setting(1.5, lo=0.3, hi=30.0, unit="s", doc="wave period")
    direction_deg: float = setting(0.0, lo=-360.0, hi=360.0, unit="deg",
                                   doc="direction travelled, NED (0: towards the start wall)")
    reflection: float = setting(0.0, lo=0.0, hi=1.0, doc="coefficient R of the start wall's "
                                "reflection (docs/VEHICLE.md §5)")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class CurrentTable:
    """``[current]``: a uniform current."""

    speed_mps: float = setting(0.0, lo=0.0, hi=2.0, unit="m/s", doc="current speed")
    direction_deg: float = setting(0.0, lo=-360.0, hi=360.0, unit="deg",
                                   doc="direction it flows towards, NED")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class SonarTable:
    """``[sonar]``: the simulated sonar's ping rate, range and bin (sim.sonar.SonarConfig's
    rate_hz, range_max, bin_m), and the truth the controller does not know: the water's sound
    speed and the head's mounting yaw (``[mount]`` is what it assumes)."""

    kind: str = setting("imaging", choices=("imaging", "ping360"),
                        doc='"imaging": the fan of sim.sonar; "ping360": a scanning head '
                        '(sim.scanning) swept over the sector the core asks for')
    rate_hz: float = setting(2.0, lo=0.1, hi=30.0, unit="Hz", doc="ping rate")
    range_m: float = setting(8.0, lo=1.0, hi=120.0, unit="m", doc="far range")
    bin_m: float = setting(0.02, lo=0.001, hi=0.5, unit="m", doc="range bin")
    water_sound_speed: float | None = setting(None, lo=SOUND_SPEED.lo, hi=SOUND_SPEED.hi,
                                              unit="m/s", shown_default="1500 (the head's)",
                                              doc="true sound speed; the head reads at 1500")
    mount_yaw_deg: float = setting(0.0, lo=-30.0, hi=30.0, unit="deg",
                                   doc="true yaw of the head from body x, clockwise positive")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class ContactTable:
    """``[contact]``: the hull's contact with walls and floor (sim.world, docs/SIMULATOR.md)."""

    solid: bool = setting(True, doc="walls and floor push back; false: the hull passes through")
    hull_radius_m: float = setting(HULL_RADIUS_M, lo=0.0, lo_open=True, hi=2.0, unit="m",
                                   doc="radius of the hull's contact stations")
    hull_half_axis_m: float = setting(HULL_HALF_AXIS_M, lo=0.0, hi=5.0, unit="m",
                                      doc="half the distance between its end stations")

    def __post_init__(self) -> None:
        validate(self)


def _file_name(key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ParameterError(f"{key}: {value!r} must be a file name (a string)")
    return value


@dataclass(frozen=True, slots=True)
class ModelTable:
    """``[model]``: the controller's model."""

    error: float = setting(0.2, lo=0.0, hi=0.9, doc="relative error of every term of the "
                           "controller's model, sign drawn per term from the seed")
    params: str | None = setting(None, check=_file_name, allowed="a file name",
                                 doc="the model from this file (sonarservo identify; relative "
                                 "to the scenario file); the error then applied to it")

    def __post_init__(self) -> None:
        validate(self)


def _settle_before_the_end(obj: Any, key: Any) -> None:
    if obj.settle_s is not None and obj.settle_s >= obj.duration_s:
        raise ParameterError(f"{key('settle_s')}: {obj.settle_s:g} s must be less than "
                             f"duration_s {obj.duration_s:g} s")


#: the default of ``settle_s`` and ``corner_settle_s``: 40 s, at most a third of the run
SETTLE_DEFAULT_S = 40.0


@dataclass(frozen=True, slots=True)
class RunTable:
    """``[run]``: how long, the seed, and when the metrics start."""

    duration_s: float = setting(120.0, lo=0.0, lo_open=True, hi=36000.0, unit="s",
                                doc="simulated seconds")
    seed: int = setting(1, lo=0, doc="the seed of every random draw of the run (sensor noise, "
                        "outliers, the model error's signs); `sonarservo run --seed` overrides it")
    settle_s: float | None = setting(None, lo=0.0, hi="duration_s", unit="s",
                                     shown_default="40, at most duration_s / 3",
                                     doc="the metrics start then (less than duration_s)")
    corner_settle_s: float | None = setting(None, lo=0.0, hi="duration_s", unit="s",
                                            shown_default="40, at most duration_s / 3",
                                            doc="a tank's per-straight metrics start this long "
                                            "after each corner")

    def __post_init__(self) -> None:
        validate(self, (RUN_RULE,))
        for name in ("settle_s", "corner_settle_s"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, min(SETTLE_DEFAULT_S, self.duration_s / 3.0))


RUN_RULE = Rule("settle before the end", "settle_s is less than duration_s", _settle_before_the_end)


@dataclass(frozen=True, slots=True)
class InitialTable:
    """``[initial]``: the vehicle's start, relative to the start wall."""

    x: float = setting(4.0, lo=0.3, hi=50.0, unit="m", doc="sonar-to-wall distance at t = 0")
    psi_deg: float = setting(25.0, lo=-80.0, hi=80.0, unit="deg",
                             doc="wall-relative yaw at t = 0 (the file's degrees, kept so)")
    z: float = setting(0.2, check=number, allowed="[0, `[world] depth_m` - 0.3] m",
                       doc="depth of CO at t = 0, m (checked against the floor once "
                       "`[world]` is read)")

    def __post_init__(self) -> None:
        validate(self)


#: the tables declared with core.fields
DECLARED = {"run": RunTable, "initial": InitialTable, "waves": WavesTable,
            "current": CurrentTable, "sonar": SonarTable, "contact": ContactTable,
            "model": ModelTable, "scan": ScanConfig}


@dataclass(frozen=True, slots=True)
class ScheduleItem:
    """A timed change: at ``t_s`` apply ``values`` (setpoint/gain keys, operator units)."""

    t_s: float
    values: dict


@dataclass(frozen=True, slots=True)
class Scenario:
    """A parsed, validated scenario (see the module docstring for meanings and units)."""

    name: str
    source: str
    duration_s: float = 120.0
    seed: int = 1
    settle_s: float = 40.0
    setpoint: Setpoint = field(default_factory=Setpoint)
    gains: Gains = field(default_factory=Gains)
    x0: float = 4.0
    psi0_deg: float = 25.0
    z0: float = 0.2
    model_error: float = 0.2
    waves: dict | None = None
    current: dict | None = None
    sonar: dict = field(default_factory=lambda: {"rate_hz": 2.0, "range_m": 8.0, "bin_m": 0.02})
    vehicle: dict = field(default_factory=dict)
    schedule: tuple[ScheduleItem, ...] = ()
    world: dict = field(default_factory=lambda: {"kind": "wall", "length_m": 2 * WALL_HALF_LENGTH_M,
                                                 "depth_m": FLOOR_DEPTH_M, "posts": ()})
    modes: dict = field(default_factory=dict)
    corner_settle_s: float = 40.0
    contact: dict = field(default_factory=dict)
    faults: tuple = ()
    #: the controller's model parameters from ``[model] params`` (core.model_file), or None
    model_params: dict | None = None
    #: the identification manoeuvre (``[ident]``, :class:`core.manoeuvre.IdentPlan`) the runner
    #: starts the engine's IDENT with, or None
    ident: Any = None
    #: a scanning sonar's sector and fix (``[scan]``, :class:`core.detect.scan.ScanConfig`), or None
    scan: Any = None
    #: what the controller assumes of the water and the head (``[mount]``,
    #: :class:`core.mount.MountConfig`), or None (its defaults)
    mount: Any = None


_TABLES = {
    "run": {d.edge for d in keys_of(DECLARED["run"])},
    "setpoint": set(SETPOINT_BOUNDS),
    "gains": set(GAIN_BOUNDS),
    "initial": {d.edge for d in keys_of(DECLARED["initial"])},
    "model": {d.edge for d in keys_of(DECLARED["model"])},
    "waves": {d.edge for d in keys_of(DECLARED["waves"])},
    "current": {d.edge for d in keys_of(DECLARED["current"])},
    "sonar": {d.edge for d in keys_of(DECLARED["sonar"])},
    "vehicle": None,  # checked against sim.params
    "schedule": None,
    "world": {"kind", "length_m", "width_m", "depth_m", "start_wall", "start_along_m", "posts"},
    "modes": set(MODE_KEYS),
    "contact": {d.edge for d in keys_of(DECLARED["contact"])},
    "faults": None,
    "ident": None,  # checked by core.manoeuvre.parse_ident
    "mount": None,  # checked by core.mount.parse_mount
    "scan": {d.edge for d in keys_of(DECLARED["scan"])},
}


def _err(src: str, table: str, key: str | None, msg: str) -> ScenarioError:
    where = f"[{table}]" + (f" {key}" if key else "")
    return ScenarioError(f"{src}: {where}: {msg}")


def _located(src: str, table: str, exc: ValueError) -> ScenarioError:
    """A validator's error (``key: why``, :mod:`core.validate`) with the file and table."""
    return ScenarioError(f"{src}: [{table}] {exc}")


def _num(src: str, table: str, key: str, v: Any, lo: float, hi: float, lo_open: bool = False,
         unit: str = "") -> float:
    try:
        return bounded(key, v, lo, hi, lo_open, unit)
    except ValueError as exc:
        raise _located(src, table, exc) from None


def _table(src: str, table: str, data: dict) -> Any:
    """A declared table (:data:`DECLARED`), its defaults for what is left out; errors
    ``src: [table] key: why``."""
    return parse_table(DECLARED[table], data.get(table, {}), src, table, error=ScenarioError)


def parse_scenario(text: str, name: str, source: str) -> Scenario:
    """Parse and validate scenario TOML text (``source`` names it in errors)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    return scenario_from_tables(data, name, source)


def scenario_from_tables(data: dict, name: str, source: str) -> Scenario:
    """Validate a scenario file's tables as :func:`tomllib.loads` read them (``data``, left
    unchanged): :func:`parse_scenario` after its text is read, for a caller that reads the
    same tables itself (a campaign run's row: the text read once)."""
    for table, body in data.items():
        if table not in _TABLES:
            raise _err(source, table, None, f"unknown table; known: {', '.join(sorted(_TABLES))}")
        if table in ("schedule", "faults"):
            if not isinstance(body, list):
                raise _err(source, table, None, f"must be an array of tables ([[{table}]])")
            continue
        if not isinstance(body, dict):
            raise _err(source, table, None, "must be a table")
        keys = _TABLES[table]
        if keys is not None:
            for k in body:
                if k not in keys:
                    raise _err(source, table, k, f"unknown key (known: {', '.join(sorted(keys))})")
    kw: dict[str, Any] = {}
    run = _table(source, "run", data)
    dur = kw["duration_s"] = run.duration_s
    kw["seed"], kw["settle_s"], kw["corner_settle_s"] = run.seed, run.settle_s, run.corner_settle_s
    kw["world"] = _parse_world(source, data.get("world", {}))
    kw["modes"] = _parse_modes(source, data.get("modes", {}))

    sp = Setpoint()
    for k, v in data.get("setpoint", {}).items():
        try:
            sp = sp.with_key(k, number(k, v))
        except ValueError as exc:
            raise _located(source, "setpoint", exc) from None
    try:  # the engine refuses an x_d inside its standoff: say so here, naming the key
        check_standoff(sp.x_d, kw["modes"].get("min_standoff_m", DEFAULT_STANDOFF_M))
    except ValueError as exc:
        raise _located(source, "setpoint", exc) from None
    kw["setpoint"] = sp
    g = Gains()
    for k, v in data.get("gains", {}).items():
        try:
            g = g.replace(**{k: number(k, v)})
        except ValueError as exc:
            raise _located(source, "gains", exc) from None
    kw["gains"] = g

    ini = _table(source, "initial", data)
    kw["x0"], kw["psi0_deg"] = ini.x, ini.psi_deg
    kw["z0"] = _num(source, "initial", "z", ini.z, 0.0, kw["world"]["depth_m"] - 0.3, unit="m")
    kw["model_error"] = _table(source, "model", data).error
    if "params" in data.get("model", {}):
        kw["model_params"] = _model_params(source, data["model"]["params"])
    if "ident" in data:
        from core.manoeuvre import parse_ident
        try:
            kw["ident"] = parse_ident(data["ident"])
        except ValueError as exc:
            raise _located(source, "ident", exc) from None

    if "waves" in data:
        kw["waves"] = as_table(_table(source, "waves", data))
    if "current" in data:
        kw["current"] = as_table(_table(source, "current", data))
    # the simulated truth (water_sound_speed, mount_yaw_deg) only when the file sets it
    kw["sonar"] = {k: v for k, v in as_table(_table(source, "sonar", data)).items()
                   if k in ("rate_hz", "range_m", "bin_m") or k in data.get("sonar", {})
                   and not (k == "kind" and v == "imaging")}
    if "scan" in data:
        kw["scan"] = _table(source, "scan", data)
    # the core refuses an x_d beyond the imaging sonar's reach: say so here, naming the key
    reach_m = math.inf if data.get("sonar", {}).get("kind") == "ping360" else kw["sonar"]["range_m"]
    # ... and a z_d the floor leaves no room for (core.control.check_floor)
    floor_m = kw["world"]["depth_m"]
    try:
        check_reach(sp.x_d, reach_m, "[sonar] range_m")
        check_floor(sp.z_d, floor_m, "[world] depth_m")
    except ValueError as exc:
        raise _located(source, "setpoint", exc) from None
    if "mount" in data:
        from core.mount import parse_mount
        base = None if source.startswith("built-in") else Path(source).parent
        kw["mount"] = parse_mount(data["mount"], source, base, error=ScenarioError)
    if "vehicle" in data:
        from sim.params import make_params
        try:
            make_params(dict(data["vehicle"]))
        except ValueError as exc:
            raise _located(source, "vehicle", exc) from None
        kw["vehicle"] = dict(data["vehicle"])
    items = []
    for i, item in enumerate(data.get("schedule", [])):
        tbl = f"schedule #{i + 1}"
        if not isinstance(item, dict):
            raise _err(source, tbl, None, "must be a table")
        if "t_s" not in item:
            raise _err(source, tbl, "t_s", "missing (time of the change, s)")
        t_s = _num(source, tbl, "t_s", item["t_s"], 0.0, dur, unit="s")
        vals = {k: v for k, v in item.items() if k != "t_s"}
        if not vals:
            raise _err(source, tbl, None, "changes nothing (give setpoint or gain keys)")
        sp2, g2 = sp, g
        for k, v in vals.items():
            try:
                if k in SETPOINT_BOUNDS:
                    sp2 = sp2.with_key(k, number(k, v))
                elif k in GAIN_BOUNDS:
                    g2 = g2.replace(**{k: number(k, v)})
                else:
                    known = ", ".join(list(SETPOINT_BOUNDS) + list(GAIN_BOUNDS))
                    raise ValueError(f"{k}: unknown key; known: t_s, {known}")
                if k == "x_d":
                    check_reach(sp2.x_d, reach_m, "[sonar] range_m")
                if k == "z_d":
                    check_floor(sp2.z_d, floor_m, "[world] depth_m")
            except ValueError as exc:
                raise _located(source, tbl, exc) from None
        items.append(ScheduleItem(t_s, vals))
    kw["schedule"] = tuple(sorted(items, key=lambda it: it.t_s))
    from sim.faults import parse_faults
    try:
        kw["faults"] = parse_faults(data.get("faults", []), dur)
    except ValueError as exc:  # "faults #i: key: why" -> "[faults #i] key: why"
        where, _, why = str(exc).partition(": ")
        raise ScenarioError(f"{source}: [{where}] {why}") from None
    contact = _table(source, "contact", data)   # only the keys given: the simulator's defaults
    contact = {k: getattr(contact, k) for k in data.get("contact", {})}
    kw["contact"] = contact
    return Scenario(name=name, source=source, **kw)


def _model_params(source: str, value: Any) -> dict:
    """``[model] params``: the parameter file (relative to the scenario file), read by
    :func:`core.model_file.load_params_file` and checked as a vehicle parameter set
    (:func:`sim.params.make_params`)."""
    from core.model_file import load_params_file
    from sim.params import make_params
    if not isinstance(value, str) or not value:
        raise _err(source, "model", "params", f"{value!r} must be a file name (a string)")
    p = Path(value)
    if not p.is_absolute() and not source.startswith("built-in"):
        p = Path(source).parent / p
    try:
        params = load_params_file(p)
        make_params(params)
    except ValueError as exc:
        raise _err(source, "model", "params", str(exc)) from None
    return params


def _parse_world(source: str, w: dict) -> dict:
    """The [world] table, validated (module docstring)."""
    def txt(key: str, default: str, options: tuple) -> str:
        try:
            return choice(key, w.get(key, default), options)
        except ValueError as exc:
            raise _located(source, "world", exc) from None
    kind = txt("kind", "wall", WORLD_KINDS)
    out: dict = {"kind": kind}
    if kind == "wall":
        for k in ("width_m", "start_wall", "start_along_m"):
            if k in w:
                raise _err(source, "world", k, 'only for kind = "tank"')
        out["length_m"] = _num(source, "world", "length_m", w.get("length_m", 2 * WALL_HALF_LENGTH_M),
                               0.0, 1000.0, True, "m")
    else:
        out["length_m"] = _num(source, "world", "length_m", w.get("length_m", 16.0), 0.0, 200.0, True, "m")
        out["width_m"] = _num(source, "world", "width_m", w.get("width_m", 8.0), 0.0, 200.0, True, "m")
        out["start_wall"] = txt("start_wall", "north", START_WALLS)
        out["start_along_m"] = _num(source, "world", "start_along_m", w.get("start_along_m", 0.0),
                                    -100.0, 100.0, unit="m")
    out["depth_m"] = _num(source, "world", "depth_m", w.get("depth_m", FLOOR_DEPTH_M), 0.5, 100.0, True, "m")
    posts = w.get("posts", [])
    if not isinstance(posts, list):
        raise _err(source, "world", "posts", "must be an array of [x, y, radius] arrays (m)")
    parsed = []
    for i, post in enumerate(posts):
        if not (isinstance(post, list) and len(post) == 3):
            raise _err(source, "world", "posts", f"post #{i + 1}: expected [x, y, radius] (m), got {post!r}")
        x = _num(source, "world", f"posts #{i + 1} x", post[0], -1000.0, 1000.0, unit="m")
        y = _num(source, "world", f"posts #{i + 1} y", post[1], -1000.0, 1000.0, unit="m")
        r = _num(source, "world", f"posts #{i + 1} radius", post[2], 0.0, 10.0, True, "m")
        parsed.append((x, y, r))
    out["posts"] = tuple(parsed)
    return out


#: [modes] tables the engine's validators passed, each as (key, type, value) items: a
#: process parsing many scenarios of one [modes] (a campaign's runs) builds the check's
#: EngineConfig once, not once a run besides the run's own (:func:`build`)
_MODES_PASSED: set[tuple] = set()


def _parse_modes(source: str, m: dict) -> dict:
    """The [modes] table as core.engine.EngineConfig keyword arguments; the engine's own
    validators judge them (core.validate), the error names the table and key. A table the
    validators passed before (:data:`_MODES_PASSED`: the same keys, values and their types)
    is not judged again."""
    from core.engine import EngineConfig
    out = {MODE_KEYS[k]: v for k, v in m.items()}
    seen = tuple((k, type(v), v) for k, v in m.items())
    try:
        if seen in _MODES_PASSED:
            return out
    except TypeError:       # an unhashable value (an array): judged below, and refused there
        seen = None
    try:
        EngineConfig(**out)
    except ValueError as exc:
        inv = {v: k for k, v in MODE_KEYS.items()}
        msg = str(exc)
        for field_name, key in inv.items():
            if msg.startswith(field_name + ":"):
                msg = key + msg[len(field_name):]
        raise ScenarioError(f"{source}: [modes] {msg}") from None
    if seen is not None and len(_MODES_PASSED) < 64:
        _MODES_PASSED.add(seen)
    return out


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (``paper-calm``, ``paper-waves``) or a TOML file."""
    key = str(name_or_path)
    if key in BUILTINS:
        return parse_scenario(BUILTINS[key], key, f"built-in {key}")
    p = Path(key)
    if not p.is_file():
        raise ScenarioError(f"{key}: no such scenario file (built-ins: {', '.join(BUILTINS)})")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{key}: cannot read: {exc}") from None
    return parse_scenario(text, p.stem, str(p))


def scenario_wall(sc: Scenario | None = None):
    """The wall the scenario's vehicle starts beside: by default (a single wall) normal
    north through the origin, 30 m long; in a tank its ``start_wall``."""
    from sim.world import Wall
    if sc is None or sc.world["kind"] == "wall":
        length = 2 * WALL_HALF_LENGTH_M if sc is None else sc.world["length_m"]
        return Wall((0.0, 0.0), 0.0, length / 2.0)
    return scenario_world(sc).walls[START_WALLS.index(sc.world["start_wall"])]


def scenario_world(sc: Scenario, current=None, waves=None):
    """The scenario's :class:`sim.world.World` (walls, floor, posts; current and waves given)."""
    from sim.world import Current, Post, World
    w = sc.world
    posts = tuple(Post((x, y), r) for x, y, r in w.get("posts", ()))
    current = current if current is not None else Current()
    if w["kind"] == "tank":
        return replace(World.tank(w["length_m"], w["width_m"], w["depth_m"], waves=waves,
                                  current=current), posts=posts)
    return World((scenario_wall(sc),), w["depth_m"], current, waves, posts)


def initial_pose(sc: Scenario) -> np.ndarray:
    """NED pose of CO (6,) such that the sonar is ``sc.x0`` from the start wall at ``psi0``
    (a tank: ``start_along_m`` from the start wall's centre)."""
    if sc.world["kind"] == "tank":
        wall = scenario_wall(sc)
        psi = math.radians(wall.normal_deg + sc.psi0_deg)
        sonar = (np.asarray(wall.point) - sc.x0 * wall.n + sc.world["start_along_m"] * wall.along)
        n = sonar[0] - LEVER_X * math.cos(psi)
        e = sonar[1] - LEVER_X * math.sin(psi)
        return np.array([n, e, sc.z0, 0.0, 0.0, wrap(psi)])
    psi = math.radians(sc.psi0_deg)
    # wall: normal north through the origin; the water side is x < 0
    n = -sc.x0 - LEVER_X * math.cos(psi)
    e = START_ALONG_WALL_M - LEVER_X * math.sin(psi)
    return np.array([n, e, sc.z0, 0.0, 0.0, psi])


def build(sc: Scenario, seed: int | None = None, fidelity: str = "image"):
    """Build the simulated run; ``fidelity`` the sonar's (:data:`sim.fidelity.FIDELITIES`:
    "image" renders frames, "fix" draws the detector's results without images).

    Returns
    -------
    (Simulator, SimLink, EngineConfig)
        Randomness: ``SeedSequence(seed)`` spawns two children, the first for the nominal
        model's error signs, the second seeds the simulator (sensors, sonar, waves).
    """
    from core.detect import DetectorConfig
    from core.engine import EngineConfig
    from sim.link import SimLink
    from sim.params import make_params
    from sim.simulator import Simulator
    from sim.world import Current

    seed = sc.seed if seed is None else int(seed)
    ss_model, ss_sim = np.random.SeedSequence(seed).spawn(2)
    params = make_params(sc.vehicle)
    waves = None
    if sc.waves is not None:
        from sim.waves import RegularWave
        waves = RegularWave(sc.waves["height_m"], sc.waves["period_s"], sc.waves["direction_deg"])
        if sc.waves.get("reflection", 0.0) > 0.0:
            from sim.waves import ReflectedSea
            waves = ReflectedSea(waves, scenario_wall(sc), sc.waves["reflection"])
    current = Current(sc.current["speed_mps"], sc.current["direction_deg"]) if sc.current else Current()
    world = scenario_world(sc, current, waves)
    sim_seed = int(ss_sim.generate_state(1)[0])
    sonar_cfg = {"rate_hz": sc.sonar["rate_hz"], "range_max": sc.sonar["range_m"], "bin_m": sc.sonar["bin_m"]}
    for k in ("water_sound_speed", "mount_yaw_deg"):   # the truth, given only when set
        if sc.sonar.get(k) is not None:
            sonar_cfg[k] = sc.sonar[k]
    scanning = sc.sonar.get("kind") == "ping360"
    if scanning and fidelity == "fix":
        raise ScenarioError(f"{sc.name}: --fidelity fix models an imaging sonar's fixes; this "
                            "scenario's sonar is a scanning Ping360 ([sonar] kind = \"ping360\"), "
                            "which is simulated beam by beam: run it at --fidelity image")
    simulator = Simulator(params, world, initial_pose(sc), np.zeros(6), sim_seed,
                          sonar_config=False if scanning else sonar_cfg, fidelity=fidelity,
                          **sc.contact)
    if scanning:   # a Ping360 (sim.scanning) on the sonar's random stream, in place of the fan
        from sim.scanning import ScanningSonar
        simulator.scanner = ScanningSonar(simulator.rng("sonar"),
                                          speed_of_sound=sc.sonar.get("water_sound_speed") or 1500.0,
                                          mount_yaw=math.radians(sc.sonar.get("mount_yaw_deg", 0.0)))
    injector = None
    if sc.faults:
        from sim.faults import FaultInjector
        injector = FaultInjector(sc.faults, simulator.rng("outliers"))
    link = SimLink(simulator, faults=injector)
    if any(f.kind == "heartbeat_loss" for f in sc.faults):   # (its link reads the fault)
        from sim.link import HeartbeatLossLink
        link = HeartbeatLossLink(simulator, faults=injector)
    # the controller knows the reference set only, or the set given by [model] params
    base = {"model": sc.vehicle["model"]} if "model" in sc.vehicle else None  # a named vehicle's own set
    nominal = NominalModel.from_params(make_params(sc.model_params if sc.model_params is not None else base))
    if sc.model_error > 0:
        nominal = nominal.perturbed(sc.model_error, np.random.default_rng(ss_model))
    # the core knows the imaging sonar's range as set (a link file's sonar too): x_d bounded
    # by it (core.control.check_reach); a scanning head's range is the sector's it asks for
    reach = {} if scanning else {"sonar_range_m": float(sc.sonar["range_m"])}
    # ... and the floor as the scenario states it: z_d bounded by it, the depth law held
    # above it (core.control.check_floor; the DVL's altitude too, once it is taken)
    cfg = EngineConfig(setpoint=sc.setpoint, gains=sc.gains, model=nominal,
                       detector=DetectorConfig(min_range_m=0.8), **sc.modes, **reach,
                       floor_depth_m=float(sc.world["depth_m"]),
                       # (the simulated DVL's rated range: an altitude beyond it is no floor)
                       dvl_max_altitude_m=float(simulator.sensors.config.dvl_max_altitude),
                       **({"ident": sc.ident} if sc.ident is not None else {}),
                       **({"mount": sc.mount} if sc.mount is not None else {}),
                       **({"scan": sc.scan} if sc.scan is not None else {}))
    return simulator, link, cfg
