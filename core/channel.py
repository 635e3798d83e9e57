"""The console <-> core message channel (ZeroMQ).

One core serves any number of consoles, on one machine or across a tether.

Wire layout
-----------
A channel address is ``tcp://HOST:PORT`` (``HOST:PORT`` and ``:PORT`` are accepted too). The
core binds two sockets:

* ``PORT``: a PUB socket. Every message is one ZMQ frame whose first byte is its topic:

  - ``b"T"`` + JSON: a telemetry snapshot (``Engine.telemetry()``), about 10 Hz;
  - ``b"F"`` + 4-byte big-endian header length + JSON header + image bytes: a sonar frame,
    downsampled to at most :data:`MAX_BINS` x :data:`MAX_BEAMS` uint8, with the fix's
    first-return points and inlier mask, sent once per new frame.

  Consoles subscribe with one SUB socket per topic, each with ``ZMQ_CONFLATE``: the ZMQ I/O
  thread keeps only the newest message, so a slow console always reads the latest value and
  never makes the core queue. The PUB socket conflates too (per subscriber pipe, newest
  kept) and sends without blocking, so no console can stall the core or see a backlog.
* ``PORT + 1``: a ROUTER socket for commands. A console's DEALER sends
  ``{"id": N, "op": ..., ...}`` as JSON; the core answers each with its ack dict plus the same
  ``id``. A console whose command times out throws its socket away (lazy-pirate), and the
  DEALER only queues to live connections (``ZMQ_IMMEDIATE``), so a command sent while the core
  is down is never delivered late.

JSON here allows NaN and Infinity (Python's ``json`` default): both ends are Python.

Security
--------
Listening on loopback needs no key. Listening on any other address requires a shared secret
(``--authkey-file``, at least 16 bytes, readable by its owner only). From it both ends derive
CURVE key pairs (X25519 via libsodium in libzmq): the core's sockets are CURVE servers and a
ZAP handler accepts only clients holding the key derived from the same secret. CURVE encrypts
and authenticates every message on both sockets, so without the key a client can neither send
commands nor read telemetry or frames; its handshake is refused and it receives nothing.
"""
from __future__ import annotations

import hashlib
import ipaddress
import itertools
import json
import math
import os
import stat
import struct
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import zmq
import zmq.utils.z85  # explicit: `import zmq` alone does not load it (a client-only process failed)

from core.validate import json_nesting_exceeds

DEFAULT_ADDRESS = "tcp://127.0.0.1:47800"
MAX_BINS = 400
MAX_BEAMS = 256
TOPIC_TELEMETRY = b"T"
TOPIC_FRAME = b"F"
MIN_KEY_BYTES = 16
#: Largest command the core parses, bytes; a longer one is answered with an error ack unread.
MAX_COMMAND_BYTES = 16 * 1024
#: Deepest nesting of arrays and objects in a command the core decodes; a deeper one is
#: refused ("command is nested too deeply") before it is decoded. The operator's commands
#: nest a few deep (``{"op": "ident", "plan": {...}}``); the decoder's own limit was its
#: recursion limit, ~1000 lists deep, reached only after building them all.
MAX_COMMAND_DEPTH = 32
#: Largest message libzmq accepts on the command socket at all; a peer sending more is
#: disconnected by libzmq before the bytes reach Python.
MAX_WIRE_BYTES = 64 * 1024
#: Operations that only ever make the vehicle safer: never rate limited.
SAFE_OPS = frozenset({"stop", "disarm"})


class ChannelError(Exception):
    """A channel cannot be set up as asked (bad address, missing or weak key)."""


class CommandTimeout(ChannelError):
    """The core did not answer a command in time (core down, or key refused)."""


