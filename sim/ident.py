"""The identification manoeuvre: open-loop thrust steps and sine sweeps on each actuated axis.

A scenario's ``[ident]`` table (:mod:`sim.scenario`, the built-in ``ident``) makes the run an
identification trial for ``sonarservo identify`` (:mod:`core.identify`): while the engine is
armed and has no wall (SEARCHING: the vehicle starts far from it), :class:`IdentLink` sends
the scripted thrust of :func:`ident_thrust` instead of the engine's station-keeping, and
drops the sonar frames (no stray fix can end the search), and records each command it sends (recorder kind ``thrust``: ``/sonarservo/journal/thrust`` in
an MCAP recording), because that, not the engine's tick, is what the thrusters were given.
Any other mode (DISARMED, FAILSAFE) passes the engine's own command through: disarmed is
zero thrust, a failsafe is the engine's.

The sequence, axis after axis in ``axes`` order (surge, sway, heave, yaw by default): after
``lead_s`` of zero thrust, for each amplitude ``a`` of ``amplitudes`` (fractions of the axis'
``tau_max``) a doublet ``+a`` for ``step_s``, zero for ``rest_s``, ``-a`` for ``step_s``,
zero for ``rest_s``; then a linear chirp ``sweep_amplitude sin(2 pi (f0 t + (f1 - f0) t^2 /
(2 T)))`` over ``T = sweep_s`` from ``f0`` to ``f1`` (``sweep_hz``), then ``rest_s`` of zero.
The doublets return the vehicle close to where they began (docs/SCENARIOS.md "Model
identification" gives the excursions a tank must allow).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.messages import SonarFrame
from core.validate import bounded

#: actuated axis name -> index into tau (X, Y, Z, N)
AXES = {"surge": 0, "sway": 1, "heave": 2, "yaw": 3}

#: [ident] keys and their defaults (SI; amplitudes as fractions of tau_max)
IDENT_DEFAULTS: dict[str, Any] = {
    "axes": ("surge", "sway", "heave", "yaw"),
    "amplitudes": (0.1, 0.25, 0.5),
    "step_s": 8.0,
    "rest_s": 6.0,
    "sweep_s": 30.0,
    "sweep_hz": (0.02, 0.4),
    "sweep_amplitude": 0.3,
    "lead_s": 5.0,
}


@dataclass(frozen=True, slots=True)
class IdentPlan:
    """A validated ``[ident]`` table (see the module docstring for the meaning of each field)."""

    axes: tuple[str, ...] = IDENT_DEFAULTS["axes"]
    amplitudes: tuple[float, ...] = IDENT_DEFAULTS["amplitudes"]
    step_s: float = IDENT_DEFAULTS["step_s"]
    rest_s: float = IDENT_DEFAULTS["rest_s"]
    sweep_s: float = IDENT_DEFAULTS["sweep_s"]
    sweep_hz: tuple[float, float] = IDENT_DEFAULTS["sweep_hz"]
    sweep_amplitude: float = IDENT_DEFAULTS["sweep_amplitude"]
    lead_s: float = IDENT_DEFAULTS["lead_s"]

    @property
    def axis_s(self) -> float:
        """Length of one axis' block, s."""
        return len(self.amplitudes) * 2.0 * (self.step_s + self.rest_s) + self.sweep_s + self.rest_s

    @property
    def duration_s(self) -> float:
        """Length of the whole sequence, s."""
        return self.lead_s + len(self.axes) * self.axis_s


