"""Crash-safe recordings that open everywhere: a core killed with SIGKILL leaves a file whose
complete chunks a stream reader reads but the seeking reader (``mcap.reader.make_reader``, a
viewer's file open) refuses; `sonarservo recover FILE` and the core's next start finish it
(summary and footer) from what is there, losing nothing the file held.

Real cores (``sonarservo core --record``) killed for real, the real CLI, the official ``mcap``
readers; recordings cut at chosen bytes for the recovery's own edge cases."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

from core.channel import CoreClient
from core.recording.cdr import tick_from_cdr
from core.recording.reader import read_recording
from core.recording.recover import (RecoveryError, is_finished, marker_path, read_marker, recover)
from core.recording.writer import McapRecorder
from core.server import start_core_process
from helpers import wait_for
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def _stream(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message the official stream reader reads."""
    out = []
    with open(path, "rb") as fh:
        try:
            for _, ch, msg in NonSeekingReader(fh).iter_messages(log_time_order=False):
                out.append((ch.topic, msg.log_time, bytes(msg.data)))
        except EndOfFile:
            pass                                # the file ends inside a chunk that never closed
    return out


def _stream_bytes(data: bytes, where: Path) -> list[tuple[str, int, bytes]]:
    where.write_bytes(data)
    try:
        return _stream(where)
    finally:
        where.unlink()


def _seeking(path: Path):
    """The summary and every message (topic, log time, data) through ``make_reader``."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages(log_time_order=False)]
    return summary, msgs


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", "sonarservo", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd=cwd)


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A real `sonarservo core --record` killed with SIGKILL 4 s into its run: its folder,
    file, the core time and the wall clock (ns) just before the kill, and the wall clock at
    its start."""
    d = tmp_path_factory.mktemp("killed")
    path = d / "trial.mcap"
    started_ns = time.time_ns()
    proc, address = start_core_process("paper-calm", arm=True, speed=1.0, log_path=d / "core.log",
                                       extra=["--record", str(path), "--record-dir", str(d)])
    client = CoreClient(address)
    try:
        latest: dict = {}

        def telemetry_past(t: float) -> bool:
            tel = client.poll_telemetry()
            if tel is not None:
                latest.update(tel)
            return latest.get("t", 0.0) >= t

        assert wait_for(lambda: telemetry_past(4.0), timeout=60.0), (d / "core.log").read_text()
        t_seen = latest["t"]           # the core's time just before the kill (at 10 Hz telemetry)
        assert latest["links"]["recorder"]["decode_errors"] == 0   # nothing dropped, shown as a link
        kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
    return {"dir": d, "path": path, "t_seen": t_seen, "kill_ns": kill_ns, "started_ns": started_ns,
            "data": path.read_bytes(),   # as the kill left it (the next-start test finishes it in place)
            "marker": read_marker(marker_path(path)) if marker_path(path).exists() else None}


def test_a_killed_core_leaves_a_file_only_a_stream_reader_reads_with_at_most_one_second_lost(killed, tmp_path):
    path = tmp_path / "trial.mcap"
    path.write_bytes(killed["data"])
    with pytest.raises(Exception):               # no footer: the seeking reader refuses it
        _seeking(path)
    msgs = _stream(path)
    ticks = [tick_from_cdr(d)["t"] for topic, _, d in msgs if topic == "/sonarservo/tick"]
    assert ticks and ticks == sorted(ticks)
    assert killed["t_seen"] - ticks[-1] <= 1.0, (killed["t_seen"], ticks[-1])
    rec = read_recording(path)
    assert not rec.finished and len(rec.topic("/sonarservo/tick")) == len(ticks)
    assert killed["marker"]["file"] == path.name               # its marker was left beside it


