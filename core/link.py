"""The link interface between the core and a vehicle, simulated or real.

The core cannot tell a :class:`~sim.link.SimLink` from a hardware link except by timing: both
deliver timestamped samples and take thrust commands.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from core.messages import LinkHealth, Sample


@runtime_checkable
class Link(Protocol):
    """What the engine needs from a vehicle.

    ``poll`` returns every sample that has arrived since the previous call, oldest first,
    each stamped with its measurement time. ``send_tau`` takes X, Y, Z, N (N, N m); a
    disarmed link must apply zero thrust whatever it is sent. ``arm``/``disarm`` ask the
    autopilot (or the simulated thrusters) to change state; the engine treats the link's
    reported state as the truth.

    Optional (a link without them has no faults, and no arm of its own to tell apart; the
    simulator's): ``fault``, while ``armed`` is False but the vehicle is armed still (the
    autopilot's heartbeat lost: no news is no disarm; its flight mode switched), ``(reason,
    lasted_s)``, else None -- the engine holds neutral thrust through it, keeps its operator's
    arm and resumes when it clears while the faults add up to ``LINK_FAULT_RESUME_S`` or less
    within ``LINK_FAULT_WINDOW_S`` (core.engine.config); ``takes_commands``, True during a
    fault while there is evidence that the vehicle still takes the core's thrust (the
    autopilot's heartbeat lost but its other messages, its ATTITUDE, arriving fresh: a one-way
    loss, which leaves ArduSub armed and obeying MANUAL_CONTROL) -- the engine then keeps clear
    of the wall on the sonar through the fault (core.engine.ladder ``link_fault_keeps_clear``),
    and the link must pass the thrust it is sent then though ``armed`` is False; and
    ``armed_by_core``, True while the vehicle's arm is the one this core asked for (a later
    armed heartbeat is then not "another station's").
    """

    def now(self) -> float:
        """Current time on the link's clock, s."""

    def poll(self) -> list[Sample]:
        """The samples received since the last poll, in the order they came.

        Returns
        -------
        list of Sample
            a new list each call, the caller's own: the link neither keeps, empties nor
            refills it afterwards, and the samples in it (frozen) are never rewritten. The
            recorder's tap keeps the list by reference until its next hand-over (some
            ``HAND_OVER_TICKS`` ticks later; core/recording/process.py), relying on this.
        """
        ...

    def send_tau(self, tau: np.ndarray) -> None:
        ...

    def arm(self) -> None:
        ...

    def disarm(self) -> None:
        ...

    @property
    def armed(self) -> bool:
        ...

    def health(self) -> dict[str, LinkHealth]:
        ...

    def close(self) -> None:
        ...


def make_safe(link: Link) -> None:
    """Zero thrust, then disarm; never raises (every exit path of a loop calls it, and a
    failing link must not stop the other step or hide the error being handled)."""
    try:
        link.send_tau(np.zeros(4))
    except Exception:
        pass
    try:
        link.disarm()
    except Exception:
        pass
