"""The lockstep driver (core/clock.py ``run_lockstep``): whole periods, the per-tick callback,
and a tick that raises leaving no thrust in force. paper-calm with a 0.1 m/s current across
the wall (the disturbance), armed."""
from __future__ import annotations

import pytest

from core.clock import run_lockstep
from core.engine import Engine
from helpers import armed_in_a_current


def test_lockstep_runs_whole_periods_each_followed_by_on_tick():
    link, eng, _ = armed_in_a_current(Engine, "lockstep")
    seen = []
    n = run_lockstep(eng, link, 1.5, on_tick=lambda e: seen.append((e.t, link.now())))
    assert n == 75 and len(seen) == 75
    # the callback comes after each tick, at the tick's time (the simulator one period on)
    assert [round(t, 6) for t, _ in seen] == [round(0.02 * k, 6) for k in range(1, 76)]
    assert all(t == now for t, now in seen)
    assert run_lockstep(eng, link, 0.0) == 0 and eng.t == pytest.approx(1.5)
    with pytest.raises(ValueError, match="duration"):
        run_lockstep(eng, link, -1.0)


class Breaks(Engine):
    """An engine whose tick raises at 3 s (a bug in the loop), after sending its thrust."""

    def tick(self):
        tau = super().tick()
        if self.t >= 3.0:
            raise RuntimeError("engine broke")
        return tau


def test_lockstep_tick_that_raises_leaves_zero_thrust_and_the_vehicle_disarmed():
    link, eng, _ = armed_in_a_current(Breaks, "breaks")
    with pytest.raises(RuntimeError, match="engine broke"):
        run_lockstep(eng, link, 10.0)
    assert eng.t == pytest.approx(3.0)
    assert any(eng.tau != 0.0)                     # the last tick's command was thrust ...
    assert link.sim.tau_command.tolist() == [0.0] * 4          # ... which no longer stands
    assert not link.armed
