"""The virtual sonar: an Oculus M-series head serving SimplePingResult on TCP loopback."""
from __future__ import annotations

import math
import socket
import threading

import numpy as np

#: SimpleFire pingRate code -> Hz (5 = standby, no pings).
PING_RATE_HZ = {0: 10.0, 1: 15.0, 2: 40.0, 3: 5.0, 4: 2.0, 5: 0.0}


class OculusServer:
    """An Oculus M-series sonar head on TCP loopback (docs/PROTOCOLS.md §4.2).

    It pings only once a client has sent SimpleFire, and honours the latest one: frames are
    sent no faster than its ping rate (the simulator's frames are decimated to it; standby
    stops them) and cut or zero-padded to its range (rows beyond the simulated range hold no
    return). Frames are served as SimplePingResult v1, 8-bit, range-major, bearings in
    0.01 deg, image rows from range 0 (the simulated near-range offset is zero-filled).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        from core.protocols import oculus as O
        self.O = O
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.host, self.port = self.sock.getsockname()[:2]
        self._lock = threading.Lock()
        self._clients: list[socket.socket] = []
        self.fire = None  # latest OculusFire
        self.fires = 0
        self.pings = 0
        self.ping_id = 0
        self._last_ping_t = -math.inf
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept, name="oculus-accept", daemon=True)]
        self._threads[0].start()

    @property
    def rate_hz(self) -> float:
        return 0.0 if self.fire is None else PING_RATE_HZ.get(self.fire.ping_rate, 0.0)

    @property
    def range_m(self) -> float:
        return float("nan") if self.fire is None else float(self.fire.range)

    def _accept(self) -> None:
        self.sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                c, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            c.settimeout(0.5)
            with self._lock:
                self._clients.append(c)
            th = threading.Thread(target=self._read, args=(c,), name="oculus-rx", daemon=True)
            th.start()

    def _read(self, c: socket.socket) -> None:
        stream = self.O.OculusStream()
        while not self._stop.is_set():
            try:
                data = c.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                break
            if not data:
                break
            for m in stream.feed(data):
                if isinstance(m, self.O.OculusFire):
                    self.fire = m
                    self.fires += 1
        self._drop(c)

    def _drop(self, c: socket.socket) -> None:
        with self._lock:
            if c in self._clients:
                self._clients.remove(c)
        try:
            c.close()
        except OSError:
            pass

    def disconnect_all(self) -> None:
        """Close every client connection (the head rebooting or the tether dropping)."""
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def encode(self, frame) -> bytes:
        """SimplePingResult bytes for a simulated frame, cut/padded to the fired range."""
        O = self.O
        bin_m = float(frame.bin_m)
        pad = int(round(frame.range_start / bin_m))
        img = frame.image
        if pad > 0:
            img = np.vstack([np.zeros((pad, img.shape[1]), np.uint8), img])
        n_want = max(1, int(round(self.range_m / bin_m)))
        if n_want <= img.shape[0]:
            img = img[:n_want]
        else:
            img = np.vstack([img, np.zeros((n_want - img.shape[0], img.shape[1]), np.uint8)])
        self.ping_id += 1
        ping = O.make_ping(np.ascontiguousarray(img, np.uint8), frame.bearings, bin_m, ping_id=self.ping_id,
                           master_mode=self.fire.master_mode, ping_rate=self.fire.ping_rate,
                           range_m=self.range_m, gain_percent=self.fire.gain_percent,
                           speed_of_sound=1500.0)
        return O.encode_simple_ping(ping)

    def serve(self, frame, now: float | None = None) -> bool:
        """Send one simulated frame to every client if the fired ping rate allows it.

        Decimation runs on the frames' capture times (the sonar's own clock), so pacing jitter
        of the simulation loop never drops a frame that is due. ``now`` is unused (kept for
        callers that pass the wall time)."""
        rate = self.rate_hz
        if rate <= 0 or not self._clients:
            return False
        if frame.t - self._last_ping_t < 0.9 / rate:
            return False
        msg = self.encode(frame)
        self._last_ping_t = frame.t
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            try:
                c.sendall(msg)
            except OSError:
                self._drop(c)
        self.pings += 1
        return True

    def close(self) -> None:
        self._stop.set()
        self.disconnect_all()
        self.sock.close()
        for th in self._threads:
            th.join(1.0)
