"""The virtual depth sensor: a Keller Series 33X slave answering the bus master on a pty."""
from __future__ import annotations

import threading

from sim.virtual.pty import PtyDevice


class KellerSlave:
    """A Keller Series 33X transmitter on a pty, answering the bus master (docs/PROTOCOLS.md §3).

    It answers requests to its own address and to the transparent address 250, each reply
    carrying the address the request was sent to (as the protocol manual's worked frames do);
    requests to any other address are left unanswered (another device's). Before the first F48
    since power-up every other function is answered with exception 32; F48 replies STAT 0 on
    its first call, 1 afterwards. F73/F74 channels: 1 P1 (bar, absolute), 2 P2 (same), 3/4/5
    temperatures; others exception 4. F69 gives the serial number; F30 the calibration
    coefficients it holds (64/65 P1 offset bar / gain, 66/67 P2), others exception 2.
    Unknown functions: exception 1. With ``echo`` the request bytes are sent back before the
    reply, as a K-114 converter does.

    Parameters
    ----------
    dev : PtyDevice
        The line.
    p1_bar : callable() -> float
        Absolute pressure now, bar.
    temperature_c : callable() -> float
        Water temperature now, deg C.
    address : int
        Its bus address, 1..249 (250 is the transparent address every device answers).
    serial_number : int
        What F69 returns.
    coefficients : dict of int to float, optional
        F30 coefficients by number (default: offsets 0 bar, gains 1).
    """

    def __init__(self, dev: PtyDevice, p1_bar, temperature_c=lambda: 20.0, *, address: int = 1,
                 echo: bool = False, stat: int = 0, serial_number: int = 3310042,
                 coefficients: dict[int, float] | None = None) -> None:
        from core.protocols import keller as K
        self.K = K
        if not 1 <= address <= 249:
            raise ValueError(f"Keller slave address {address!r}: expected 1..249 (250 is the transparent address)")
        self.serial_number = int(serial_number)
        self.coefficients = dict(coefficients) if coefficients is not None else {
            K.COEFF_P1_OFFSET: 0.0, K.COEFF_P1_GAIN: 1.0, K.COEFF_P2_OFFSET: 0.0, K.COEFF_P2_GAIN: 1.0}
        self.dev = dev
        self.p1_bar = p1_bar
        self.temperature_c = temperature_c
        self.address = address
        self.echo = echo
        self.stat = stat
        self.initialised = False
        self.requests = 0
        self.f73 = 0
        self.ignored = 0
        self._rx = K.KellerRequestStream()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="keller-slave", daemon=True)
        self._thread.start()

    def power_cycle(self) -> None:
        """Forget the F48 initialisation (the next F73 gets exception 32)."""
        self.initialised = False

    def _reply(self, req) -> bytes | None:
        K = self.K
        if req.address not in (self.address, K.TRANSPARENT_ADDRESS):
            self.ignored += 1
            return None
        a = req.address  # a reply names the address it was asked at (250 stays 250)
        if req.function == K.F48_INIT:
            stat = 1 if self.initialised else 0
            self.initialised = True
            return K.encode_f48_response(a, stat=stat)
        if req.function not in (K.F73_READ_FLOAT, K.F74_READ_INT, K.F30_READ_COEFFICIENT, K.F69_READ_SERIAL):
            return K.encode_exception(a, req.function, K.EXC_UNKNOWN_FUNCTION)
        if not self.initialised:
            return K.encode_exception(a, req.function, K.EXC_NOT_INITIALISED)
        if req.function == K.F69_READ_SERIAL:
            return K.encode_f69_response(a, self.serial_number)
        if req.function == K.F30_READ_COEFFICIENT:
            if req.channel not in self.coefficients:
                return K.encode_exception(a, req.function, K.EXC_BAD_PARAMETER)
            return K.encode_f30_response(a, self.coefficients[req.channel])
        ch = req.channel
        if ch in (K.CH_P1, K.CH_P2, K.CH_CALCULATED):
            v = float(self.p1_bar())
        elif ch in (K.CH_T, K.CH_TOB1, K.CH_TOB2):
            v = float(self.temperature_c())
        else:
            return K.encode_exception(a, req.function, K.EXC_CHANNEL_INVALID)
        if req.function == K.F73_READ_FLOAT:
            self.f73 += 1
            return K.encode_f73_response(a, v, stat=self.stat)
        scale = 1e5 if ch in (K.CH_P1, K.CH_P2, K.CH_CALCULATED) else 100.0
        return K.encode_f74_response(a, int(round(v * scale)), stat=self.stat)

    def _loop(self) -> None:
        while not self._stop.is_set():
            data = self.dev.read() if self.dev.plugged else b""
            if not data:
                self._stop.wait(0.001)
                continue
            for req in self._rx.feed(data):
                self.requests += 1
                out = self._reply(req)
                if out is None:
                    continue
                if self.echo:
                    out = self.K.encode_request(req.address, req.function,
                                                b"" if req.channel is None else bytes((req.channel,))) + out
                self.dev.write(out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