def parse_ident(table: dict) -> IdentPlan:
    """The ``[ident]`` table as an :class:`IdentPlan`.

    Raises
    ------
    ValueError
        ``key: why`` for an unknown key or a bad value (:mod:`core.validate` style).
    """
    for k in table:
        if k not in IDENT_DEFAULTS:
            raise ValueError(f"{k}: unknown key; known: {', '.join(IDENT_DEFAULTS)}")
    axes = table.get("axes", IDENT_DEFAULTS["axes"])
    if (not isinstance(axes, (list, tuple)) or not axes
            or any(a not in AXES for a in axes) or len(set(axes)) != len(axes)):
        raise ValueError(f"axes: {axes!r} must be a non-empty list of distinct axes from "
                         f"{', '.join(AXES)}")
    amps = table.get("amplitudes", IDENT_DEFAULTS["amplitudes"])
    if not isinstance(amps, (list, tuple)) or not amps:
        raise ValueError(f"amplitudes: {amps!r} must be a non-empty list of fractions of tau_max")
    amps = tuple(bounded(f"amplitudes[{i}]", a, 0.0, 1.0, True) for i, a in enumerate(amps))
    hz = table.get("sweep_hz", IDENT_DEFAULTS["sweep_hz"])
    if not isinstance(hz, (list, tuple)) or len(hz) != 2:
        raise ValueError(f"sweep_hz: {hz!r} must be [f0, f1], Hz")
    f0 = bounded("sweep_hz[0]", hz[0], 0.0, 5.0, unit="Hz")
    f1 = bounded("sweep_hz[1]", hz[1], f0, 5.0, unit="Hz")
    return IdentPlan(
        axes=tuple(axes), amplitudes=amps,
        step_s=bounded("step_s", table.get("step_s", IDENT_DEFAULTS["step_s"]), 0.0, 600.0, True, "s"),
        rest_s=bounded("rest_s", table.get("rest_s", IDENT_DEFAULTS["rest_s"]), 0.0, 600.0, unit="s"),
        sweep_s=bounded("sweep_s", table.get("sweep_s", IDENT_DEFAULTS["sweep_s"]), 0.0, 3600.0, unit="s"),
        sweep_hz=(f0, f1),
        sweep_amplitude=bounded("sweep_amplitude", table.get("sweep_amplitude", IDENT_DEFAULTS["sweep_amplitude"]),
                                0.0, 1.0),
        lead_s=bounded("lead_s", table.get("lead_s", IDENT_DEFAULTS["lead_s"]), 0.0, 600.0, unit="s"),
    )


def ident_thrust(plan: IdentPlan, t: float, tau_max: np.ndarray) -> np.ndarray:
    """The scripted thrust at ``t`` seconds after arming.

    Parameters
    ----------
    plan : IdentPlan
    t : float
        Time since arming, s.
    tau_max : ndarray, shape (4,)
        Actuator limits X, Y, Z (N), N (N m).

    Returns
    -------
    ndarray, shape (4,)
        [X, Y, Z, N]; zero before ``lead_s`` and after the sequence.
    """
    tau = np.zeros(4)
    s = t - plan.lead_s
    if s < 0.0 or s >= len(plan.axes) * plan.axis_s:
        return tau
    block = int(s // plan.axis_s)
    i = AXES[plan.axes[block]]
    s -= block * plan.axis_s
    doublet = 2.0 * (plan.step_s + plan.rest_s)
    if s < len(plan.amplitudes) * doublet:
        a = plan.amplitudes[int(s // doublet)]
        s %= doublet
        if s < plan.step_s:
            tau[i] = a * tau_max[i]
        elif plan.step_s + plan.rest_s <= s < 2.0 * plan.step_s + plan.rest_s:
            tau[i] = -a * tau_max[i]
        return tau
    s -= len(plan.amplitudes) * doublet
    if s < plan.sweep_s:
        f0, f1 = plan.sweep_hz
        phase = 2.0 * math.pi * (f0 * s + (f1 - f0) * s * s / (2.0 * plan.sweep_s))
        tau[i] = plan.sweep_amplitude * tau_max[i] * math.sin(phase)
    return tau


class IdentLink:
    """A link that flies :func:`ident_thrust` while the engine searches (module docstring).

    Parameters
    ----------
    link : Link
        The simulator's (or any) link; everything but ``send_tau`` is its own.
    plan : IdentPlan
    tau_max : array_like, shape (4,)
        The actuator limits the amplitudes are fractions of, N and N m.
    recorder : object with ``write(kind, t, payload)`` or None
        Gets a ``thrust`` record ({"tau": [X, Y, Z, N], "source"}) for every command sent.
    """

    def __init__(self, link: Any, plan: IdentPlan, tau_max: Any, recorder: Any = None) -> None:
        self._link = link
        self.plan = plan
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.recorder = recorder
        self.engine: Any = None   # set by the runner: the script flies only while it SEARCHes
        self._t0: float | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)

    @property
    def armed(self) -> bool:
        return self._link.armed

    def poll(self) -> list:
        """The link's samples without its sonar frames: the trial flies away from any wall, and
        a stray fix (clutter read as a wall) would take the engine out of SEARCHING."""
        return [s for s in self._link.poll() if type(s) is not SonarFrame]

    def arm(self) -> None:
        self._link.arm()
        self._t0 = float(self._link.now())

    def send_tau(self, tau: Any) -> None:
        t = float(self._link.now())
        mode = getattr(self.engine, "mode", None)
        if self._link.armed and self._t0 is not None and mode == "SEARCHING":
            tau, source = ident_thrust(self.plan, t - self._t0, self.tau_max), "ident"
        else:
            tau, source = np.asarray(tau, dtype=float), "engine"
        self._link.send_tau(tau)
        if self.recorder is not None:
            self.recorder.write("thrust", t, {"tau": [float(v) for v in tau], "source": source})
