"""A recording disk that fills during a trial: the recording stops and says so, the loop and
the process run on, what was written stays readable, and the core still stops cleanly.

Two disks: a simulated one (a real file whose writes fail with ENOSPC past a byte budget, for
an engine in this process), and a real one: a small tmpfs mounted for the test (needs root;
skipped without), under a real `sonarservo core` process stopped with SIGTERM and SIGINT.
"""
from __future__ import annotations

import errno
import io
import os
import re
import signal
import subprocess
import uuid
from pathlib import Path

import pytest

from core.channel import CoreClient
from core.clock import run_lockstep
from core.engine import Engine
from core.recording import schemas as S
from core.recording import writer as W
from core.recording.reader import read_recording
from core.recording.recover import is_finished, marker_path, recover
from core.server import start_core_process
from helpers import wait_for
from sim.scenario import build, load_scenario

ALERT = re.compile(r"recording stopped: disk full \(ENOSPC\) writing (?P<file>\S+); "
                   r"last good sample at t = (?P<t>[0-9.]+) s")


class SimulatedFullDisk(io.FileIO):
    """A real file on a disk simulated to hold ``capacity`` bytes: a write past them writes
    what still fits and raises ``OSError(ENOSPC)``, as a full file system does."""

    def __init__(self, path: str, mode: str, capacity: int) -> None:
        super().__init__(path, mode.replace("b", ""))
        self.capacity = capacity

    def write(self, b) -> int:
        room = self.capacity - self.tell()
        if len(b) > room:
            if room > 0:
                super().write(bytes(b[:room]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.name)
        return super().write(b)


def _core_times(rec) -> list[float]:
    return [float(m.data["t"]) for m in rec.messages
            if isinstance(m.data.get("t"), (int, float)) and not isinstance(m.data.get("t"), bool)]


def test_a_full_disk_stops_the_recording_with_an_alert_the_loop_runs_on_and_the_file_reads(tmp_path, monkeypatch):
    path = tmp_path / "trial.mcap"
    disks = []

    def open_on_the_simulated_disk(p, mode):
        disks.append(SimulatedFullDisk(p, mode, capacity=1 << 40))
        return io.BufferedWriter(disks[-1])
    monkeypatch.setattr(W, "_open_output", open_on_the_simulated_disk)
    sim, link, cfg = build(load_scenario("paper-calm"), 1)
    rec = W.McapRecorder(path)
    eng = Engine(rec.tap(link), cfg, recorder=rec)
    rec.attach(eng, {"scenario": "paper-calm", "seed": 1})
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 1.0)
    assert wait_for(lambda: rec.last_good_t is not None and rec._pending == 0, timeout=30.0)
    disks[0].capacity = disks[0].tell() + 50_000     # the disk fills: less room than a sonar frame takes

    def run_until_failed() -> bool:
        run_lockstep(eng, link, 0.2)
        return rec.failure is not None
    assert wait_for(run_until_failed, timeout=120.0, step=0.0)
    run_lockstep(eng, link, 0.5)                      # the loop sees the health row (4 Hz)
    h = rec.link_health()
    assert h.stale and h.connected                    # a failed recording is no reason to stop steering
    alerts = [a["text"] for a in eng.alerts if "recording stopped" in a["text"]]
    assert len(alerts) == 1, list(eng.alerts)
    m = ALERT.search(alerts[0])
    assert m and m["file"] == str(path), alerts[0]
    t_good = float(m["t"])
    assert t_good == pytest.approx(rec.last_good_t, abs=0.005) and 0 < t_good < eng.t
    # from then on nothing is written and everything is counted as dropped, tick after tick
    written, dropped = rec.messages, rec.frames_dropped + rec.records_dropped
    t_before = eng.t
    run_lockstep(eng, link, 2.0)
    ticks = round((eng.t - t_before) * cfg.control_rate_hz)
    assert rec.messages == written
    assert rec.frames_dropped + rec.records_dropped - dropped >= 2 * ticks   # its poll and its tick, at least
    assert rec.frames_dropped >= 3                   # paper-calm's 2 Hz frames among them
    assert eng.mode == "SERVOING"                    # the trial goes on
    rec.close()                                      # does not raise; the marker stays
    assert rec.failure.startswith("recording stopped: disk full (ENOSPC)")
    assert marker_path(path).exists() and not is_finished(path)
    # what was written before reads back, up to the last good sample's time
    got = read_recording(path)
    assert got.cut and not got.finished
    assert max(_core_times(got)) == pytest.approx(t_good, abs=0.005)
    assert len(got.messages) == written
    ticks_read = [m.data["t"] for m in got.topic("/sonarservo/tick")]
    assert ticks_read == sorted(ticks_read) and ticks_read[-1] > t_good - 1.0


