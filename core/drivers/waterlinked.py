"""Water Linked DVL A50 / A125 over its TCP JSON API, or over serial (docs/PROTOCOLS.md §7).

TCP: connect to ``host:port`` (16171), send ``get_config`` once (its answer is kept in
``config``: the DVL's own speed of sound and mounting_rotation_offset, named in the health
detail), then read the JSON lines through :class:`core.protocols.waterlinked.WaterlinkedStream`.
Each velocity report becomes a body-frame :class:`DvlSample` bounded by the model
(:func:`core.protocols.waterlinked.to_dvl_sample`, :mod:`core.limits`), stamped with its
*ping* time: the arrival of its line minus the DVL's own ``time_of_transmission -
time_of_validity``. A report outside the A50's or A125's bounds (or with a latency outside
0-1 s), or a valid one of a quality the DVL itself calls poor (a figure of merit beyond 0.05
m/s, a covariance not finite or a variance < 0 or beyond 0.05^2 (m/s)^2, fewer than three
beams valid: :func:`core.protocols.waterlinked.check_quality`), is refused: dropped (a
dropout: no velocity goes on), counted as a decode error named in the link's health and
handed on as a :class:`core.messages.DeviceRefusal` for the operator, as every driver does.
Dead-reckoning reports are kept in ``position`` (the last one); the DVL's status bits (high
temperature, reserved ones) are named in the health detail. A dropped or refused
connection is retried with backoff.

Serial: the same reports as ``wrz`` sentences, read by :class:`WaterlinkedSerialDvl`.

The link file's ``[dvl] kind = "waterlinked"`` builds it (:mod:`core.hwlink`: ``host`` and
``tcp_port`` the TCP client, a serial ``port`` the serial one); tested over loopback TCP and a
pseudo-terminal, and against the virtual BlueROV2 (:mod:`sim.virtual.bluerov2`).
"""
from __future__ import annotations

import queue
import socket
import threading
import time
from typing import Callable

from core.drivers import LinkError, SampleBuffer
from core.drivers.serial_port import StreamingSerialDevice
from core.drivers.tcp import ReconnectingTcp
from core.limits import OutOfBounds
from core.messages import DvlSample
from core.protocols.waterlinked import (
    MODELS, TCP_PORT, WaterlinkedStream, WlPosition, WlResponse, WlVelocity, encode_command, status_text,
    to_dvl_sample,
)
from core.validate import choice, number

def _note_status(health, rec: WlVelocity) -> None:
    """The report's status bits, named in the link's health detail (high temperature: thermal
    shutdown soon; a reserved bit as such): the velocity itself is judged by
    :func:`core.protocols.waterlinked.to_dvl_sample`."""
    if rec.status:
        health.note(f"DVL reports {status_text(rec.status)}")