def _check_finished(path: Path, original: list, killed: dict) -> None:
    """``path`` opens with make_reader (summary present) and holds exactly every message the
    killed file held, up to within 1 s of the kill, on the wall clock."""
    summary, msgs = _seeking(path)
    assert summary is not None and summary.statistics.message_count == len(original)
    assert msgs == original                      # every message, its log time and its bytes
    ticks = [(ns, tick_from_cdr(d)["t"]) for topic, ns, d in msgs if topic == "/sonarservo/tick"]
    assert killed["t_seen"] - ticks[-1][1] <= 1.0
    # log times are the wall clock (when the loop handed each over): within the core's life,
    # in order, and the last tick's within 1 s of the kill: everything up to the last second
    assert killed["started_ns"] <= ticks[0][0] and ticks[-1][0] <= killed["kill_ns"]
    assert [ns for ns, _ in ticks] == sorted(ns for ns, _ in ticks)
    assert killed["kill_ns"] - ticks[-1][0] <= 1.0e9, (killed["kill_ns"] - ticks[-1][0]) / 1e9
    (cfg,) = [json.loads(d) for topic, _, d in msgs if topic == "/sonarservo/config"]
    assert killed["started_ns"] <= cfg["clock"]["wall_ns"] <= ticks[0][0] and cfg["clock"]["t"] == 0.0
    with open(path, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert meta["recovery"]["messages"] == str(len(original)) and "header" in meta


def test_sonarservo_recover_finishes_a_killed_recording_so_make_reader_opens_it(killed, tmp_path):
    src = tmp_path / "copy.mcap"
    src.write_bytes(killed["data"])
    original = _stream(src)
    r = _cli("recover", str(src))
    assert r.returncode == 0, r.stderr
    assert f"{src}: finished: {len(original)} messages, summary and footer written" in r.stdout
    _check_finished(src, original, killed)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.mcap"]   # no temp, no original left
    again = _cli("recover", str(src))
    assert again.returncode == 0 and "already finished" in again.stdout
    # the replay reads it as any finished recording
    rec = read_recording(src)
    assert rec.finished and rec.cut is None


def test_the_next_start_of_the_core_finishes_its_own_killed_recording_and_records_anew(killed):
    d, path = killed["dir"], killed["path"]
    original = _stream_bytes(killed["data"], d / "pristine.mcap")
    stamp = killed["marker"]["started_utc"]
    log = d / "core2.log"
    proc, address = start_core_process("paper-calm", arm=True, speed=1.0, log_path=log,
                                       extra=["--record", str(path), "--record-dir", str(d)])
    client = CoreClient(address)
    try:
        assert wait_for(lambda: (client.poll_telemetry() or {}).get("t", 0.0) >= 1.0, timeout=60.0), log.read_text()
    finally:
        client.close()
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=30) == 0, log.read_text()
    aside = d / f"trial-{stamp}.mcap"
    out = log.read_text()
    assert f"moved to {aside.name} before recording anew" in out and f"recovered {aside}: finished" in out, out
    _check_finished(aside, original, killed)
    assert not marker_path(aside).exists() and not marker_path(path).exists()
    assert is_finished(path) and read_recording(path).topic("/sonarservo/tick")   # the new recording, closed cleanly


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    run_scenario(load_scenario("paper-calm"), 1, 3.0, record=str(path), keep_series=False)
    return path


def test_a_recording_cut_at_any_byte_is_recovered_to_its_last_complete_chunk(killed, tmp_path):
    """Cut the killed core's recording (a chunk every 0.5 s) shorter at several bytes, as an
    earlier kill would have: each recovers to exactly what the stream reader reads of it, in
    chunks where the original had them."""
    data = killed["data"]
    whole = tmp_path / "whole.mcap"
    whole.write_bytes(data)
    full = _stream(whole)
    for frac in (0.35, 0.6, 0.95):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[:int(len(data) * frac)])
        before = _stream(cut)
        assert 0 < len(before) < len(full) and before == full[:len(before)]
        done = recover(cut, keep=True)
        assert done.messages == len(before) and 0 < done.bytes_read < done.bytes_total == int(len(data) * frac)
        summary, after = _seeking(cut)
        assert after == before and len(summary.chunk_indexes) >= 2
        assert Path(done.kept).read_bytes() == data[:int(len(data) * frac)]   # the original, kept as it was