def test_the_recorder_status_row_is_stamped_with_the_samples_it_follows_not_a_loop_running_ahead(tmp_path):
    """A lockstep loop runs ahead of its writer: the recorder's own status row takes the core
    time the writer has reached (the samples before it), never the engine's time now. Stamped
    ahead (t = 2.54 s after ticks ending at 1.0 s, CI at e923bf7), it made the full-disk alert's
    "last good sample" 1.5 s later than anything the file holds, and put log times out of order."""
    sim, link, cfg = build(load_scenario("paper-calm"), 1)
    rec = W.McapRecorder(tmp_path / "ahead.mcap", lossless=True)
    eng = Engine(rec.tap(link), cfg, recorder=rec)
    rec.attach(eng, {"scenario": "paper-calm", "seed": 1})
    run_lockstep(eng, link, 0.5)
    assert wait_for(lambda: rec._pending == 0, timeout=30.0)
    t_samples = eng.t
    rows_before = rec._status_rows
    eng.t = t_samples + 40.0                   # the loop 40 s ahead of what the writer has
    assert wait_for(lambda: rec._status_rows > rows_before, timeout=30.0)   # one a second
    rec.close()
    got = read_recording(tmp_path / "ahead.mcap")
    rows = got.topic(S.RECORDER_TOPIC)
    assert rows, "no recorder status row was written"
    assert all(r.data["t"] <= t_samples + 1e-9 for r in rows), [r.data["t"] for r in rows]
    assert max(_core_times(got)) == pytest.approx(t_samples, abs=1e-9)
    assert rec.last_good_t == pytest.approx(t_samples, abs=1e-9)


def test_the_recorder_health_row_rate_is_messages_written_per_second(tmp_path, monkeypatch):
    """The row's rate_hz is a rate over a window: the writer's batches on an injected clock,
    60 messages a second for 4 s read 60 Hz, then none for 4 s read 0 (not a running count)."""
    rec = W.McapRecorder(tmp_path / "r.mcap")
    rec.close()                             # its thread gone: the test drives the batches
    rec._rate_win.clear()
    clock = [100.0]
    for k in range(41):                     # 4 s of batches every 0.1 s, 6 messages each
        rec._made += 6
        rec._rate(clock[0])
        clock[0] += 0.1
    assert rec.rate_hz == pytest.approx(60.0, rel=1e-6)
    assert rec.link_health().rate_hz == pytest.approx(60.0, rel=1e-6)
    for k in range(40):
        rec._rate(clock[0])
        clock[0] += 0.1
    assert rec.rate_hz == 0.0


