"""sonarservo core: detection, fusion, control, the real-time loop and the device links.

The core never imports Textual, :mod:`sim` or :mod:`console` (``tests/test_arrows.py``): what a
served core drives comes in through :class:`core.server.CoreParts`, and only the composition
root :mod:`sonarservo` hands it a simulator.
"""

from core import jitcache as _jitcache  # noqa: F401  (stale numba caches cleared first)
