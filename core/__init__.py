"""sonarservo core: detection, fusion, control, the real-time loop and the device links.

The core never imports Textual. It imports :mod:`sim` only lazily, at the edges
(``sonarservo run`` and the embedded simulator), so a vehicle computer can run
``sonarservo core --link LINK.toml`` without the simulator's dependencies being exercised.
"""
