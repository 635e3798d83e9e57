"""Plain helpers shared by the test modules (import as ``from helpers import ...``: pytest puts
``tests/`` on ``sys.path``)."""
from __future__ import annotations

import time


def wait_for(pred, timeout: float = 3.0, step: float = 0.01) -> bool:
    """Poll ``pred()`` every ``step`` s until it is true or ``timeout`` s have passed; the
    last answer, as a bool."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())