def test_recover_refuses_what_it_cannot_finish_and_leaves_it_as_it_was(killed, finished, tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a recording at all\n" * 10)
    with pytest.raises(RecoveryError, match=r"junk\.mcap: not an MCAP recording"):
        recover(junk)
    assert junk.read_bytes() == b"not a recording at all\n" * 10
    early = tmp_path / "early.mcap"
    head = killed["data"][:300]               # the header, and no whole chunk yet
    early.write_bytes(head)
    with pytest.raises(RecoveryError, match=r"early\.mcap: cut short before its first complete chunk"):
        recover(early)
    assert early.read_bytes() == head
    with pytest.raises(RecoveryError, match=r"nope\.mcap: no such file"):
        recover(tmp_path / "nope.mcap")
    r = _cli("recover", str(junk), str(finished))
    assert r.returncode == 2 and "sonarservo recover:" in r.stderr and "junk.mcap" in r.stderr
    assert "already finished" in r.stdout and sorted(os.listdir(tmp_path)) == ["early.mcap", "junk.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["early.mcap", "junk.mcap"]


def test_a_recording_being_written_is_never_touched_and_never_overwritten(tmp_path):
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path)
    try:
        rec.write("alert", 1.0, {"level": "info", "text": "x"})
        assert wait_for(lambda: rec.messages > 0, timeout=10.0)
        size = path.stat().st_size
        with pytest.raises(RecoveryError, match=rf"live\.mcap: being written by a running process \(pid {os.getpid()}\)"):
            recover(path)
        with pytest.raises(ValueError, match=r"being written by another running process"):
            McapRecorder(path)                    # a second recorder on the same file
        assert path.stat().st_size >= size
    finally:
        rec.close()
    assert is_finished(path) and not marker_path(path).exists()   # a clean close leaves no marker


def test_a_new_recording_refuses_to_overwrite_an_unfinished_one(killed, tmp_path):
    """A marker left by a dead writer and a file without its footer: `--record` onto it is
    refused with the remedy (a `sonarservo run` does not recover; the core does, at start)."""
    path = tmp_path / "trial.mcap"
    half = killed["data"][: len(killed["data"]) // 2]
    path.write_bytes(half)
    marker_path(path).write_text(json.dumps({"pid": 999999, "file": path.name}))
    with pytest.raises(ValueError, match=r"trial\.mcap is an unfinished recording .*sonarservo recover"):
        McapRecorder(path)
    assert path.read_bytes() == half
    done = recover(path)
    assert is_finished(path) and not marker_path(path).exists() and done.messages > 0


def test_an_interrupted_recovery_is_run_again_from_the_kept_original(killed, tmp_path):
    """Killed between its two renames: only X.mcap.unfinished is there; recover X reads it."""
    data = killed["data"][: len(killed["data"]) // 2]
    path = tmp_path / "trial.mcap"
    (tmp_path / "trial.mcap.unfinished").write_bytes(data)
    before = _stream(tmp_path / "trial.mcap.unfinished")
    done = recover(path)
    assert done.messages == len(before) and _seeking(path)[1] == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial.mcap"]


def test_a_recording_from_before_wall_clock_log_times_still_replays_and_plays(data_dir):
    """tests/data's recording as the recorder wrote them before (log time = core time, health
    without t): replay is bit for bit, the console's player shows core times."""
    from tools.player import RecordingPlayer
    from tools.replay import load_inputs, replay
    path = data_dir / "recording_core_time_log_times.mcap"
    assert is_finished(path) and read_recording(path).messages[0].log_time < 10**12   # core time, not the calendar
    rep = replay(load_inputs(path))
    assert rep["exact"] and rep["ticks"] == 35 and rep["ticks_mode_differs"] == 0
    p = RecordingPlayer(path)
    assert (p.start_s, p.end_s) == (pytest.approx(0.02), pytest.approx(0.7))
    p.seek(0.7)
    tel = p.telemetry()
    assert tel["t"] == pytest.approx(0.7) and set(tel["links"]) >= {"dvl", "gyro", "sonar"}


def test_a_new_recording_plays_on_core_time_with_wall_clock_log_times(finished):
    """The same for a recording made now: log times are the wall clock (this century), and
    the player and replay read the core time in the messages."""
    from tools.player import RecordingPlayer
    from tools.replay import load_inputs, replay
    rec = read_recording(finished)
    assert all(m.log_time > 1.7e18 for m in rec.messages)            # ns since the epoch: 2023 on
    health = rec.topic("/sonarservo/in/health")
    assert health and all(isinstance(m.data["t"], float) for m in health)
    assert replay(load_inputs(finished))["exact"]
    p = RecordingPlayer(finished)
    assert (p.start_s, p.end_s) == (pytest.approx(0.02), pytest.approx(3.0))
    p.seek(3.0)
    tel = p.telemetry()
    assert "t" not in tel["links"] and set(tel["links"]) >= {"dvl", "gyro", "sonar"}
    assert [a["t"] for a in tel["alerts"]] == sorted(a["t"] for a in tel["alerts"])


def test_a_core_whose_own_unfinished_recording_cannot_be_finished_keeps_it_and_records_anew(tmp_path):
    """The `--record` file is unfinished but holds nothing recoverable: the core moves it aside
    (never records over it), says it could not finish it and why, leaves it marked for a later
    try, and starts with a new recording at the `--record` path."""
    path = tmp_path / "trial.mcap"
    junk = b"\x89MCAP0\r\n" + b"\x00" * 40               # begun, then cut before any record
    path.write_bytes(junk)
    marker_path(path).write_text(json.dumps({"pid": 999999, "file": path.name, "started_utc": "20260101T000000Z"}))
    log = tmp_path / "core.log"
    proc, address = start_core_process("paper-calm", arm=False, log_path=log,
                                       extra=["--record", str(path), "--record-dir", str(tmp_path)])
    client = CoreClient(address)
    try:
        assert wait_for(lambda: (client.poll_telemetry() or {}).get("recorder") is not None, timeout=60.0), log.read_text()
    finally:
        client.close()
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=30) == 0, log.read_text()
    aside = tmp_path / "trial-20260101T000000Z.mcap"
    out = log.read_text()
    assert "moved to trial-20260101T000000Z.mcap before recording anew" in out, out
    assert f"not recovered: {aside}: not an MCAP recording" in out and f"`sonarservo recover {aside}`" in out, out
    assert aside.read_bytes() == junk and marker_path(aside).exists()
    assert is_finished(path) and not marker_path(path).exists()
