"""What runs after a trial, beside ``core`` (the vehicle) and ``sim`` (the simulator).

The vehicle never runs any of it; it imports ``core`` and ``sim``, and neither of them imports
it (tests/test_arrows.py). The console imports only the player, through one module
(``console.source``).

* :mod:`tools.replay` -- ``sonarservo replay``: detection, fusion and control re-run open loop
* :mod:`tools.closed_loop` -- ``sonarservo replay --closed-loop``: a simulator recording re-run
* :mod:`tools.player` -- a recording played back as a live core (``console --replay``)
* :mod:`tools.identify` -- ``sonarservo identify``: the controller's model fitted (matplotlib plots)
* :mod:`tools.export` -- ``sonarservo export``: a recording's JSON-lines view; old dumps as MCAP
* :mod:`tools.jsonl` -- the reader of the JSON-lines dumps older versions wrote
* :mod:`tools.oculus_import` -- ``sonarservo import oculus``: device data wrapped as a recording
"""

import core.jitcache as _jitcache  # noqa: F401  (stale numba caches cleared first)