# --------------------------------------------------------------------------- addresses
@dataclass(frozen=True, slots=True)
class Address:
    """A parsed channel address: telemetry on ``port``, commands on ``port + 1``."""

    host: str
    port: int

    @property
    def telemetry(self) -> str:
        return f"tcp://{self._host_for_url()}:{self.port}"

    @property
    def commands(self) -> str:
        return f"tcp://{self._host_for_url()}:{self.port + 1}"

    def _host_for_url(self) -> str:
        return f"[{self.host}]" if ":" in self.host else self.host

    @property
    def is_loopback(self) -> bool:
        return is_loopback(self.host)

    def __str__(self) -> str:
        return self.telemetry


def parse_address(text: str) -> Address:
    """Parse ``tcp://HOST:PORT``, ``HOST:PORT`` or ``:PORT`` (loopback).

    Raises
    ------
    ChannelError
        Naming what is wrong with the address.
    """
    s = str(text).strip()
    if s.startswith("tcp://"):
        s = s[len("tcp://"):]
    elif "://" in s:
        raise ChannelError(f"address {text!r}: only tcp:// is supported")
    host, sep, port_s = s.rpartition(":")
    if not sep:
        raise ChannelError(f"address {text!r}: expected HOST:PORT")
    host = host.strip("[]") or "127.0.0.1"
    if host == "*":
        host = "0.0.0.0"
    try:
        port = int(port_s)
    except ValueError:
        raise ChannelError(f"address {text!r}: port {port_s!r} is not a number") from None
    if not 1 <= port <= 65534:
        raise ChannelError(f"address {text!r}: port {port} outside 1..65534 (PORT+1 is used too)")
    return Address(host, port)


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_listen(host: str, authkey: bytes | None) -> None:
    """The one security rule for anything a core serves on the network: loopback needs no
    key; any other address needs the shared secret (``--authkey-file``). The channel and the
    live Foxglove view (:mod:`core.foxglove_live`) both listen only after this check.

    Raises
    ------
    ChannelError
        Naming the address and the option that is missing.
    """
    if not is_loopback(host) and not authkey:
        raise ChannelError(f"refusing to listen on {host} (not loopback) without an authkey: "
                           "pass --authkey-file")


