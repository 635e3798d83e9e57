"""The virtual gyro: a KVH DSP-3000 streaming rate records on a pty."""
from __future__ import annotations

import math

from sim.virtual.pty import PtyDevice


class Dsp3000Device:
    """A KVH DSP-3000 (100 Hz ASCII) on a pty: one 21-byte record every 1/rate_hz.

    Honours the host commands (docs/PROTOCOLS.md §2): ``R`` rate (deg/s, averaged over the
    record interval, the power-up default), ``A`` incremental angle since the last record
    (deg), ``P`` integrated angle mod 360 (deg), ``Z`` zero the integrated angle.
    """

    def __init__(self, dev: PtyDevice, rate_hz: float = 100.0) -> None:
        from core.protocols import dsp3000 as D
        self.D = D
        self.dev = dev
        self.period = 1.0 / rate_hz
        self.mode = "R"
        self.commands: list[str] = []
        self.records = 0
        self._angle_deg = 0.0  # integrated since the last Z
        self._acc = 0.0  # sum of r * dt since the last record, deg
        self._acc_t = 0.0
        self._last_r = 0.0
        self._next_t: float | None = None

    def _read_commands(self) -> None:
        data = self.dev.read()
        if not data:
            return
        try:
            cmds = self.D.decode_commands(data)
        except Exception:  # noqa: BLE001 - line noise: a real gyro ignores it
            return
        for c in cmds:
            self.commands.append(c)
            if c == "Z":
                self._angle_deg = 0.0
            else:
                self.mode = c

    def feed(self, r: float, dt: float, sim_t: float) -> None:
        """Integrate the true/noisy yaw rate r (rad/s) over dt (s) of simulated time, and emit
        the records that fall due by ``sim_t``."""
        if self._next_t is None:
            self._next_t = sim_t
        self._read_commands()
        deg = math.degrees(r) * dt
        self._acc += deg
        self._acc_t += dt
        self._angle_deg += deg
        self._last_r = math.degrees(r)
        while sim_t + 1e-9 >= self._next_t:
            if self.mode == "R":
                v = self._acc / self._acc_t if self._acc_t > 0 else self._last_r
            elif self.mode == "A":
                v = self._acc
            else:
                v = self._angle_deg % 360.0  # P: integrated angle mod 360 since the last Z
            self._acc = 0.0
            self._acc_t = 0.0
            self.dev.write(self.D.encode_dsp3000(v, True))
            self.records += 1
            self._next_t += self.period
