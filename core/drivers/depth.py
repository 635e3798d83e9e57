"""Keller Series 30 / 33X pressure transmitter as bus master (docs/PROTOCOLS.md §3).

RS-485 is half duplex: one request, then wait for its reply (or ``reply_timeout_s``) before
the next. After every (re)open the driver sends F48 (initialise) once, then polls F73
channel P1 (pressure, bar) at ``poll_hz`` and, every ``tob1_every`` polls, F73 TOB1
(temperature, deg C). Replies are decoded by :class:`core.protocols.keller.KellerStream`
(``echo=True`` strips the converter's echo of each request). Exception 32 ("not
initialised": the transmitter was power-cycled) makes the driver send F48 again; other
exceptions, CRC failures, STAT error bits and missing replies count as decode errors and
are named in the health detail; so do a reply that does not answer the request (its address
or function another's: refused, ``foreign_replies``) and one that comes after its request's
timeout (an F73 reply does not carry its channel, so a late TOB1 reply would answer the next
P1 request: after a timeout the line is listened to for one more reply time and whatever
comes is discarded, ``late_replies``). Depth = (P1 - p_atm) 1e5 / (rho g), stamped at the reply's
arrival. A reply outside the 33X's bounds (P1, the depth it gives, TOB1: :mod:`core.limits`)
is refused: counted and alerted (:meth:`core.drivers.SampleBuffer._refuse`).
"""
from __future__ import annotations

import queue
import threading
import time

from core.drivers import SampleBuffer
from core.drivers.serial_port import SerialPort
from core.limits import KELLER_TEMPERATURE, OutOfBounds, check
from core.protocols import DecodeError
from core.protocols.keller import (CH_P1, CH_TOB1, EXC_NOT_INITIALISED, F73_READ_FLOAT,
                                   KellerReply, KellerStream, encode_f48_request, encode_f73_request,
                                   reply_mismatch, to_depth_sample)
from core.validate import bounded, integer


