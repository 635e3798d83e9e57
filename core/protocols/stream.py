"""Buffer bookkeeping shared by the incremental ``<Fmt>Stream`` parsers.

Every stream keeps the bytes not yet parsed in ``_buf`` and the counters the drivers and
``sonarservo decode`` report (``core/protocols/__init__.py``): ``errors``, ``skipped_bytes``,
``last_error``. The streams that wait for a length a header claims (PD0, Oculus) also look
ahead for a complete frame starting inside those bytes (a false sync); ``_look_ahead_due``
throttles that look-ahead.
"""
from __future__ import annotations

__all__ = ["ByteStream"]


class ByteStream:
    """Base of the incremental parsers: unparsed bytes and error counters.

    Attributes
    ----------
    errors : int
        Candidate frames (or lines) rejected: bad header, checksum or format.
    skipped_bytes : int
        Bytes discarded while resynchronising.
    last_error : str
        Text of the most recent rejection ("" if none).
    """

    def __init__(self):
        self._buf = bytearray()
        self.errors = 0
        self.skipped_bytes = 0
        self.last_error = ""
        self._la_len = 0  # buffer length at the last false-sync look-ahead

    def _error(self, msg: str, skipped: int = 0) -> None:
        """Count one error named ``msg``, whose ``skipped`` bytes are already out of ``_buf``."""
        self.errors += 1
        self.last_error = msg
        self.skipped_bytes += skipped

    def _reject(self, msg: str, n: int = 1) -> None:
        """Count one error named ``msg`` and drop the first ``n`` buffered bytes."""
        self._la_len = 0
        self._error(msg, n)
        del self._buf[:n]

    def _consume(self, n: int) -> None:
        """Drop the first ``n`` buffered bytes: a frame that decoded."""
        self._la_len = 0
        del self._buf[:n]

    def _skip(self, n: int) -> None:
        """Drop the first ``n`` buffered bytes (garbage before a sync, not an error)."""
        self._la_len = 0
        self.skipped_bytes += n
        del self._buf[:n]

    def _look_ahead_due(self) -> bool:
        """Throttle the false-sync look-ahead to when the buffer grew by 25 % (and at least
        64 bytes) since the last one, so feeding one byte at a time stays linear."""
        n = len(self._buf)
        if n < self._la_len + max(64, self._la_len // 4):
            return False
        self._la_len = n
        return True
