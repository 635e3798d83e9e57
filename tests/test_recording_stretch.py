"""A recorded lockstep run in stretches (core.recording.stretch_tap): the recording is the
per-tick run's, message for message.

paper-waves (its current and waves) with a DVL lock loss of the campaign's kinds, at image
fidelity (a recording needs the images), flown recorded twice, ``stretch=False`` (every tick
the per-tick path, the tap's poll and the engine's ``write_tick``) and ``stretch=True`` (the
quiet ticks compiled, recorded from the kits' arrays), and once more in stretches with a ring
too small for a second of the run (the loop waits for the child, and frames go through the
pipe). The files are read with the mcap package's reader: the same messages on the same
topics in the same order, byte for byte but the wall-clock fields; the stretched recording
replays exactly; the recorder's counters are the same.
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from mcap.reader import make_reader

import core.recording.process as P
import sim.stretch as stretch_mod
from core.engine import Engine
from core.recording import EngineRecorder, cdr
from core.recording import schemas as S
from core.recording.stretch_tap import kinds_key, kinds_of_key
from sim.experiments.run import run_scenario
from sim.scenario import BUILTINS, build, load_scenario, parse_scenario
from tools.replay import load_inputs, replay

SECONDS = 20.0
#: paper-waves with a DVL lock loss (sim.faults' ``dvl_lock_loss``, a kind of the campaign's
#: draw) from 3 s for 1.5 s
SCENARIO = BUILTINS["paper-waves"] + """
[[faults]]
kind = "dvl_lock_loss"
start_s = 3.0
duration_s = 1.5
rearm_after_s = 1.0
"""
#: the wall-clock fields of a message (a log message's stamp and its line, the message's
#: number in the file, which counts the recorder's status messages before it; the clock's
#: anchor, the file's path, the fix's compute time) and the recorder's own status topic (the
#: child's counters as its wall time goes): not compared
WALL = re.compile(rb'"timestamp":\{"sec":\d+,"nsec":\d+\}|"wall_ns":\d+|"file":"[^"]*"'
                  rb'|"line":\d+|"compute_ms":[-0-9.e+]+')
STATUS_TOPIC = "/sonarservo/recorder"
#: the same in a CDR message (format 3): the image's stamp (its header's sec and nanosec, after
#: the encapsulation header), the fix's compute_ms (a float64 of its head)
_AT = 4 + 8 * cdr.FIX_FLOATS.index("compute_ms")
CDR_WALL = {S.IMAGE_TOPIC: (4, 12), S.FIX_TOPIC: (_AT, _AT + 8)}


def _messages(path) -> list:
    """(topic, log time from the first message's, data without its wall-clock fields) per
    message, in the file's order, but the recorder's status messages (as many as the child's
    wall time made)."""
    out = []
    with open(path, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            data = bytes(m.data)
            if channel.topic in CDR_WALL:   # a CDR message's wall-clock bytes (format 3)
                a, b = CDR_WALL[channel.topic]
                data = data[:a] + data[b:]
            out.append((channel.topic, m.log_time, WALL.sub(b"", data)))
    t0 = out[0][1]
    return [(topic, t - t0, data) for topic, t, data in out if topic != STATUS_TOPIC]


def _fly(path, stretch: bool, monkeypatch=None, ring_bytes: int | None = None,
         kept_long: bool = False) -> tuple:
    """The recorded run; its summary and the recorder's counters at its end. With a ring of
    ``ring_bytes``, the child stopped once ready until the loop first waits for its room (a
    child ready at once keeps pace with the loop even through a small ring). ``kept_long``:
    no hand-over but the close's (``HAND_OVER_S``, ``HAND_OVER_TICKS`` beyond the run) and
    stretches of at most 40 ticks, so that the tap's block, room for two stretches, fills
    again and again with the ticks kept and is written into the ring for want of room
    (``StretchTap.ticks``; counted in the summary's ``block_writes``)."""
    import os
    import signal
    import threading
    from helpers import wait_for
    made = []
    init = P.ProcessRecorder.__init__

    def keep(self, *a, **kw):
        init(self, *a, **kw)
        made.append(self)
        if ring_bytes is not None:
            assert self.ready.wait(30.0)
            os.kill(self._proc.pid, signal.SIGSTOP)

            def go_on_once_waited() -> None:
                wait_for(lambda: self.ring_waits > 0, 120.0)
                os.kill(self._proc.pid, signal.SIGCONT)
            threading.Thread(target=go_on_once_waited, daemon=True).start()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(P.ProcessRecorder, "__init__", keep)
        if ring_bytes is not None:
            mp.setattr(P, "RING_BYTES", ring_bytes)
        writes = []
        if kept_long:
            from core.recording import stretch_tap as ST
            mp.setattr(P, "HAND_OVER_S", 1e9)
            mp.setattr(P, "HAND_OVER_TICKS", 10 ** 9)
            mp.setattr(stretch_mod, "STRETCH_MAX", 40)
            ticks = ST.StretchTap.ticks

            def counted(tap, *a, **kw):
                held = tap._held
                ticks(tap, *a, **kw)
                if tap._held < held + 1:   # (its entry and those before written: no room)
                    writes.append(held)
            mp.setattr(ST.StretchTap, "ticks", counted)
        s = run_scenario(parse_scenario(SCENARIO, "waves-dvl-loss", "test"), 1, SECONDS,
                         record=str(path), keep_series=False, stretch=stretch)["summary"]
        s["block_writes"] = writes
    return s, made[-1].status(), made[-1].ring_waits


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("recorded")
    runs = {}
    for name, stretch, ring in (("per_tick", False, None), ("stretched", True, None),
                                ("small_ring", True, 1 << 16), ("kept_long", True, None)):
        path = d / f"{name}.mcap"
        summary, status, waits = _fly(path, stretch, ring_bytes=ring, kept_long=name == "kept_long")
        with open(path, "rb") as f:
            n_status = sum(1 for _, ch, _ in make_reader(f).iter_messages() if ch.topic == STATUS_TOPIC)
        runs[name] = {"path": path, "summary": summary, "status": status, "waits": waits,
                      "messages": _messages(path), "status_messages": n_status}
    return runs


def test_stretched_run_really_ran_in_stretches_through_its_fault(flown):
    st = flown["stretched"]["summary"]["stretch"]
    assert st["share"] > 0.15 and st["stretches"] >= 10, st   # (image fidelity: captures break them)
    assert st["python_ticks"].get("fault", 0) >= 50, st   # (the DVL's loss: per tick)
    assert flown["per_tick"]["summary"]["stretch"]["share"] == 0.0


@pytest.mark.parametrize("run", ["stretched", "small_ring", "kept_long"])
def test_stretched_recording_is_the_per_tick_ones_message_for_message(flown, run):
    a, b = flown["per_tick"]["messages"], flown[run]["messages"]
    assert [m[0] for m in a] == [m[0] for m in b]       # the same topics in the same order
    differ = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
    assert differ == [], (f"{len(differ)} messages differ, the first: {a[differ[0]][:2]} "
                          f"{a[differ[0]][2][:200]!r} != {b[differ[0]][2][:200]!r}")
    ticks = sum(1 for m in a if m[0] == "/sonarservo/tick")
    assert ticks == int(SECONDS * 50)


def test_ticks_kept_until_the_tap_block_had_no_room_are_written_in_their_place(flown):
    # (the file the per-tick run's, message for message: the test above; here that the
    # block's want of room, not a hand-over, wrote what was kept, its stretches before it
    # among them: the other writes are the journal's records and the broken ticks' polls)
    writes = flown["kept_long"]["summary"]["block_writes"]
    assert writes and min(writes) >= 1, writes


def test_small_ring_made_the_loop_wait_for_the_child(flown):
    assert flown["small_ring"]["waits"] > 0
    assert flown["stretched"]["waits"] == 0


def test_recorder_counters_the_same_with_stretches(flown):
    # (the messages counted but the recorder's own status messages: the file's others)
    keys = ("frames", "frames_dropped", "records_dropped", "messages_lost", "failure")
    a = {k: flown["per_tick"]["status"][k] for k in keys}
    for run in ("per_tick", "stretched", "small_ring", "kept_long"):
        status = flown[run]["status"]
        assert status["messages"] - flown[run]["status_messages"] == len(flown["per_tick"]["messages"])
        assert {k: status[k] for k in keys} == a
    assert a["records_dropped"] == 0 and a["failure"] is None and a["frames"] > 0


def test_stretched_recording_replays_exactly(flown):
    rep = replay(load_inputs(flown["stretched"]["path"]))
    assert rep["exact"], rep["differences"]


def test_the_taps_writers_were_loaded_ahead_with_the_types_of_the_loops_calls(flown):
    """``stretch_tap.warm`` (run_scenario's, before the loop is timed) loads the tap's compiled
    writers with the argument types the recorded loop's calls give them: the runs above added
    no signature of their own (a second one is a load, ~10 ms and ~1 000 minor faults, inside
    the recorded loop: docs/PERFORMANCE.md, rec, session 20)."""
    from core.recording import stretch_tap as ST
    assert flown["stretched"]["status"]["frames"] > 0   # (the runs wrote through the tap)
    assert len(ST.ring_rows_nb.signatures) == 1, ST.ring_rows_nb.signatures
    assert len(ST.ring_poll_nb.signatures) == 1, ST.ring_poll_nb.signatures
    ST.warm()   # (warm again: the same types, nothing new loaded)
    assert len(ST.ring_rows_nb.signatures) == len(ST.ring_poll_nb.signatures) == 1


def test_a_recorded_run_warms_its_recorder_before_its_loop_is_timed(tmp_path, monkeypatch):
    import sim.experiments.run as R
    calls = []
    warm, loop = P.ProcessRecorder.warm, R.run_lockstep
    monkeypatch.setattr(P.ProcessRecorder, "warm", lambda self: (calls.append("warm"), warm(self)))
    monkeypatch.setattr(R, "run_lockstep", lambda *a, **kw: (calls.append("loop"), loop(*a, **kw))[1])
    run_scenario(load_scenario("paper-calm"), 3, 1.0, record=str(tmp_path / "r.mcap"), keep_series=False)
    assert calls == ["warm", "loop"]


def test_kinds_key_names_each_poll_of_rows_by_its_kinds_in_order():
    assert kinds_of_key(kinds_key((1.0, 2.0, 0.0, 3.0))) == (1.0, 2.0, 0.0, 3.0)
    assert kinds_key((1.0, 2.0)) != kinds_key((2.0, 1.0))
    assert kinds_key((0.0,) * 23) == -1.0     # (longer than a key holds: the per-tick way)


def test_a_recorder_that_cannot_tap_stretches_gets_every_tick_one_by_one():
    """A recorder that needs every tick's objects (an in-memory EngineRecorder: no stretch
    tap) has every tick in its records: no stretch, the per-tick path whole."""
    class Kept(EngineRecorder):
        def __init__(self):
            self.kinds = []

        def write(self, kind, t, payload=None):
            self.kinds.append(kind)
    _, link, cfg = build(load_scenario("paper-calm"), 3, fidelity="fix")
    kept = Kept()
    eng = Engine(link, cfg, recorder=kept)
    eng.command({"op": "arm"})
    st = stretch_mod.StretchStats()
    n = stretch_mod.run_lockstep(eng, link, 3.0, stretch=True, stats=st)
    assert st.stretched == 0 and st.python == {"no stretch": n}
    assert kept.kinds.count("tick") == n == 150


def test_the_taps_quick_health_check_says_true_only_when_health_would_record_nothing(tmp_path):
    """The engine's 4 Hz check asks the link's ``health_ok`` first; through the recorder's tap
    it is True only when ``health()`` would find every device good AND record nothing: after
    a recorded stale DVL row the next good health must be read (and recorded) the long way."""
    _, link, cfg = build(load_scenario("paper-calm"), 3, fidelity="fix")
    rec = P.ProcessRecorder(tmp_path / "h.mcap")
    try:
        tap = rec.tap(link)
        for _ in range(50):
            link.advance(cfg.period_s)
            link.poll()
            link.send_tau(np.zeros(4))
        h = link.health()
        rec.health(link.now(), {**h, "dvl": dataclasses.replace(h["dvl"], stale=True)})
        assert link.health_ok() is True             # every device fresh now ...
        assert tap.health_ok() is False             # ... but the recorder has a change to record
        assert not any(h.stale for h in tap.health().values())   # (recorded: all good)
        assert tap.health_ok() is True              # nothing to record: the quick way
        rec._status = {**rec._status, "failure": "recording stopped: test"}
        assert tap.health_ok() is False             # the recorder's own row stale: the long way
    finally:
        rec.close()
