"""The serial line of the virtual vehicle's devices: a pseudo-terminal under a stable symlink."""
from __future__ import annotations

import errno
import os
import threading
import tty
from pathlib import Path


class PtyDevice:
    """The device end of a serial line: a pseudo-terminal published under a stable symlink.

    ``link`` points at the pty's slave (like ``/dev/serial/by-id``); the driver opens the
    link. :meth:`unplug` closes the pty (the driver's reads fail, as when a USB adapter is
    pulled) and removes the link; :meth:`replug` makes a new pty and points the link at it.
    Writes never block: with nobody reading, bytes are dropped like on a real line.
    """

    def __init__(self, link: str | os.PathLike) -> None:
        self.link = Path(link)
        self._lock = threading.Lock()
        self.master: int | None = None
        self._slave: int | None = None
        self.dropped = 0
        self.replug()

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def replug(self) -> None:
        with self._lock:
            if self.master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            tmp = self.link.with_name(self.link.name + ".new")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            os.symlink(os.ttyname(slave), tmp)
            os.replace(tmp, self.link)
            self.master, self._slave = master, slave

    def unplug(self) -> None:
        with self._lock:
            if self.master is None:
                return
            try:
                self.link.unlink()
            except FileNotFoundError:
                pass
            os.close(self.master)
            os.close(self._slave)
            self.master = self._slave = None

    def write(self, data: bytes) -> int:
        """Send bytes to the host; returns how many were accepted (0 when unplugged or full)."""
        with self._lock:
            if self.master is None:
                return 0
            try:
                n = os.write(self.master, data)
            except BlockingIOError:
                n = 0
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF):
                    n = 0
                else:
                    raise
        self.dropped += len(data) - n
        return n

    def read(self) -> bytes:
        """Bytes the host sent since the last call (b"" if none)."""
        with self._lock:
            if self.master is None:
                return b""
            try:
                return os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return b""

    def close(self) -> None:
        self.unplug()