def _tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", f"sonarservo-test-{uuid.uuid4().hex[:6]}",
                        str(where)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({r.stderr.strip() or r.returncode}): needs root")


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs needs root")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_core_recording_onto_a_full_disk_alerts_counts_and_exits_0(tmp_path, sig):
    """A real `sonarservo core --record` onto a 1 MB tmpfs: the disk fills within seconds;
    the operator's alert says so with the last good time, the recorder's row is stale with a
    rate falling to 0, dropped climbs while messages stay put, the loop runs on; SIGTERM or
    SIGINT then stops it with status 0 and no traceback; the file reads up to the last good
    sample and, once the disk has room again, `recover` finishes it. (The counts and the rate
    are followed under SIGTERM only: the two differ only in the signal.)"""
    disk = tmp_path / "disk"
    _tmpfs(disk, "1m")
    path = disk / "trial.mcap"
    log = tmp_path / "core.log"
    proc = None
    try:
        proc, address = start_core_process("paper-calm", arm=True, speed=1.0, log_path=log,
                                           extra=["--record", str(path), "--record-dir", str(disk)])
        client = CoreClient(address)
        latest: dict = {}
        rates = []

        def poll() -> dict:
            tel = client.poll_telemetry()
            if tel is not None:
                latest.update(tel)
                row = (tel.get("links") or {}).get("recorder")
                if row:
                    rates.append(row["rate_hz"] or 0.0)
            return latest
        try:
            def failed() -> bool:
                tel = poll()
                return bool((tel.get("recorder") or {}).get("failure")) and any(
                    "recording stopped" in a["text"] for a in tel.get("alerts", []))
            assert wait_for(failed, timeout=90.0), log.read_text()
            alert = next(a["text"] for a in latest["alerts"] if "recording stopped" in a["text"])
            m = ALERT.search(alert)
            assert m and Path(m["file"]) == path, alert
            row, rb = latest["links"]["recorder"], latest["recorder"]
            assert row["stale"] and row["connected"] and ALERT.search(row["detail"])
            assert rb["last_good_t"] == pytest.approx(float(m["t"]), abs=0.005)
            written, dropped, t_fail = rb["messages"], rb["dropped"], latest["t"]
            if sig == signal.SIGTERM:
                assert wait_for(lambda: poll()["t"] >= t_fail + 1.0, timeout=60.0)
                assert latest["recorder"]["messages"] == written
                assert latest["recorder"]["dropped"] >= dropped + 50   # 1 s of ticks, each poll and tick
                assert latest["links"]["recorder"]["decode_errors"] >= dropped + 50  # the link panel's column
                assert wait_for(lambda: (poll()["links"]["recorder"]["rate_hz"] or 0.0) == 0.0, timeout=30.0)
                assert latest["mode"] == "SERVOING"                    # the trial went on
        finally:
            client.close()
        os.kill(proc.pid, sig)
        assert proc.wait(timeout=30) == 0, log.read_text()
        out = log.read_text()
        assert "Traceback" not in out and "OSError" not in out, out
        assert f"{path} is unfinished: `sonarservo recover {path}`" in out, out
        got = read_recording(path)
        assert got.cut and not got.finished and got.topic("/sonarservo/tick")
        assert max(_core_times(got)) == pytest.approx(float(m["t"]), abs=0.005)
        # the rate it showed while recording is the file's: messages per second over the last
        # 2 s of log time (the wall clock; less if the file is shorter) before the disk filled,
        # within a factor of 2
        first, last = min(msg.log_time for msg in got.messages), max(msg.log_time for msg in got.messages)
        span = min(2e9, last - first)
        ref = sum(1 for msg in got.messages if msg.log_time >= last - span) / (span / 1e9)
        assert ref > 50 and any(0.5 * ref <= r <= 2.0 * ref for r in rates), (ref, rates)
        # room again (the tmpfs grown): the file is finished where it lies, nothing lost
        subprocess.run(["mount", "-o", "remount,size=16m", str(disk)], check=True)
        done = recover(path)
        assert done.messages == len(got.messages) and is_finished(path), str(done)
        assert not marker_path(path).exists()
        from mcap.reader import make_reader
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
        assert summary.statistics.message_count == len(got.messages)
        assert {s.name for s in summary.schemas.values()} >= {"sonarservo_msgs/msg/Tick", "foxglove.CompressedImage"}
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)
