"""The saturation alert (core.engine.watchdog): a warning once the thrust has been saturated
for ``saturation_alert_s``, not again while it stays saturated, again after it cleared."""
from __future__ import annotations

import numpy as np


def test_thrust_saturated_2s_warns_once_and_again_after_it_cleared():
    """paper-calm's simulator with a 0.1 m/s current across the wall (the disturbance), armed;
    the control law's saturation flags replaced by a schedule (the one thing not flown: which
    axes the law saturates): X saturated 5-9 s (one warning at 7 s, none more while it
    stays), clear 9-10 s, N saturated 10-11.5 s (shorter than 2 s: none), X and N 12-15 s
    (a warning at 14 s naming both)."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from helpers import armed_in_a_current

    def scheduled(t):
        x = 5.0 <= t < 9.0 or 12.0 <= t < 15.0
        n = 10.0 <= t < 11.5 or 12.0 <= t < 15.0
        return np.array([x, False, False, n])

    class Scheduled(Engine):
        def _control(self, est):
            tau = super()._control(est)
            self.saturated = scheduled(self.t)
            return tau

    link, eng, _ = armed_in_a_current(Scheduled, "saturation")
    run_lockstep(eng, link, 16.0)
    warned = [(a["t"], a["text"]) for a in eng.alerts if a["text"].startswith("thrust saturated")]
    assert eng.config.saturation_alert_s == 2.0
    assert [text for _, text in warned] == ["thrust saturated (X) for 2.0 s",
                                            "thrust saturated (X,N) for 2.0 s"]
    assert [round(t) for t, _ in warned] == [7, 14]