# --------------------------------------------------------------------------- command budget
@dataclass(frozen=True, slots=True)
class CommandBudget:
    """How much command work one control tick may do, and how fast one client may command.

    Attributes
    ----------
    max_commands : int
        Commands read per :meth:`CoreServer.serve_commands` call (one call per tick); the rest
        wait in their sockets for the next tick (libzmq fair-queues between clients, so one
        flooding client cannot hold back another's STOP).
    max_time_s : float
        Wall time per call, s: no further command is read once it is spent.
    rate_hz, burst : float
        Per-client token bucket: ``burst`` commands at once, refilled at ``rate_hz``. A command
        over it is answered ``rate limited`` and counted in ``commands_dropped``; ``stop`` and
        ``disarm`` (:data:`SAFE_OPS`) are never limited.
    """

    max_commands: int = 32
    max_time_s: float = 0.002
    rate_hz: float = 50.0
    burst: float = 25.0

    def __post_init__(self) -> None:
        if not (isinstance(self.max_commands, int) and self.max_commands >= 1):
            raise ValueError(f"max_commands: {self.max_commands!r} must be an integer >= 1")
        for k in ("max_time_s", "rate_hz", "burst"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{k}: {v!r} must be a finite number > 0")


class _TokenBuckets:
    """One token bucket per client identity (the newest 1024 clients are remembered)."""

    MAX_CLIENTS = 1024

    def __init__(self, rate_hz: float, burst: float):
        self.rate, self.burst = float(rate_hz), float(burst)
        self._b: OrderedDict[bytes, tuple[float, float]] = OrderedDict()  # ident -> (tokens, t)

    def take(self, ident: bytes, now: float) -> bool:
        tokens, t = self._b.pop(ident, (self.burst, now))
        tokens = min(self.burst, tokens + (now - t) * self.rate)
        ok = tokens >= 1.0
        self._b[ident] = (tokens - 1.0 if ok else tokens, now)
        if len(self._b) > self.MAX_CLIENTS:
            self._b.popitem(last=False)
        return ok


# --------------------------------------------------------------------------- keys
def read_authkey(path: str | os.PathLike) -> bytes:
    """Read a shared secret from a file (surrounding whitespace stripped).

    Raises
    ------
    ChannelError
        If the file is missing, shorter than 16 bytes, or readable by group or others.
    """
    p = Path(path)
    try:
        st = p.stat()
        key = p.read_bytes().strip()
    except OSError as e:
        raise ChannelError(f"authkey file {p}: {e.strerror or e}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ChannelError(f"authkey file {p}: readable by group/others (mode "
                           f"{stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    if len(key) < MIN_KEY_BYTES:
        raise ChannelError(f"authkey file {p}: key is {len(key)} bytes, need at least {MIN_KEY_BYTES}")
    return key


def curve_keys(authkey: bytes, role: str) -> tuple[bytes, bytes]:
    """Derive a CURVE (public, secret) key pair, Z85, for ``role`` ("server" or "client")."""
    seed = hashlib.sha256(b"sonarservo-channel-v1/" + role.encode() + b"/" + authkey).digest()
    secret = zmq.utils.z85.encode(seed)
    return zmq.curve_public(secret), secret


# --------------------------------------------------------------------------- encoding
def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=_json_default).encode()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


@dataclass(frozen=True, slots=True, eq=False)
class FramePacket:
    """A sonar frame as the console receives it.

    Attributes
    ----------
    frame_id : int
        The core's frame counter.
    t : float
        Capture time, s.
    image : ndarray, shape (n_bins, n_beams), uint8
        Downsampled intensities, range-major (at most MAX_BINS x MAX_BEAMS).
    bearings : ndarray, shape (n_beams,)
        Beam bearings, rad, positive to starboard.
    range_start, bin_m : float
        Near edge of bin 0 and the (downsampled) bin size, m.
    points : ndarray, shape (n, 2)
        First-return points in the sonar frame (X forward, Y starboard), m.
    inliers : ndarray, shape (n,), bool
        Which points the accepted fit used.
    fix : dict or None
        The fix as in telemetry (x, psi, accepted, alternatives, ...).
    """

    frame_id: int
    t: float
    image: np.ndarray
    bearings: np.ndarray
    range_start: float
    bin_m: float
    points: np.ndarray
    inliers: np.ndarray
    fix: dict | None

    @property
    def range_max(self) -> float:
        return self.range_start + self.image.shape[0] * self.bin_m


def downsample_image(image: np.ndarray, max_bins: int = MAX_BINS,
                     max_beams: int = MAX_BEAMS) -> tuple[np.ndarray, int]:
    """Shrink a (n_bins, n_beams) uint8 image by block maximum (bright returns survive).

    Returns
    -------
    image : ndarray, shape (<= max_bins, <= max_beams), uint8
    bin_factor : int
        How many original bins each output bin covers (the bin size grows by this factor).
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"sonar image must be 2-D (n_bins, n_beams), got shape {img.shape}")
    fb = max(1, -(-img.shape[0] // max_bins))
    fa = max(1, -(-img.shape[1] // max_beams))
    if fb > 1 or fa > 1:
        nb, na = img.shape[0] // fb, img.shape[1] // fa
        img = img[: nb * fb, : na * fa].reshape(nb, fb, na, fa).max(axis=(1, 3))
    return np.ascontiguousarray(img, dtype=np.uint8), fb


def encode_frame(frame_id: int, t: float, image: np.ndarray, bearings: np.ndarray,
                 range_start: float, bin_m: float, points: np.ndarray | None = None,
                 inliers: np.ndarray | None = None, fix: dict | None = None) -> bytes:
    """Pack a sonar frame message (topic byte included), downsampling the image."""
    bearings = np.asarray(bearings, dtype=float)
    img, fb = downsample_image(image)
    fa = max(1, -(-len(bearings) // MAX_BEAMS))
    if fa > 1:
        nb = img.shape[1]
        bearings = bearings[: nb * fa].reshape(nb, fa).mean(axis=1)
    pts = np.zeros((0, 2)) if points is None else np.asarray(points, dtype=float).reshape(-1, 2)
    inl = np.zeros(len(pts), dtype=bool) if inliers is None else np.asarray(inliers, dtype=bool)
    if len(inl) != len(pts):
        raise ValueError(f"inlier mask has {len(inl)} entries for {len(pts)} points")
    header = {
        "frame_id": int(frame_id), "t": float(t), "shape": list(img.shape),
        "bearings": bearings.tolist(), "range_start": float(range_start),
        "bin_m": float(bin_m) * fb, "points": pts.tolist(), "inliers": inl.tolist(), "fix": fix,
    }
    hb = _dumps(header)
    return TOPIC_FRAME + struct.pack(">I", len(hb)) + hb + img.tobytes()


def decode_frame(msg: bytes) -> FramePacket:
    """Unpack a message made by :func:`encode_frame`.

    Raises
    ------
    ValueError
        If the message is truncated or inconsistent.
    """
    if not msg.startswith(TOPIC_FRAME) or len(msg) < 5:
        raise ValueError("not a frame message")
    (n,) = struct.unpack(">I", msg[1:5])
    h = json.loads(msg[5:5 + n])
    nb, na = h["shape"]
    raw = msg[5 + n:]
    if len(raw) != nb * na:
        raise ValueError(f"frame {h.get('frame_id')}: {len(raw)} image bytes for shape {nb}x{na}")
    pts = np.asarray(h["points"], dtype=float).reshape(-1, 2)
    return FramePacket(
        frame_id=int(h["frame_id"]), t=float(h["t"]),
        image=np.frombuffer(raw, dtype=np.uint8).reshape(nb, na),
        bearings=np.asarray(h["bearings"], dtype=float), range_start=float(h["range_start"]),
        bin_m=float(h["bin_m"]), points=pts, inliers=np.asarray(h["inliers"], dtype=bool),
        fix=h.get("fix"))


# --------------------------------------------------------------------------- commands
def parse_command(body: bytes) -> tuple[dict | None, str | None]:
    """Parse one command message: ``(command, None)`` or ``(None, reason refused)``.

    Never raises, for any byte string: a message over :data:`MAX_COMMAND_BYTES`, one nested
    deeper than :data:`MAX_COMMAND_DEPTH` (both checked in that order before it is decoded),
    one that is not UTF-8 JSON, and one that is not an object with a string ``op`` each get a
    reason naming what was wrong.
    """
    if len(body) > MAX_COMMAND_BYTES:
        return None, f"command is {len(body)} bytes; the limit is {MAX_COMMAND_BYTES}"
    if json_nesting_exceeds(body, MAX_COMMAND_DEPTH):
        return None, "command is nested too deeply"
    try:
        cmd = json.loads(body)
    except RecursionError:
        return None, "command is nested too deeply"
    except (ValueError, UnicodeDecodeError) as e:
        return None, f"command is not JSON: {e}"
    if not isinstance(cmd, dict) or not isinstance(cmd.get("op"), str):
        return None, "command must be a JSON object with a string 'op'"
    return cmd, None


# --------------------------------------------------------------------------- server
class _KeyCheck:
    """ZAP credentials callback: accept only the one client public key."""

    def __init__(self, allowed: bytes):
        self.allowed = allowed
        self.refused = 0

    def callback(self, domain: str, key: bytes) -> bool:
        ok = key == self.allowed  # pyzmq hands the client's public key Z85-encoded
        if not ok:
            self.refused += 1
        return ok


class CoreServer:
    """The core's end of the channel: publishes telemetry and frames, answers commands.

    Parameters
    ----------
    address : str
        Where to listen (see :func:`parse_address`); loopback unless told otherwise.
    authkey : bytes or None
        Shared secret. Required when ``address`` is not loopback; enables CURVE.

    Raises
    ------
    ChannelError
        Non-loopback address without a key, or the ports are taken.
    """

    def __init__(self, address: str = DEFAULT_ADDRESS, authkey: bytes | None = None,
                 budget: CommandBudget | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.address = parse_address(address)
        self.budget = budget or CommandBudget()
        self._clock = clock
        self._buckets = _TokenBuckets(self.budget.rate_hz, self.budget.burst)
        check_listen(self.address.host, authkey)
        self._ctx = zmq.Context()
        self._auth = None
        self.key_check: _KeyCheck | None = None
        try:
            self._pub = self._ctx.socket(zmq.PUB)
            self._router = self._ctx.socket(zmq.ROUTER)
            for s in (self._pub, self._router):
                s.setsockopt(zmq.LINGER, 0)
            # per subscriber pipe keep only the newest message: a console that cannot keep
            # up gets the latest snapshot, never a backlog, and sends never block
            self._pub.setsockopt(zmq.CONFLATE, 1)
            # a peer sending more than this in one message is disconnected by libzmq itself
            self._router.setsockopt(zmq.MAXMSGSIZE, MAX_WIRE_BYTES)
            if authkey:
                from zmq.auth.thread import ThreadAuthenticator
                pub, sec = curve_keys(authkey, "server")
                cpub, _ = curve_keys(authkey, "client")
                self._auth = ThreadAuthenticator(self._ctx)
                self._auth.start()
                self.key_check = _KeyCheck(cpub)
                self._auth.configure_curve_callback(domain="*", credentials_provider=self.key_check)
                for s in (self._pub, self._router):
                    s.setsockopt(zmq.CURVE_SERVER, 1)
                    s.setsockopt(zmq.CURVE_SECRETKEY, sec)
                    s.setsockopt(zmq.CURVE_PUBLICKEY, pub)
            self._pub.bind(self.address.telemetry)
            self._router.bind(self.address.commands)
        except zmq.ZMQError as e:
            self.close()
            raise ChannelError(f"cannot listen on {self.address}: {e}") from None
        self.telemetry_sent = 0
        self.frames_sent = 0
        #: commands answered by the handler
        self.commands_handled = 0
        #: commands refused unread: malformed, not an object with an 'op', or too large
        self.commands_refused = 0
        #: commands answered "rate limited" (their client was over its token bucket)
        self.commands_dropped = 0
        #: calls that stopped at the budget with commands still waiting
        self.budget_exhausted = 0
        #: longest wall time one serve_commands call took, s (reset by :meth:`stats`)
        self._serve_max_s = 0.0

    def publish_telemetry(self, telemetry: dict) -> None:
        """Send a telemetry snapshot; never blocks (dropped if no console keeps up)."""
        self._send(TOPIC_TELEMETRY + _dumps(telemetry))
        self.telemetry_sent += 1

    def publish_frame(self, message: bytes) -> None:
        """Send a frame made by :func:`encode_frame`; never blocks."""
        self._send(message)
        self.frames_sent += 1

    def _send(self, msg: bytes) -> None:
        try:
            self._pub.send(msg, zmq.NOBLOCK)
        except zmq.Again:
            pass

    def serve_commands(self, handler: Callable[[dict], dict], timeout_s: float = 0.0) -> int:
        """Answer waiting commands, within the tick's :class:`CommandBudget`.

        ``handler(cmd) -> ack`` is the engine's command method. At most
        ``budget.max_commands`` messages are read, and none once ``budget.max_time_s`` of wall
        time is spent; the rest wait for the next call. A message that is too large, not JSON,
        nested too deeply, or not an object with a string ``op`` is answered with an error
        ack and never reaches the handler; a client over its rate is answered
        ``rate limited`` (except :data:`SAFE_OPS`). Nothing the handler raises escapes.

        Parameters
        ----------
        timeout_s : float
            Wait up to this long for the first message (0 = do not wait).

        Returns
        -------
        int
            Number of messages answered (handled, refused or rate limited).
        """
        if timeout_s > 0 and not self._router.poll(int(timeout_s * 1000)):
            return 0
        b = self.budget
        t0 = self._clock()
        n = 0
        try:
            while n < b.max_commands:
                if n and self._clock() - t0 >= b.max_time_s:
                    break
                try:
                    parts = self._router.recv_multipart(zmq.NOBLOCK, copy=True)
                except zmq.Again:
                    return n
                n += 1
                if len(parts) < 2:
                    self.commands_refused += 1
                    continue
                ident, body = parts[0], parts[-1]
                ack = self._answer(ident, body, handler)
                try:
                    self._router.send_multipart([ident, b"", _dumps(ack)], zmq.NOBLOCK)
                except (zmq.Again, zmq.ZMQError):
                    pass  # the client is gone or not reading: its ack is dropped, never queued
            if self._router.poll(0):
                self.budget_exhausted += 1
            return n
        finally:
            self._serve_max_s = max(self._serve_max_s, self._clock() - t0)

    def _answer(self, ident: bytes, body: bytes, handler: Callable[[dict], dict]) -> dict:
        """The ack for one message from client ``ident`` (counters updated)."""
        cmd, error = parse_command(body)
        if error is not None:
            self.commands_refused += 1
            return {"ok": False, "error": error}
        cid = cmd.pop("id", None)
        if cmd["op"] not in SAFE_OPS and not self._buckets.take(ident, self._clock()):
            self.commands_dropped += 1
            return {"ok": False, "op": cmd["op"], "id": cid,
                    "error": f"rate limited: more than {self.budget.rate_hz:g} commands/s "
                             f"from this client; not applied"}
        try:
            ack = dict(handler(cmd))
        except Exception as e:  # the core must answer, whatever the engine raised
            ack = {"ok": False, "op": cmd.get("op"), "error": f"{type(e).__name__}: {e}"}
        ack["id"] = cid
        self.commands_handled += 1
        return ack

    def stats(self) -> dict:
        """Command counters for telemetry (``serve_ms_max`` since the previous call)."""
        out = {"handled": self.commands_handled, "refused": self.commands_refused,
               "dropped": self.commands_dropped, "budget_exhausted": self.budget_exhausted,
               "serve_ms_max": self._serve_max_s * 1e3}
        self._serve_max_s = 0.0
        return out

    def close(self) -> None:
        for name in ("_pub", "_router"):
            s = getattr(self, name, None)
            if s is not None:
                s.close(0)
        if self._auth is not None:
            self._auth.stop()
            self._auth = None
        self._ctx.destroy(linger=0)


# --------------------------------------------------------------------------- client
class CoreClient:
    """A console's end of the channel.

    ``poll_telemetry`` and ``poll_frame`` never block and return the newest message (or None
    when nothing new arrived). ``command`` sends one command and waits for its ack.

    Parameters
    ----------
    address : str
        The core's address.
    authkey : bytes or None
        The core's shared secret, if it has one.
    """

    def __init__(self, address: str = DEFAULT_ADDRESS, authkey: bytes | None = None):
        self.address = parse_address(address)
        self._authkey = authkey
        self._ctx = zmq.Context()
        self._sub_t = self._sub(TOPIC_TELEMETRY)
        self._sub_f = self._sub(TOPIC_FRAME)
        self._dealer: zmq.Socket | None = None
        self._get_dealer()  # connect now, so the first command finds the link up
        self._ids = itertools.count(1)
        self.last_rx = -float("inf")  # time.monotonic() of the last telemetry
        self.decode_errors = 0

    def _secure(self, s: zmq.Socket) -> None:
        if self._authkey:
            spub, _ = curve_keys(self._authkey, "server")
            cpub, csec = curve_keys(self._authkey, "client")
            s.setsockopt(zmq.CURVE_SERVERKEY, spub)
            s.setsockopt(zmq.CURVE_PUBLICKEY, cpub)
            s.setsockopt(zmq.CURVE_SECRETKEY, csec)

    def _sub(self, topic: bytes) -> zmq.Socket:
        s = self._ctx.socket(zmq.SUB)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.CONFLATE, 1)
        s.setsockopt(zmq.RECONNECT_IVL, 200)
        s.setsockopt(zmq.RECONNECT_IVL_MAX, 1000)
        s.setsockopt(zmq.SUBSCRIBE, topic)
        self._secure(s)
        s.connect(self.address.telemetry)
        return s

    def _get_dealer(self) -> zmq.Socket:
        if self._dealer is None:
            d = self._ctx.socket(zmq.DEALER)
            d.setsockopt(zmq.LINGER, 0)
            d.setsockopt(zmq.IMMEDIATE, 1)
            d.setsockopt(zmq.RECONNECT_IVL, 200)
            self._secure(d)
            d.connect(self.address.commands)
            self._dealer = d
        return self._dealer

    def _latest(self, s: zmq.Socket) -> bytes | None:
        try:
            return s.recv(zmq.NOBLOCK)
        except zmq.Again:
            return None

    def poll_telemetry(self) -> dict | None:
        """The newest telemetry snapshot since the last call, or None."""
        msg = self._latest(self._sub_t)
        if msg is None:
            return None
        try:
            tel = json.loads(msg[1:])
        except ValueError:
            self.decode_errors += 1
            return None
        self.last_rx = time.monotonic()
        return tel

    def poll_frame(self) -> FramePacket | None:
        """The newest sonar frame since the last call, or None."""
        msg = self._latest(self._sub_f)
        if msg is None:
            return None
        try:
            return decode_frame(msg)
        except (ValueError, KeyError, TypeError):
            self.decode_errors += 1
            return None

    def telemetry_age(self) -> float:
        """Seconds since the last telemetry arrived (inf if never)."""
        return time.monotonic() - self.last_rx

    def command(self, cmd: dict, timeout_s: float = 1.0) -> dict:
        """Send one command and return the core's ack.

        Raises
        ------
        CommandTimeout
            No ack within ``timeout_s`` (the command socket is then replaced, so a late
            delivery cannot happen on the next call).
        """
        d = self._get_dealer()
        cid = next(self._ids)
        body = dict(cmd)
        body["id"] = cid
        deadline = time.monotonic() + timeout_s
        try:
            # IMMEDIATE: writable only once a connection (and its CURVE handshake) is up
            if not d.poll(int(timeout_s * 1000) + 1, zmq.POLLOUT):
                raise zmq.Again()
            d.send_multipart([b"", _dumps(body)], zmq.NOBLOCK)
        except zmq.Again:
            self._drop_dealer()
            raise CommandTimeout(f"core at {self.address} not connected; "
                                 f"{cmd.get('op')} not sent") from None
        while (left := deadline - time.monotonic()) > 0:
            if not d.poll(int(left * 1000) + 1):
                break
            parts = d.recv_multipart()
            try:
                ack = json.loads(parts[-1])
            except ValueError:
                self.decode_errors += 1
                continue
            if ack.pop("id", None) == cid:
                return ack
        self._drop_dealer()
        raise CommandTimeout(f"no answer from core at {self.address} to {cmd.get('op')} "
                             f"within {timeout_s:.1f} s")

    def _drop_dealer(self) -> None:
        if self._dealer is not None:
            self._dealer.close(0)
            self._dealer = None

    def close(self) -> None:
        """Close every socket and the context (idempotent; never waits on the network)."""
        self._drop_dealer()
        self._ctx.destroy(linger=0)