class WaterlinkedDvlClient(ReconnectingTcp, SampleBuffer):
    """TCP client of a Water Linked DVL's JSON API.

    Parameters
    ----------
    host, port : str, int
        The DVL (192.168.194.95:16171 on a factory A50; BlueOS reaches it the same way).
    model : {"a50", "a125"}
        Whose bounds the velocity and altitude are held to.
    mounting_deg : float
        Extra yaw mounting applied here, deg clockwise from the vehicle's forward axis to the
        DVL's (0 when the DVL's own mounting_rotation_offset is set: it already turns its
        output into the vehicle frame).
    stale_s : float
        Stale after this long without a valid velocity, s.
    clock : callable
        Monotonic time, s, for arrival stamps.
    """

    name = "dvl"

    SESSION_ERRORS = (OSError, ConnectionError, LinkError)  # and the driver's own LinkError

    def __init__(self, host: str, port: int = TCP_PORT, model: str = "a50", mounting_deg: float = 0.0,
                 stale_s: float = 1.0, backoff_s: float = 0.1,
                 backoff_max_s: float = 2.0, connect_timeout_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.model = choice("dvl.model", model, MODELS)
        self.mounting_deg = number("dvl.mounting_deg", mounting_deg)
        self.host, self.port = host, int(port)
        self.clock = clock
        self.backoff_s, self.backoff_max_s = backoff_s, backoff_max_s
        self.connect_timeout_s = connect_timeout_s
        self._init_samples(stale_s)
        self.connects = 0
        self.reports = 0
        self.config = None
        self.position: WlPosition | None = None
        self._responses: queue.Queue[WlResponse] = queue.Queue()
        self._sock: socket.socket | None = None
        self._wlock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="waterlinked", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        with self._wlock:
            sock = self._sock
            if sock is None:
                raise LinkError(f"dvl: not connected to {self.host}:{self.port}")
            sock.sendall(data)

    def command(self, name: str, parameters: dict | None = None, timeout_s: float = 2.0) -> WlResponse:
        """Send a JSON command (get_config, set_config, reset_dead_reckoning, calibrate_gyro,
        trigger_ping) and wait for its response.

        Raises
        ------
        LinkError
            Not connected, or no response within ``timeout_s`` (calibrate_gyro can take 15 s).
        """
        while not self._responses.empty():
            self._responses.get_nowait()
        self._send(encode_command(name, parameters))
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"dvl: no response to {name} within {timeout_s:g} s")
            try:
                r = self._responses.get(timeout=left)
            except queue.Empty:
                continue
            if r.response_to == name:
                return r

    def _on_record(self, rec, t: float) -> DvlSample | None:
        if isinstance(rec, WlVelocity):
            self.reports += 1
            _note_status(self.health, rec)
            try:
                return to_dvl_sample(rec, t, self.model, self.mounting_deg)
            except OutOfBounds as e:  # decoded, but outside the DVL's physics
                self._refuse(t, str(e))
                return None
        if isinstance(rec, WlPosition):
            self.position = rec
        elif isinstance(rec, WlResponse):
            if rec.response_to == "get_config" and rec.success and rec.result is not None:
                self.config = rec.result
                self.health.note(f"DVL speed of sound {rec.result.speed_of_sound:g} m/s, mounting_rotation_offset "
                                 f"{rec.result.mounting_rotation_offset_deg:g} deg")
            elif not rec.success:
                self.health.add_errors(1, f"DVL refused {rec.response_to}: {rec.error_message or 'no reason given'}")
            self._responses.put(rec)
        return None

    def _session(self, sock: socket.socket) -> None:
        stream = WaterlinkedStream()
        seen_err = 0
        sock.settimeout(0.1)
        self._send(encode_command("get_config"))
        while not self._stop.is_set():
            try:
                data = sock.recv(1 << 16)
            except socket.timeout:
                continue
            if not data:
                raise ConnectionError("closed by the DVL")
            t = self.clock()
            recs = stream.feed(data)
            if stream.errors > seen_err:
                self.health.add_errors(stream.errors - seen_err, stream.last_error)
                seen_err = stream.errors
            for rec in recs:
                s = self._on_record(rec, t)
                if s is not None:
                    self._push(s)
                    if s.valid:
                        self.health.mark(t)


class WaterlinkedSerialDvl(StreamingSerialDevice):
    """A Water Linked DVL on its serial port (``wrz`` velocity sentences, 115200 8N1 by
    default), bounded by ``model`` and turned by ``mounting_deg`` as the TCP client does (a
    report outside is refused by :class:`StreamingSerialDevice`); ``wrp`` dead reckoning is
    kept in ``position``."""

    name = "dvl"

    def __init__(self, path: str, baud: int = 115200, model: str = "a50", mounting_deg: float = 0.0,
                 stale_s: float = 1.0, **kw) -> None:
        self.model = choice("dvl.model", model, MODELS)
        self.mounting_deg = number("dvl.mounting_deg", mounting_deg)
        self.position: WlPosition | None = None
        super().__init__(path, baud, stale_s, **kw)

    def _new_stream(self):
        return WaterlinkedStream()

    def _convert(self, rec, t: float):
        if isinstance(rec, WlPosition):
            self.position = rec
            return None
        if not isinstance(rec, WlVelocity):
            return None
        _note_status(self.health, rec)
        return to_dvl_sample(rec, t, self.model, self.mounting_deg)  # OutOfBounds: refused by the base
