"""The live Foxglove view: a running core's trial served over the Foxglove WebSocket protocol.

``sonarservo core ... --foxglove [PORT]`` (and ``sonarservo console --foxglove [PORT]``, for
the console's embedded core) serves, on ``ws://127.0.0.1:PORT`` (default 8765), the topics of
a trial recording with their schemas and message contents (docs/RECORDINGS.md): Foxglove opens
the trial live as it opens a recording, with the same layout (docs/foxglove-layout.json). The
server is foxglove-sdk's own (:func:`foxglove.start_server`, in Rust threads of its own); the
messages are built by the recording's one builder (:func:`core.recording.writer.item_messages`),
so the live view and the file never differ but in their log times (each takes the wall clock
when the loop handed the item over to it).

Read-only: the server advertises no capability (no client publish, no services, no
parameters), so the SDK refuses whatever a client would send, and nothing here holds a way to
command the engine: it only receives what the loop hands over. Loopback by default; any other
address only with the channel's authkey (:func:`core.channel.check_listen`, the one home of
that rule). The Foxglove protocol itself has neither encryption nor authentication: on a
non-loopback address anyone who reaches the port can watch (not command) the trial; across a
tether, prefer loopback and an SSH tunnel (docs/RECORDINGS.md).

Off the loop's critical path as the recorder is (:mod:`core.recording.writer`): the loop
thread only puts references on a bounded queue (nothing at all while no client subscribes to
anything); a thread of its own builds and publishes them in the loop's idle window
(:class:`core.recording.writer.LoopPaced`). Its worker thread runs SCHED_FIFO at a priority
below the loop's (``rt_priority``; the core gives 1 under its loop's 20): at normal priority,
on a loaded machine, other processes preempted it while it held the GIL the woken loop
needed, and the loop's period p99 grew by 0.2-1.5 ms (bench/bench_foxglove.py,
docs/PERFORMANCE.md); the loop still preempts it. A slow worker drops and counts (``dropped``,
``frames_dropped``: at most ``max_pending`` items and ``max_pending_frames`` frames wait); a
slow client loses its oldest messages in the SDK's per-client queue (``message_backlog_size``),
never the loop's time. Topics nobody subscribes to are not built (a frame's PNG is not encoded
while nobody watches the image). A client that subscribes late gets the configuration and the
frame transform on subscribing (the recording has them once, at its start), and the link
health at the next poll.

The drops show in the link health as device ``foxglove`` (``decode_errors`` = items dropped,
``detail`` = URL, subscriptions, drops): the console's link panel shows them.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from collections import deque
from typing import Any

from core import messages as M
from core.jsonable import jsonable
from core.channel import ChannelError, check_listen, parse_address
from core.recording import schemas as S
from core.recording import writer as W
from core.recording.base import FrameSelection

DEFAULT_PORT = 8765
MAX_PENDING = 2000        # items waiting to be built (about 10 s of a 40 Hz loop's)
MAX_PENDING_FRAMES = 2    # a live view wants the newest frame, not a backlog
BACKLOG = 256             # messages each client's queue in the SDK holds; the oldest go first
BATCH_S = 0.05            # the worker wakes this often (the live view's latency)
JOURNAL_KINDS = ("mode", "alert", "command", "segment", "step")


def parse_listen(text: str) -> tuple[str, int]:
    """``--foxglove``'s value: ``PORT`` (loopback), ``:PORT`` or ``HOST:PORT``.

    Raises
    ------
    ChannelError
        Naming the value and what was expected.
    """
    s = str(text).strip()
    if s.isdigit():
        s = f"127.0.0.1:{s}"
    try:
        a = parse_address(s)
    except ChannelError:
        raise ChannelError(f"--foxglove {text!r}: expected PORT or HOST:PORT (a SCENARIO goes "
                           "before --foxglove)") from None
    return a.host, a.port


def known_topics() -> dict[str, dict]:
    """Every topic a running core's recording has from its start, with its schema: the live
    view advertises them all at once (a topic advertised only once its first message comes
    would leave a layout's panel empty until then)."""
    topics = {S.POLL_TOPIC: S.POLL_CDR, S.IMAGE_TOPIC: S.COMPRESSED_IMAGE_SCHEMA, S.HEALTH_TOPIC: S.HEALTH_SCHEMA,
              S.TICK_TOPIC: S.TICK_CDR, S.FIX_TOPIC: S.FIX_CDR, S.SCENE_TOPIC: S.SCENE_UPDATE_SCHEMA,
              S.RETURNS_TOPIC: S.POINT_CLOUD_SCHEMA,
              S.CONFIG_TOPIC: S.CONFIG_SCHEMA, S.TF_TOPIC: S.FRAME_TRANSFORM_SCHEMA}
    for name, dev in S.SAMPLE_TOPICS.items():
        topics[f"{S.INPUT}/{dev}"] = S.SAMPLE_CDR.get(name) or S.SAMPLE_SCHEMAS[name]
    for kind in ("mode", "alert", "command"):
        topics[f"{S.PREFIX}/{kind}"] = S.LOG_SCHEMA
    for kind in JOURNAL_KINDS:
        topics[f"{S.JOURNAL}/{kind}"] = S.journal_schema(kind)
    return topics


class _Watchers:
    """The server's listener: which topics clients subscribe to (the SDK's threads call it)."""

    def __init__(self, live: "FoxgloveLive") -> None:
        self._live = live

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._live._subscribed(channel.topic, +1)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._live._subscribed(channel.topic, -1)


class FoxgloveLive(W.LoopPaced, FrameSelection):
    """A running core's trial served live over the Foxglove WebSocket protocol.

    Takes what a recorder takes (``write``, ``write_tick``, ``write_fix``, ``attach``, and the
    link's polls and health through :meth:`tap`) and hands every call on to :attr:`inner`,
    the core's recorder (None: none), so the engine keeps its one recorder slot.

    Parameters
    ----------
    host : str
        Where to listen: loopback, or any other address with ``authkey``.
    port : int
        TCP port (0: any free one; :attr:`port` says which).
    authkey : bytes or None
        The channel's shared secret (``--authkey-file``): required off loopback.
    max_pending, max_pending_frames : int
        Queue bounds (module docstring).

    Raises
    ------
    ChannelError
        A non-loopback host without a key, or the port cannot be bound.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, authkey: bytes | None = None,
                 max_pending: int = MAX_PENDING, max_pending_frames: int = MAX_PENDING_FRAMES,
                 rt_priority: int = 0) -> None:
        check_listen(host, authkey)
        import foxglove
        self.inner: Any = None
        self.host = host
        self.max_pending, self.max_pending_frames = int(max_pending), int(max_pending_frames)
        self._ctx = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._subs: dict[str, int] = {}
        self._watching = 0           # subscriptions, all topics (0: the loop queues nothing)
        self._resend: set[str] = set()
        for topic, schema in known_topics().items():
            self._channel(topic, schema)
        try:
            self._server = foxglove.start_server(
                name="sonarservo", host=host, port=int(port), capabilities=[], supported_encodings=[],
                server_listener=_Watchers(self), context=self._ctx, message_backlog_size=BACKLOG)
        except Exception as exc:  # noqa: BLE001 - the SDK's error (port taken, bad host)
            raise ChannelError(f"--foxglove: cannot listen on {host}:{port}: {exc}") from None
        self.port = int(self._server.port)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._pending = self._pending_frames = 0
        #: items the loop did not queue (queue full) and frames not queued (frame bound)
        self.dropped = self.frames_dropped = 0
        #: messages published; messages that could not be built (a bad record: ``error``)
        self.messages = self.errors = 0
        self.error: str | None = None
        self._engine: Any = None
        self._config_start: dict | None = None
        self._config_last: dict | None = None
        self._health_key: Any = None
        self._item_ns = 0
        self._seq = 0
        self.rate_hz = 0.0                    # messages published per second, last RATE_WINDOW_S
        self._rate_win: deque = deque()
        self._last_pub = time.monotonic()
        self._closed = False
        self.rt_priority = int(rt_priority)
        #: the worker thread's scheduling, once it started ("SCHED_FIFO N" or "normal")
        self.sched = "normal"
        self._thread = threading.Thread(target=self._run, name="core-foxglove", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # ------------------------------------------------------------------ loop thread (cheap)
    def _put(self, item: tuple) -> None:
        if self._watching <= 0 or self._closed:
            return  # nobody watches: nothing to build
        if self._pending >= self.max_pending:
            self.dropped += 1
            return
        self._pending += 1
        self._q.put((time.time_ns(), item))

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        """An engine record (:class:`core.recording.EngineRecorder` interface), handed on to
        :attr:`inner` too."""
        if self.inner is not None:
            self.inner.write(kind, t, payload)
        change = W.config_change(kind, t, payload, self._engine)
        if change is not None:
            self._config_last = change
            self._put(("config", t, change))
        if kind not in ("header", "summary"):
            self._put(("rec", kind, t, payload))

    def write_tick(self, t: float, parts: tuple, to_record: Any) -> None:
        """The tick (built in the worker thread, as the writer builds it)."""
        inner = self.inner
        if inner is not None:
            inner.write_tick(t, parts, to_record)
        self._tick_end = W._clock()
        self._put(("tick", t, parts, to_record))

    def write_fix(self, fix: Any, to_record: Any) -> None:
        """A wall fix (frozen), built in the worker thread."""
        inner = self.inner
        if inner is not None:
            inner.write_fix(fix, to_record)
        self._put(("fix", fix, to_record))

    def inputs(self, t: float, samples: list, armed: bool) -> None:
        """One poll's samples (the tap calls it); frames beyond the bound dropped and counted."""
        if self._watching <= 0 or self._closed:
            return
        keep, dropped, skipped = self.kept_frames(samples)   # every frame (frame_every 1) with a place
        self._put(("poll", t, bool(armed), keep, dropped, skipped))

    def _frame_place(self) -> bool:
        if self._pending_frames >= self.max_pending_frames:
            self.frames_dropped += 1
            return False
        self._pending_frames += 1
        return True

    def health(self, t: float, health: dict) -> None:
        """The link health when a flag changes (as recorded), and to a client that subscribes."""
        key = tuple((n, h.stale, h.connected, h.detail) for n, h in health.items())
        if key != self._health_key:
            self._health_key = key
            self._put(("health", t, dict(health)))

    def tap(self, link: Any) -> W.TapLink:
        """``link`` with its polls and health handed over (and the ``foxglove`` health row)."""
        return W.TapLink(link, self)

    def attach(self, engine: Any, source: dict | None = None) -> None:
        """The engine whose configuration the view shows (published now and to each client
        that subscribes to it later)."""
        self._engine = engine
        self._config_start = W.start_config(engine, source, (time.time_ns(), float(engine.t)), False)
        self._put(("config", engine.t, self._config_start))

    def link_health(self) -> M.LinkHealth:
        """The view as a link health row (``foxglove``): messages published per second, the age
        of the last, drops as ``decode_errors``; never
        stale or disconnected (the view is not a device the vehicle needs)."""
        drops = self.dropped + self.frames_dropped
        return M.LinkHealth("foxglove", self.rate_hz, time.monotonic() - self._last_pub, drops,
                            stale=False, connected=True,
                            detail=f"{self.url} {self._watching} subscriptions"
                                   + (f", {drops} dropped" if drops else ""))

    def status(self) -> dict:
        """The counters."""
        return {"url": self.url, "subscriptions": self._watching, "messages": self.messages,
                "dropped": self.dropped, "frames_dropped": self.frames_dropped, "errors": self.errors,
                "pending": self._pending, "sched": self.sched, "error": self.error}

    def close(self) -> None:
        """Stop the worker and the server; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._q.put(W._STOP)
        self._thread.join(timeout=2.0)
        try:
            self._server.stop()
        except Exception:  # noqa: BLE001 - already stopped
            pass

    # ------------------------------------------------------------------ worker thread
    def _subscribed(self, topic: str, d: int) -> None:
        n = max(0, self._subs.get(topic, 0) + d)
        self._subs[topic] = n
        self._watching = sum(self._subs.values())
        if d > 0 and topic in (S.TF_TOPIC, S.CONFIG_TOPIC):
            self._resend.add(topic)
        if d > 0 and topic == S.HEALTH_TOPIC:
            self._health_key = None  # the next poll's health goes out, changed or not

    def _wanted(self, topic: str) -> bool:
        return self._subs.get(topic, 0) > 0 or topic not in self._channels

    def _channel(self, topic: str, schema: dict) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove
            name, encoding, data, message_encoding = S.schema_record(schema)   # JSON, or CDR (the tick, ...)
            ch = self._channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=name, encoding=encoding, data=data),
                message_encoding=message_encoding, context=self._ctx)
        return ch

    def _publish(self, topic: str, schema: dict, msg: dict, ns: int) -> None:
        self._channel(topic, schema).log(W.message_bytes(msg), log_time=ns)
        self._seq += 1
        self.messages += 1
        self._last_pub = time.monotonic()

    def _log_ns(self, t: float | None) -> int:
        return self._item_ns

    def _resend_latched(self) -> None:
        """What the recording has once at its start, for a client that came later."""
        from core.recording import build as X
        while self._resend:
            topic = self._resend.pop()
            now = time.time_ns()
            if topic == S.TF_TOPIC:
                self._publish(S.TF_TOPIC, S.FRAME_TRANSFORM_SCHEMA, X.view_transform(now), now)
            else:
                for cfg in (self._config_start, self._config_last):
                    if cfg is not None:
                        self._publish(S.CONFIG_TOPIC, S.CONFIG_SCHEMA, jsonable(cfg), now)

    def _run(self) -> None:
        if self.rt_priority > 0:
            try:  # this thread only (Linux: a thread's own policy)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                self.sched = f"SCHED_FIFO {self.rt_priority}"
            except (AttributeError, OSError):
                pass
        while not self._stopping:
            W._sleep(max(0.0, self._batch_wake(W._clock() + BATCH_S) - W._clock()))
            try:
                self._resend_latched()
            except Exception as exc:  # noqa: BLE001 - counted, the view goes on
                self.errors += 1
                self.error = f"{type(exc).__name__}: {exc}"
            for self._item_ns, item in self._drained():
                try:
                    if self._watching > 0:
                        self._await_window()
                        for topic, schema, t, msg, ns in W.item_messages(
                                item, self._log_ns, self._await_window, want=self._wanted,
                                src="live", line=lambda: self._seq, png=True):
                            self._publish(topic, schema, msg, self._item_ns if ns is None else ns)
                except Exception as exc:  # noqa: BLE001 - a bad record: count, go on
                    self.errors += 1
                    self.error = f"{type(exc).__name__}: {exc}"
                finally:
                    self._pending_frames -= W.frames_in(item)
            now = time.monotonic()
            win = self._rate_win
            win.append((now, self.messages))
            while len(win) > 2 and now - win[0][0] > W.RATE_WINDOW_S:
                win.popleft()
            span = win[-1][0] - win[0][0]
            self.rate_hz = (win[-1][1] - win[0][1]) / span if span > 0 else 0.0


def from_option(value: str, authkey: bytes | None) -> tuple[str, int]:
    """``--foxglove``'s value checked before the core builds anything: (host, port), or
    :class:`ChannelError` naming the value, or the missing ``--authkey-file`` off loopback."""
    host, port = parse_listen(value)
    try:
        check_listen(host, authkey)
    except ChannelError as e:
        raise ChannelError(f"--foxglove {value}: {e}") from None
    return host, port


__all__ = ["DEFAULT_PORT", "FoxgloveLive", "from_option", "known_topics", "parse_listen"]
