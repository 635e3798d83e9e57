"""Snapshots of the main screen, made deterministic by replaying recorded channel traffic.

``tests/data/paper_calm_seed1.replay.gz`` holds the channel messages (the exact wire bytes:
``T`` + JSON telemetry, ``F`` + frame) of a real engine on the paper-calm simulator at seed 1,
run in lockstep: telemetry every 0.2 s of simulated time for 25 s, then the last sonar frame.
Wall-clock figures (loop compute times, fix compute_ms) are replaced by fixed values. It is a
recording, not regenerated per run, so the screens do not move when the simulator is retuned;
``test_recording_matches_the_engine_telemetry_schema`` catches schema drift. Regenerate with
``.venv/bin/python tests/test_console_snapshot.py --record`` (then ``--snapshot-update``).
The app is fed through the same entry points its poll timer uses.
"""
from __future__ import annotations

import gzip
import json
import math
import struct
import sys
from pathlib import Path

import pytest

from console.app import ConsoleApp
from core.channel import TOPIC_FRAME, TOPIC_TELEMETRY, decode_frame
from core.server import frame_message, make_engine

REPLAY = Path(__file__).parent / "data" / "paper_calm_seed1.replay.gz"

LOOP = {"rate_hz": 50.0, "period_ms_mean": 20.0, "period_ms_p99": 20.0, "period_ms_max": 20.0,
        "compute_ms_mean": 1.2, "compute_ms_p99": 4.5, "compute_ms_max": 6.0, "overruns": 0}
SERVER = {"wall_period_ms_mean": 20.0, "wall_period_ms_p99": 21.0, "wall_period_ms_max": 23.0, "n": 500}


class ReplaySource:
    """Stands in for CoreClient: the recorded session is pushed into the app directly."""

    def poll_telemetry(self):
        return None

    def poll_frame(self):
        return None

    def telemetry_age(self) -> float:
        return 0.0

    def command(self, cmd, timeout_s=1.0):
        return {"ok": False, "op": cmd.get("op"), "error": "replay: no core"}


def record(path: Path = REPLAY, seconds: float = 25.0, every_s: float = 0.2) -> None:
    """Run the real engine in lockstep and write its channel messages to ``path``."""
    from core.clock import run_lockstep
    engine, link, _ = make_engine("paper-calm", None, 1, None)
    assert engine.command({"op": "arm"})["ok"]
    msgs = []
    for _ in range(int(round(seconds / every_s))):
        run_lockstep(engine, link, every_s)
        tel = engine.telemetry()
        tel["loop"], tel["server"] = dict(LOOP), dict(SERVER)
        if tel.get("fix"):
            tel["fix"]["compute_ms"] = 2.0
        msgs.append(TOPIC_TELEMETRY + json.dumps(tel).encode())
    fid, frame, fix = engine.latest_frame()
    fd = engine._fix_dict(fix)
    fd["compute_ms"] = 2.0
    msgs.append(frame_message(fid, frame, fix, fd))
    link.close()
    blob = b"".join(struct.pack(">I", len(m)) + m for m in msgs)
    path.write_bytes(gzip.compress(blob, mtime=0))


def load(path: Path = REPLAY) -> tuple[list[dict], object]:
    """(telemetry snapshots, last FramePacket) from a recording."""
    raw = gzip.decompress(path.read_bytes())
    tels, frame, i = [], None, 0
    while i < len(raw):
        (n,) = struct.unpack(">I", raw[i:i + 4])
        m = raw[i + 4:i + 4 + n]
        i += 4 + n
        if m.startswith(TOPIC_TELEMETRY):
            tels.append(json.loads(m[1:]))
        elif m.startswith(TOPIC_FRAME):
            frame = decode_frame(m)
    return tels, frame


@pytest.fixture(scope="module")
def recording():
    tels, packet = load()
    assert tels[-1]["mode"] == "SERVOING" and abs(tels[-1]["estimate"]["x"] - 2.5) < 0.2
    return tels, packet


def test_recording_matches_the_engine_telemetry_schema(recording):
    from core.clock import run_lockstep
    engine, link, _ = make_engine("paper-calm", None, 1, None)
    engine.command({"op": "arm"})
    run_lockstep(engine, link, 1.0)
    fresh = engine.telemetry()
    link.close()
    rec = recording[0][-1]
    assert set(fresh) <= set(rec), f"telemetry keys not in the recording: {set(fresh) - set(rec)}"
    for block in ("estimate", "setpoint", "gains", "errors", "loop"):
        assert set(fresh[block]) <= set(rec[block]), block


def _replay(recording, alternatives=False):
    tels, packet = recording

    async def run_before(pilot):
        app = pilot.app
        for tel in tels:
            app.ingest_telemetry(tel)
        app.ingest_frame(packet)
        if alternatives:
            await pilot.press("o")
        await pilot.pause()
    return run_before


def _app():
    return ConsoleApp(ReplaySource(), "replay paper-calm seed 1", poll=False)


def test_main_screen_160x50(snap_compare, recording):
    assert snap_compare(_app(), terminal_size=(160, 50), run_before=_replay(recording))


def test_main_screen_with_lsq_and_hough_fits_160x50(snap_compare, recording):
    assert snap_compare(_app(), terminal_size=(160, 50), run_before=_replay(recording, True))


def test_main_screen_degrades_at_80x24(snap_compare, recording):
    assert snap_compare(_app(), terminal_size=(80, 24), run_before=_replay(recording))


def test_recorded_fix_is_drawn_where_the_fan_geometry_puts_it(recording):
    """The wall line of the fix passes through the fan at the fix's range on the centre beam."""
    from console.widgets.sonar import FanGeometry, wall_line_points
    _, packet = recording
    geo = FanGeometry(88, 35, packet.bearings, packet.range_start, packet.bin_m, packet.image.shape[0])
    X, Y = wall_line_points(packet.fix["x"], packet.fix["psi"], geo)
    i = int(abs(Y).argmin())
    assert abs(Y[i]) < 0.05
    assert X[i] == pytest.approx(packet.fix["x"] / math.cos(packet.fix["psi"]), abs=0.05)


if __name__ == "__main__" and "--record" in sys.argv:
    record()
    print(f"wrote {REPLAY} ({REPLAY.stat().st_size} bytes)")
