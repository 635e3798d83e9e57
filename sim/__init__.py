"""sonarservo simulator: 6-DOF vehicle, world, waves, sensors, sonar images, virtual vehicle."""

import core.jitcache as _jitcache  # noqa: F401  (stale numba caches cleared first)


def simulate_open_loop(params, tau, duration, dt=None):
    """See :func:`sim.dynamics.simulate_open_loop`."""
    from sim.dynamics import simulate_open_loop as _f

    return _f(params, tau, duration, dt)
