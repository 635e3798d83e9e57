"""What reaches the main screen from the core: Textual messages posted by the app's poller
(telemetry, frames, a silent or exited core) and by its command worker (the core's acks).

The app owns the link to the core (:class:`core.channel.CoreClient`); the main screen owns
what is shown. Replays (tests/test_console_snapshot.py) post the same messages.
"""
from __future__ import annotations

from typing import Any

from textual.message import Message


class TelemetryReceived(Message):
    """One telemetry snapshot from the core (the dict of ``core.engine.Engine.telemetry``)."""

    def __init__(self, telemetry: dict) -> None:
        super().__init__()
        self.telemetry = telemetry


class FrameReceived(Message):
    """The newest sonar frame with its fix (a :class:`core.channel.FramePacket`)."""

    def __init__(self, frame: Any) -> None:
        super().__init__()
        self.frame = frame


class CoreLost(Message):
    """No telemetry for ``silent_s`` seconds from a core that was sending it."""

    def __init__(self, silent_s: float) -> None:
        super().__init__()
        self.silent_s = silent_s


class CoreExited(Message):
    """The embedded core's process ended with ``returncode``; its log is at ``log``."""

    def __init__(self, returncode: int, log: str | None) -> None:
        super().__init__()
        self.returncode, self.log = returncode, log


class CommandAnswered(Message):
    """The core's ack to ``command`` (or the channel's failure, as an ack with ok False)."""

    def __init__(self, command: dict, ack: dict) -> None:
        super().__init__()
        self.command, self.ack = command, ack
