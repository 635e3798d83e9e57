"""Flights and wrappers the tests and the benches share (one home each; import as ``from flights
import ...``: pytest puts ``tests/`` on ``sys.path``, a bench script puts it there itself).

- :class:`Polled`: the simulated link with the samples of a tick handed over by hand (a driver
  that polls the link itself, then lets a Python tick take the same samples);
- :func:`untimed`: an engine state's parts without their timing figures (to compare two flights);
- :func:`session_recording_begun_mid_step`: the core's session (test_engine_state's ``Session``)
  recording from the middle of a step test, after setpoints and a gain were set;
- :func:`selected_values`: the values of a parameter among the tests pytest is to run (a module
  fixture flies only the seeds of the tests selected: those marked slow left out).
"""
from __future__ import annotations

from typing import Any


class Polled:
    """The simulated link, its samples polled by the caller: ``pending`` (a tick's samples the
    caller polled itself) is what the engine's next ``poll`` returns, once; else the link's own
    ``poll``. Every other attribute is the link's."""

    def __init__(self, link) -> None:
        self.__dict__["_link"] = link
        self.__dict__["pending"] = None

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        p = self.__dict__["pending"]
        if p is None:
            return self._link.poll()
        self.__dict__["pending"] = None
        return p


def untimed(v: Any) -> Any:
    """An encoded state without its timing figures (a fix's ``compute_ms``), nested dicts and
    lists walked."""
    if isinstance(v, dict):
        return {k: untimed(x) for k, x in v.items() if k != "compute_ms"}
    if isinstance(v, list):
        return [untimed(x) for x in v]
    return v


def session_recording_begun_mid_step(tmp_dir):
    """The core's session (test_engine_state's ``Session``: paper-calm in a current) armed at
    0 s; at 4 s x_d 3.0 m, kv 12 and psi_d 10 deg set; at 5 s a step of x_d +0.3 m held 2 s; at
    5.5 s the record command (``Session.path``). Returns the session, recording, at 5.5 s."""
    from test_engine_state import Session
    s = Session(tmp_dir)
    s.cmd({"op": "arm"})
    s.run_to(4.0)
    s.cmd({"op": "set", "values": {"x_d": 3.0, "kv": 12.0, "psi_d_deg": 10.0}})
    s.run_to(5.0)
    s.cmd({"op": "step", "key": "x_d", "size": 0.3, "hold_s": 2.0})
    s.run_to(5.5)
    assert s.svc.handle({"op": "record", "path": s.path.name})["ok"]
    return s


def selected_values(request, test: str, param: str) -> tuple:
    """The values of the parameter ``param`` of the test function ``test`` (of the requesting
    module) among the tests this session is to run, in their order: what a module fixture that
    flies one run per value must fly (``-m "not slow"`` deselects the others before fixtures
    run)."""
    seen: list = []
    for item in request.session.items:
        if item.module is request.module and item.originalname == test:
            v = item.callspec.params[param]
            if v not in seen:
                seen.append(v)
    return tuple(seen)