class KellerDepthDriver(SampleBuffer):
    """Polling master for one Keller transmitter.

    Parameters
    ----------
    path : str
        Serial device (RS-485 converter).
    baud : int
        9600 (Series 30 default).
    address : int
        Bus address, 1 default; 250 transparent (single device only).
    echo : bool
        The converter echoes every transmitted byte (K-114).
    rho : float
        Water density, kg/m^3.
    p_atm_bar : float
        Surface (atmospheric) pressure, bar absolute.
    poll_hz : float
        P1 polls per second.
    tob1_every : int
        Read TOB1 every this many P1 polls (0 = never).
    stale_s : float
        Stale after this long without a good depth, s.
    reply_timeout_s : float
        Wait for a reply this long, s.
    """

    name = "depth"

    def __init__(self, path: str, baud: int = 9600, address: int = 1, echo: bool = False,
                 rho: float = 998.0, p_atm_bar: float = 1.01325, poll_hz: float = 10.0,
                 tob1_every: int = 10, stale_s: float = 0.5, reply_timeout_s: float = 0.2,
                 **kw) -> None:
        poll_hz = bounded("depth.poll_hz", poll_hz, 0.0, 50.0, lo_open=True, unit="Hz")
        self.address = integer("depth.address", address, 0, 255)
        self.echo = bool(echo)
        self.rho = float(rho)
        self.p_atm_bar = float(p_atm_bar)
        self.period = 1.0 / poll_hz
        self.tob1_every = int(tob1_every)
        self.reply_timeout_s = float(reply_timeout_s)
        self._init_samples(stale_s)
        self.temperature_c = float("nan")
        self.initialised = False
        self.inits = 0
        self.timeouts = 0
        #: replies discarded as late (after their request's timeout) and refused as not
        #: answering the request (another address's, another function's)
        self.late_replies = 0
        self.foreign_replies = 0
        self.exceptions: dict[int, int] = {}
        self._replies: queue.Queue[tuple[KellerReply, float]] = queue.Queue()
        self._stream = KellerStream(echo=self.echo)
        self._errors_seen = 0
        self._opened = threading.Event()
        self._stop = threading.Event()
        self.port = SerialPort(path, baud, self._on_bytes, self.health, on_open=self._on_open, **kw)
        self._poller = threading.Thread(target=self._poll_loop, name="keller-poll", daemon=True)
        self._poller.start()

    # reader thread -----------------------------------------------------------------------
    def _on_open(self, port: SerialPort) -> None:
        with self._lock:
            self._stream = KellerStream(echo=self.echo)
            self._errors_seen = 0
        self.initialised = False
        self._opened.set()

    def _on_bytes(self, data: bytes, t: float) -> None:
        with self._lock:
            replies = self._stream.feed(data)
            err = self._stream.errors - self._errors_seen
            self._errors_seen = self._stream.errors
            detail = self._stream.last_error
        self.health.add_errors(err, detail)
        for r in replies:
            self._replies.put((r, t))

    # poll thread -------------------------------------------------------------------------
    def _late(self, reply: KellerReply, what: str) -> None:
        """A reply that came after its request's ``reply_timeout_s`` (``what``: when it was
        seen), discarded, counted and named: an F73 reply does not say its channel, so a late
        TOB1 reply would answer the next P1 request (15 deg C read as 15 bar, 142.9 m: safety
        review 20, finding 4)."""
        self.late_replies += 1
        self.health.add_errors(1, f"late reply to 0x{reply.function:02X} from address "
                                  f"{reply.address} discarded ({what})")

    def _quiet(self) -> None:
        """After a timeout, the line listened to for one more reply time before the next
        request: whatever reply comes in it is late (:meth:`_late`), then the stream starts
        afresh (the echo waited for and any part of a reply forgotten)."""
        end = time.monotonic() + self.reply_timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                reply, _ = self._replies.get(timeout=left)
            except queue.Empty:
                break
            self._late(reply, f"after its {self.reply_timeout_s:.2f} s")
        with self._lock:
            self._stream = KellerStream(echo=self.echo)
            self._errors_seen = 0

    def _transact(self, request: bytes) -> tuple[KellerReply, float] | None:
        """One request and its reply (None: none in ``reply_timeout_s``, then :meth:`_quiet`).
        A reply queued before the request was sent is late; one whose function or address
        does not answer the request (:func:`core.protocols.keller.reply_mismatch`: another
        device's on the bus) is refused, counted and named, and the wait goes on."""
        while not self._replies.empty():  # a late reply to an earlier request
            self._late(self._replies.get_nowait()[0], "before the next request")
        with self._lock:
            self._stream.expect(request)
        self.port.write(request)
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.timeouts += 1
                self.health.add_errors(1, f"no reply to 0x{request[1]:02X} within "
                                          f"{self.reply_timeout_s:.2f} s")
                self._quiet()
                return None
            try:
                reply, t = self._replies.get(timeout=left)
            except queue.Empty:
                continue
            why = reply_mismatch(reply.address, reply.function, request)
            if why is None:
                return reply, t
            self.foreign_replies += 1
            self.health.add_errors(1, f"Keller reply refused: {why[1]}")

    def _exception(self, reply: KellerReply) -> None:
        self.exceptions[reply.exception] = self.exceptions.get(reply.exception, 0) + 1
        self.health.add_errors(1, f"exception {reply.exception} ({reply.exception_text}) "
                                  f"to 0x{reply.function:02X}")
        if reply.exception == EXC_NOT_INITIALISED:
            self.initialised = False  # power-cycled: F48 again

    def _init(self) -> None:
        got = self._transact(encode_f48_request(self.address))
        if got is None:
            return
        reply, _ = got
        if not reply.ok:
            self._exception(reply)
            return
        self.initialised = True
        self.inits += 1
        self.device_class = reply.device_class

    def _poll_once(self, n: int) -> None:
        got = self._transact(encode_f73_request(self.address, CH_P1))
        if got is None:
            return
        reply, t = got
        if not reply.ok:
            self._exception(reply)
            return
        try:
            s = to_depth_sample(reply, t, p_atm_bar=self.p_atm_bar, rho=self.rho)
        except OutOfBounds as e:  # a CRC-valid reply outside the 33X's physics
            self._refuse(t, str(e))
            return
        except DecodeError as e:
            self.health.add_errors(1, str(e))
            return
        self._push(s)
        self.health.mark(t)
        if self.tob1_every and n % self.tob1_every == 0:
            got = self._transact(encode_f73_request(self.address, CH_TOB1))
            if got is not None:
                reply, _ = got
                if not reply.ok:
                    self._exception(reply)
                elif not reply.channel_error(CH_TOB1) and reply.function == F73_READ_FLOAT:
                    try:
                        self.temperature_c = check(KELLER_TEMPERATURE, reply.value,
                                                   f"Keller reply from address {reply.address}")
                    except OutOfBounds as e:
                        self._refuse(t, str(e))

    def _poll_loop(self) -> None:
        n = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self.port.connected:
                self._opened.wait(0.05)
                self._opened.clear()
                next_t = time.monotonic()
                continue
            try:
                if not self.initialised:
                    self._init()
                    if not self.initialised:
                        self._stop.wait(self.period)
                        continue
                    next_t = time.monotonic()
                self._poll_once(n)
                n += 1
            except Exception as e:  # noqa: BLE001 - port lost mid-transaction: the reader reopens
                self.health.note(f"poll: {e}")
            next_t += self.period
            now = time.monotonic()
            if next_t < now - self.period:  # fell behind (timeouts): do not burst
                next_t = now
            self._stop.wait(max(0.0, next_t - now))

    # public ------------------------------------------------------------------------------
    def close(self) -> None:
        self._stop.set()
        self._poller.join(1.0)
        self.port.close()
