"""The virtual depth sensor: a Keller Series 33X slave answering the bus master on a pty."""
from __future__ import annotations

import threading

from sim.virtual.pty import PtyDevice


class KellerSlave:
    """A Keller Series 33X transmitter on a pty, answering the bus master (docs/PROTOCOLS.md §3).

    Before the first F48 since power-up every F73/F74 is answered with exception 32; F48
    replies STAT 0 on its first call, 1 afterwards. F73 channels: 1 P1 (bar, absolute), 2 P2
    (same), 3/4/5 temperatures; others exception 4. Unknown functions: exception 1. Requests
    to another address are ignored (250 is transparent). With ``echo`` the request bytes are
    sent back before the reply, as a K-114 converter does.

    Parameters
    ----------
    dev : PtyDevice
        The line.
    p1_bar : callable() -> float
        Absolute pressure now, bar.
    temperature_c : callable() -> float
        Water temperature now, deg C.
    """

    def __init__(self, dev: PtyDevice, p1_bar, temperature_c=lambda: 20.0, *, address: int = 1,
                 echo: bool = False, stat: int = 0) -> None:
        from core.protocols import keller as K
        self.K = K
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
        a = self.address
        if req.function == K.F48_INIT:
            stat = 1 if self.initialised else 0
            self.initialised = True
            return K.encode_f48_response(a, stat=stat)
        if req.function not in (K.F73_READ_FLOAT, K.F74_READ_INT):
            return K.encode_exception(a, req.function, K.EXC_UNKNOWN_FUNCTION)
        if not self.initialised:
            return K.encode_exception(a, req.function, K.EXC_NOT_INITIALISED)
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
