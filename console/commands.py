"""The console's outgoing commands: a queue in which STOP jumps ahead of everything queued.

The app's command worker (a Textual thread worker, :meth:`console.app.ConsoleApp.send_commands`)
takes them one at a time and waits for each ack off the UI thread; a STOP pressed while other
commands wait (a slow or silent core holds each up to its timeout) is the next one sent.
"""
from __future__ import annotations

import itertools
import queue
import threading

#: sent before anything else queued
URGENT_OPS = frozenset({"stop"})


class CommandQueue:
    """First in, first out, except :data:`URGENT_OPS` (STOP), which go ahead of the rest.

    Thread-safe: the UI thread puts, the command worker gets.
    """

    _CLOSED = (-1, 0, None)

    def __init__(self) -> None:
        self._q: queue.PriorityQueue = queue.PriorityQueue()
        self._order = itertools.count()
        self._lock = threading.Lock()
        self._closed = threading.Event()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def put(self, cmd: dict) -> None:
        """Queue ``cmd`` (a channel command dict, ``{"op": ..., ...}``)."""
        with self._lock:
            n = next(self._order)
        self._q.put((0 if cmd.get("op") in URGENT_OPS else 1, n, cmd))

    def get(self, timeout_s: float | None = None) -> dict | None:
        """The next command to send; None once closed, or after ``timeout_s`` with none."""
        try:
            _, _, cmd = self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if cmd is None:
            self._q.put(self._CLOSED)  # every later get sees it closed too
        return cmd

    def close(self) -> None:
        """Wake the worker for good: every ``get`` returns None from now on."""
        self._closed.set()
        self._q.put(self._CLOSED)
