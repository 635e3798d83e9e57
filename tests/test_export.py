"""sonarservo export: an old JSON-lines dump of a real lockstep run as MCAP (read back with mcap's
reader, and held against the live writer's recording of the same run), and a trial recording's
JSON-lines view."""
from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from core.recording.reader import message_value
from legacy_dump import legacy_run
from tools.export import export_recording
from tools.jsonl import Damage, RecordingWarning, iter_records, read_log

REPO = Path(__file__).resolve().parents[1]
LOG_TOPICS = {"mode": "/sonarservo/mode", "alert": "/sonarservo/alert", "command": "/sonarservo/command"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """20 s of paper-calm in lockstep, recorded as an old JSON-lines dump and, in the same run,
    by the live MCAP writer; the dump exported."""
    d = tmp_path_factory.mktemp("export")
    rec, direct = d / "run.jsonl", d / "direct.mcap"
    summary = legacy_run(rec, 20.0, mcap=direct)
    out = d / "exported.mcap"
    counts = export_recording(rec, out)
    return {"rec": rec, "direct": direct, "log": read_log(rec), "summary": summary,
            "out": out, "counts": counts, "read": _read(out)}


def _read(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [(ch.topic, sch.name, msg.log_time, message_value(sch.name, ch.message_encoding, msg.data))
                for sch, ch, msg in reader.iter_messages(log_time_order=False)]
    return summary, meta, msgs


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sonarservo", "export", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def test_export_has_every_record_on_its_channel_at_its_time(run):
    summary, meta, msgs = run["read"]
    log = run["log"]
    kinds = Counter(r["kind"] for r in log)
    assert kinds["fix"] == 40 and kinds["tick"] == 1000 and kinds["mode"] >= 2

    topics = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    assert all(ch.message_encoding == "json" for ch in summary.channels.values())
    assert all(s.encoding == "jsonschema" for s in topics.values())
    assert {t: s.name for t, s in topics.items()} == {
        "/sonarservo/tick": "sonarservo.Tick", "/sonarservo/fix": "sonarservo.Fix",
        "/sonarservo/wall_points": "foxglove.SceneUpdate", "/sonarservo/mode": "foxglove.Log",
        "/sonarservo/command": "foxglove.Log", "/sonarservo/tf": "foxglove.FrameTransform",
        **({"/sonarservo/alert": "foxglove.Log"} if kinds["alert"] else {})}
    for s in topics.values():
        assert json.loads(s.data)["title"] == s.name

    # one message per record of its kind; header and summary as metadata
    per_topic = Counter(t for t, *_ in msgs)
    assert per_topic["/sonarservo/tick"] == kinds["tick"]
    assert per_topic["/sonarservo/fix"] == per_topic["/sonarservo/wall_points"] == kinds["fix"]
    for kind, topic in LOG_TOPICS.items():
        assert per_topic[topic] == kinds[kind]
    assert per_topic["/sonarservo/tf"] == 1
    assert run["counts"] == dict(per_topic)
    assert meta["header"]["scenario"] == "paper-calm" and json.loads(meta["header"]["seed"]) == 1
    assert json.loads(meta["summary"]["fixes_accepted"]) == run["summary"]["fixes_accepted"]

    # log times: in file order never decreasing, and each the record's t in ns, per kind
    times = [lt for _, _, lt, _ in msgs]
    assert times == sorted(times)
    for kind, topic in {"tick": "/sonarservo/tick", "fix": "/sonarservo/fix", **LOG_TOPICS}.items():
        rec_t = [round(r["t"] * 1e9) for r in log if r["kind"] == kind]
        assert [lt for t, _, lt, _ in msgs if t == topic] == rec_t
    ticks = [lt for t, _, lt, _ in msgs if t == "/sonarservo/tick"]
    assert all(b > a for a, b in zip(ticks, ticks[1:]))


def test_tick_and_fix_messages_carry_the_recorded_values(run):
    _, _, msgs = run["read"]
    log = run["log"]
    rec_ticks = [r for r in log if r["kind"] == "tick"]
    ticks = [m for t, _, _, m in msgs if t == "/sonarservo/tick"]
    k = 700                                          # 14 s: servoing, estimate valid
    expected = {key: v for key, v in rec_ticks[k].items() if key != "kind"}
    assert ticks[k] == expected
    assert ticks[k]["mode"] == "SERVOING" and set(ticks[k]["estimate"]) >= {"x", "psi", "z", "ydot", "valid"}
    assert len(ticks[k]["tau"]) == 4 and set(ticks[k]["errors"]) == {"e_x", "e_psi_deg", "e_z", "e_ydot"}

    rec_fix = [r for r in log if r["kind"] == "fix"][30]
    fix = [m for t, _, _, m in msgs if t == "/sonarservo/fix"][30]
    for key in ("x", "psi", "accepted", "reason", "inliers", "inlier_ratio", "rms_m", "compute_ms", "points"):
        assert fix[key] == rec_fix[key]
    assert fix["psi_deg"] == pytest.approx(math.degrees(rec_fix["psi"]))
    assert len(fix["points"]) == len(fix["points_inlier"]) and sum(fix["points_inlier"]) == fix["inliers"]


def test_wall_points_draw_the_fix_points_and_its_line_in_the_sonar_frame(run):
    _, _, msgs = run["read"]
    rec_fix = [r for r in run["log"] if r["kind"] == "fix"][30]
    scene = [m for t, _, _, m in msgs if t == "/sonarservo/wall_points"][30]
    assert scene["deletions"] == []
    (ent,) = scene["entities"]
    assert ent["frame_id"] == "sonar" and ent["id"] == "fix" and ent["lifetime"] == {"sec": 0, "nsec": 0}
    ns = round(rec_fix["t"] * 1e9)
    assert ent["timestamp"] == {"sec": ns // 10**9, "nsec": ns % 10**9}
    for key in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models", "metadata"):
        assert isinstance(ent[key], list)
    pts = [(s["pose"]["position"]["x"], s["pose"]["position"]["y"]) for s in ent["spheres"]]
    assert pts == [tuple(p) for p in rec_fix["points"]]
    (line,) = ent["lines"]
    assert set(line) == {"type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"}
    x, psi = rec_fix["x"], rec_fix["psi"]
    for p in line["points"]:                         # on X cos(psi) - Y sin(psi) = x
        assert p["x"] * math.cos(psi) - p["y"] * math.sin(psi) == pytest.approx(x, abs=1e-9)
    (tf,) = [m for t, _, _, m in msgs if t == "/sonarservo/tf"]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("sonar_flu", "sonar")


def test_mode_change_and_commands_are_foxglove_log_messages(run):
    _, _, msgs = run["read"]
    modes = [m for t, _, _, m in msgs if t == "/sonarservo/mode"]
    first = modes[0]
    assert set(first) == {"timestamp", "level", "message", "name", "file", "line"}
    assert first["level"] == 2 and first["name"] == "mode"                 # INFO
    assert first["message"].startswith("DISARMED -> SEARCHING")
    assert first["file"] == str(run["rec"])
    assert json.loads(run["rec"].read_text().splitlines()[first["line"] - 1])["to"] == "SEARCHING"
    assert any(m["message"].startswith("SEARCHING -> SERVOING") for m in modes)
    (arm,) = [m for t, _, _, m in msgs if t == "/sonarservo/command"]
    assert arm["level"] == 2 and arm["message"].startswith("arm -> ok")


#: a Foxglove message's fields that differ between the live file and an export by design: the
#: live file's log times are the wall clock, an export's the core time; a Log's file and line
#: are the dump's in an export
_WHEN = ("timestamp", "file", "line")


def _data(msgs, topic):
    out = []
    for t, _, _, m in msgs:
        if t == topic:
            m = {k: v for k, v in m.items() if k not in _WHEN}
            if "entities" in m:
                m["entities"] = [{k: v for k, v in e.items() if k != "timestamp"} for e in m["entities"]]
            out.append(m)
    return out


def test_an_old_dump_exports_to_the_messages_the_live_writer_wrote(run):
    """One builder, one set of schemas: the dump's export and the live MCAP recording of the
    same run hold the same ticks, fixes, scenes, journal logs, schemas and metadata."""
    summary, meta, msgs = run["read"]
    live_summary, live_meta, live = _read(run["direct"])
    for topic in ("/sonarservo/tick", "/sonarservo/fix", "/sonarservo/mode",
                  "/sonarservo/alert", "/sonarservo/command", "/sonarservo/tf"):
        assert _data(msgs, topic) == _data(live, topic), topic
    # the scene: the live one's returns are its point cloud (format 3), the dump's its spheres
    no_spheres = lambda ms: [{**m, "entities": [{k: v for k, v in e.items() if k != "spheres"}  # noqa: E731
                                                for e in m["entities"]]} for m in _data(ms, "/sonarservo/wall_points")]
    assert no_spheres(msgs) == no_spheres(live)
    assert len(_data(live, "/sonarservo/returns")) == len(_data(msgs, "/sonarservo/wall_points")) == 40
    assert len(_data(msgs, "/sonarservo/tick")) == 1000 and len(_data(msgs, "/sonarservo/fix")) == 40
    # the live writer's tick and fix are CDR (sonarservo_msgs/msg/Tick, Fix); an old dump's hold
    # the records their version wrote, kept as JSON under the JSON schemas of format-1 recordings
    schemas = {s.name: s.data for s in summary.schemas.values() if s.name not in ("sonarservo.Tick", "sonarservo.Fix")}
    live_schemas = {s.name: s.data for s in live_summary.schemas.values()}
    assert schemas.items() <= live_schemas.items() and "sonarservo_msgs/msg/Tick" in live_schemas
    assert "sonarservo_msgs/msg/Fix" in live_schemas
    assert meta == {k: v for k, v in live_meta.items() if k != "recording"}   # (format 1: JSON only)


@pytest.mark.parametrize("flag", ["--record", "--mcap"])
def test_run_record_and_mcap_write_the_one_recording_that_replays_bit_for_bit(tmp_path, flag):
    """`run --mcap` was a JSON-lines dump exported at the end (no inputs: not replayable);
    now it is the trial recording `--record` writes."""
    from sim.experiments.run import main
    from tools.replay import load_inputs, replay
    out = tmp_path / "r.mcap"
    assert main(["paper-calm", "--duration", "3", flag, str(out)]) == 0
    _, meta, msgs = _read(out)
    per_topic = Counter(t for t, *_ in msgs)
    assert per_topic["/sonarservo/tick"] == per_topic["/sonarservo/in/poll"] == 150
    assert per_topic["/sonarservo/in/sonar"] == per_topic["/sonarservo/sonar/image"] > 0
    assert set(meta) == {"header", "summary", "recording"} and meta["recording"]["format"] == "3"
    rep = replay(load_inputs(out))
    assert rep["exact"] and rep["ticks"] == 150 and rep["ticks_mode_differs"] == 0
    assert sorted(f.name for f in tmp_path.iterdir()) == ["r.mcap"]   # no temporary dump


def test_run_refuses_a_jsonl_record_with_the_commands_meant(tmp_path, capsys):
    from sim.experiments.run import main
    rec = tmp_path / "r.jsonl"
    assert main(["paper-calm", "--duration", "2", "--record", str(rec)]) == 2
    mcap = tmp_path / "r.mcap"
    assert capsys.readouterr().err.strip() == (
        f"sonarservo run: --record {rec}: recordings are MCAP: --record {mcap}; for JSON lines: "
        f"sonarservo export {mcap} --jsonl {rec}")
    assert main(["paper-calm", "--duration", "2", "--record", str(mcap), "--mcap", str(mcap)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"sonarservo run: --mcap {mcap}: the same recording as --record; give one: --record {mcap}")
    assert main(["paper-calm", "--duration", "2", "--mcap", str(tmp_path / "no" / "r.mcap")]) == 2
    assert "--record: cannot write" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_cli_exports_a_good_recording(run, tmp_path):
    out = tmp_path / "cli.mcap"
    p = _cli(str(run["rec"]), str(out))
    assert p.returncode == 0, p.stderr
    assert "tick 1000" in p.stdout and "wall_points 40" in p.stdout
    assert _read(out)[1:] == run["read"][1:]
    assert [f.name for f in tmp_path.iterdir()] == ["cli.mcap"]   # no temporary file left


@pytest.mark.parametrize("bad,needle", [
    (None, "no such file"),
    ("", "no records"),
    ("\x00\xff\x17 not a recording\n{]\n", "no records (2 damaged lines, the first: line 1 (byte 0): skipped: not UTF-8"),
])
def test_cli_unreadable_input_one_line_rc2_and_no_output(run, tmp_path, bad, needle):
    """No file, an empty one, or one with no record at all: one line, exit 2, no OUT left."""
    rec = tmp_path / "bad.jsonl"
    if bad is not None:
        rec.write_bytes(bad.encode("latin-1"))
    out = tmp_path / "out.mcap"
    p = _cli(str(rec), str(out))
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert "Traceback" not in p.stderr and err[-1].startswith(f"sonarservo export: {rec}: ") and needle in err[-1]
    assert not out.exists()
    assert sorted(f.name for f in tmp_path.iterdir()) == ([] if bad is None else ["bad.jsonl"])


def _lines_of(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


@pytest.mark.parametrize("bad,problem", [
    ('{"t": 20.5, "kind": "tick"\n', "not JSON"),
    ('{"kind": "tick", "mode": "SERVOING"}\n', "record has no 't'"),
    ('{"t": 20.5, "mode": "SERVOING"}\n', "record has no 'kind'"),
    ('{"t": null, "kind": "tick"}\n', "'t' is None, not a non-negative number"),
    ('\xff\xfe{"t": 1}\n', "not UTF-8 text"),
])
def test_cli_damaged_line_in_the_middle_is_skipped_with_a_warning_naming_line_and_byte(run, tmp_path, bad, problem):
    """A line 51 that holds no record (a torn write, bit rot) is skipped: the export goes on
    with every other record and says which line, at which byte, and why."""
    lines = _lines_of(run["rec"])
    rec = tmp_path / "damaged.jsonl"
    rec.write_bytes(b"".join(lines[:50]) + bad.encode("latin-1") + b"".join(lines[50:]))
    out = tmp_path / "out.mcap"
    p = _cli(str(rec), str(out))
    assert p.returncode == 0, p.stderr
    offset = sum(len(x) for x in lines[:50])
    assert p.stderr.splitlines() == [f"sonarservo export: {rec}: warning: line 51 (byte {offset}): skipped: "
                                     + p.stderr.split("skipped: ", 1)[1].strip()]
    assert problem in p.stderr
    assert _without_file_line(_read(out)[2]) == _without_file_line(run["read"][2])  # only the damage is gone


def _without_file_line(msgs):
    """The messages without the Log's file and line (the lines after a removed one shift)."""
    return [(t, s, ns, {k: v for k, v in m.items() if k not in ("file", "line")}) for t, s, ns, m in msgs]


def test_cli_recording_cut_mid_line_exports_up_to_the_last_whole_record(run, tmp_path):
    """A power cut in the middle of line 500: lines 1-499 export, and the warning says where."""
    lines = _lines_of(run["rec"])
    offset = sum(len(x) for x in lines[:499])
    rec = tmp_path / "cut.jsonl"
    rec.write_bytes(b"".join(lines[:499]) + lines[499][:len(lines[499]) // 2])
    out = tmp_path / "out.mcap"
    p = _cli(str(rec), str(out))
    assert p.returncode == 0, p.stderr
    assert (f"sonarservo export: {rec}: warning: line 500 (byte {offset}): the recording ends inside this "
            f"line (cut short after {len(lines[499]) // 2} bytes, not JSON") in p.stderr
    assert "read up to the last whole record, 499 records kept" in p.stderr
    whole = tmp_path / "whole.jsonl"
    whole.write_bytes(b"".join(lines[:499]))
    assert export_recording(whole, tmp_path / "whole.mcap", source=str(rec)) == \
        {t: c for t, c in Counter(m[0] for m in _read(out)[2]).items()}
    assert _read(out)[2] == _read(tmp_path / "whole.mcap")[2]


@pytest.fixture(scope="module")
def calm5(tmp_path_factory):
    """A small real dump: 5 s of paper-calm as `sonarservo run --record X.jsonl` wrote it."""
    rec = tmp_path_factory.mktemp("calm5") / "calm5.jsonl"
    legacy_run(rec, 5.0)
    return rec


def _expected_after_cut(lines: list[bytes], c: int) -> tuple[int, tuple[int, int] | None]:
    """Whole records in the first ``c`` bytes, and (line, offset) of the line cut inside (None
    if the cut falls on a line end, or just before a newline: that record is whole)."""
    start = 0
    for k, line in enumerate(lines):
        body = len(line.rstrip(b"\n"))
        if c <= start:
            return k, None
        if c < start + body:
            return k, (k + 1, start)
        start += len(line)
        if c < start:  # cut between the closing brace and the newline: the record is whole
            return k + 1, None
    return len(lines), None


def _read_cut(data: bytes) -> tuple[list[dict], list[Damage]]:
    damage: list[Damage] = []
    return [r for _, r in iter_records(io.BytesIO(data), damage.append)], damage


def test_truncation_at_every_byte_keeps_every_whole_record_and_names_the_cut(calm5, tmp_path):
    """The header, the first ticks, a fix, each mode change, the command and the summary of
    the real 5 s recording, in order (9 lines, about 7 kB): cut after every byte, the reader returns exactly
    the records wholly before the cut and, for a cut inside a line, one Damage naming that
    line and its byte offset; never an exception."""
    lines = _lines_of(calm5)
    kinds = [json.loads(x)["kind"] for x in lines]
    ticks = [i for i, k in enumerate(kinds) if k == "tick"][:3]
    pick = sorted({0, *ticks, kinds.index("fix"), kinds.index("command"), len(lines) - 1}
                  | {i for i, k in enumerate(kinds) if k == "mode"})
    small = [lines[i] for i in pick]
    full = [json.loads(x) for x in small]
    data = b"".join(small)
    for c in range(len(data) + 1):
        recs, damage = _read_cut(data[:c])
        n, cut = _expected_after_cut(small, c)
        assert recs == full[:n], c
        if cut is None:
            assert damage == [], c
        else:
            assert [(d.line, d.offset, d.cut, d.kept) for d in damage] == [(cut[0], cut[1], True, n)], c


def test_truncation_inside_every_line_of_a_5_s_recording(calm5, tmp_path):
    """The whole real recording (265 lines) cut in the middle of each line and just before
    each newline: the records before the cut survive; a mid-line cut is one Damage."""
    lines = _lines_of(calm5)
    data = b"".join(lines)
    full = [json.loads(x) for x in lines]
    start = 0
    for k, line in enumerate(lines):
        for c in (start + len(line) // 2, start + len(line) - 1):
            recs, damage = _read_cut(data[:c])
            whole = c == start + len(line) - 1
            assert recs == full[:k + 1 if whole else k]
            assert [(d.line, d.offset) for d in damage] == ([] if whole else [(k + 1, start)])
        start += len(line)


def test_read_log_warns_and_keeps_the_rest(calm5, tmp_path):
    lines = _lines_of(calm5)
    rec = tmp_path / "r.jsonl"
    rec.write_bytes(b"".join(lines[:10]) + b"garbage\n" + b"".join(lines[10:20]) + lines[20][:7])
    with pytest.warns(RecordingWarning) as w:
        log = read_log(rec)
    assert log == [json.loads(x) for x in lines[:20]]
    msgs = [str(x.message) for x in w]
    assert msgs[0] == f"{rec}: line 11 (byte {sum(map(len, lines[:10]))}): skipped: not JSON (Expecting value)"
    assert msgs[1].startswith(f"{rec}: line 22 (byte {sum(map(len, lines[:20])) + 8}): the recording ends inside")


def test_a_line_over_the_length_limit_is_damage(tmp_path, monkeypatch):
    import tools.jsonl as recorder
    monkeypatch.setattr(recorder, "MAX_LINE_BYTES", 1000)
    rec = tmp_path / "long.jsonl"
    rec.write_bytes(b'{"t": 0, "kind": "a"}\n' + b"x" * 5000 + b'\n{"t": 1, "kind": "b"}\n' + b"y" * 3000)
    damage: list[Damage] = []
    assert [r["kind"] for _, r in iter_records(rec, damage.append)] == ["a", "b"]
    assert [(d.line, d.offset, d.cut, d.problem) for d in damage] == [
        (2, 22, False, "longer than 1000 bytes"), (4, 22 + 5001 + 22, True, "cut short after 3000 bytes, longer than 1000 bytes")]


def _serve(tmp_path, record: str):
    """`sonarservo core --warmup 4 --hold --record RECORD` until it listens (or exits): its log."""
    import signal
    import time as _time

    from core.server import start_core_process
    log = tmp_path / "core.log"
    proc, _ = start_core_process("paper-calm", arm=True, seed=2, log_path=log,
                                 extra=["--warmup", "4", "--hold", "--record", record])
    try:
        end = _time.monotonic() + 60.0
        while "listening on" not in (log.read_text() if log.exists() else ""):
            if proc.poll() is not None:
                break
            assert _time.monotonic() < end, "core did not start"
            _time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    return proc.returncode, log.read_text()


def test_core_session_recorded_with_record_replays_and_has_its_jsonl_view(tmp_path):
    """`sonarservo core --record X.mcap`: a served session (4 s of warm-up, then serving) is
    the trial recording, fix points included; replay reads it and export gives its JSON lines."""
    from core.recording.reader import read_recording
    from tools.replay import load_inputs, replay
    rec = tmp_path / "session.mcap"
    rc, log = _serve(tmp_path, str(rec))
    assert rc == 0, log
    r = read_recording(rec)
    assert r.finished and r.metadata["header"]["source"] == "sonarservo core"
    assert len(r.topic("/sonarservo/tick")) == 200                      # 4 s at 50 Hz
    fixes = [m.data for m in r.topic("/sonarservo/fix")]
    assert len(fixes) >= 7 and all(len(f["points"]) == len(f["points_inlier"]) for f in fixes)
    assert all(len(f["points"]) >= 20 for f in fixes if f["accepted"])  # min_inliers
    assert any(m.data["to"] == "SERVOING" for m in r.topic("/sonarservo/journal/mode"))
    rep = replay(load_inputs(rec))
    assert rep["exact"] and rep["ticks"] == 200 and rep["ticks_mode_differs"] == 0
    p = _cli(str(rec), "--jsonl", str(tmp_path / "session.jsonl"))
    assert p.returncode == 0, p.stderr
    view = [json.loads(x) for x in (tmp_path / "session.jsonl").read_text().splitlines()]
    assert sum(x.get("topic") == "/sonarservo/tick" for x in view) == 200


def test_core_refuses_a_jsonl_record_before_starting(tmp_path):
    rec = tmp_path / "session.jsonl"
    rc, log = _serve(tmp_path, str(rec))
    mcap = tmp_path / "session.mcap"
    assert rc == 2 and log.strip().splitlines()[-1] == (
        f"sonarservo core: --record {rec}: recordings are MCAP: --record {mcap}; for JSON lines: "
        f"sonarservo export {mcap} --jsonl {rec}")
    assert not rec.exists() and not mcap.exists()


def test_every_engine_mode_change_gets_its_own_foxglove_log_level():
    """WALL END, CORNER and TOO NEAR were logged as info like any unknown mode."""
    from core.engine import MODES
    from core.recording.build import ERROR, INFO, MODE_LEVELS, WARNING, mode_log
    assert set(MODE_LEVELS) == set(MODES)
    want = {"FAILSAFE": ERROR, "LOST WALL": WARNING, "WALL END": WARNING, "TOO NEAR": WARNING,
            "CORNER": INFO, "SERVOING": INFO}
    for to, level in want.items():
        log = mode_log({"from": "SERVOING", "to": to, "reason": "why"}, 1_000, "rec.jsonl", 7)
        assert log["level"] == level and log["message"] == f"SERVOING -> {to}: why", to


# ---------------------------------------------------------------------------- MCAP in
def test_cli_export_of_an_mcap_recording_says_it_opens_as_it_is_and_names_the_jsonl_command(run, tmp_path):
    """`export r.mcap OUT` used to read the MCAP as JSON lines: "no records (4197 damaged lines...)"."""
    out = tmp_path / "again.mcap"
    for args in ((str(run["direct"]), str(out)), (str(run["direct"]),)):
        p = _cli(*args)
        assert p.returncode == 2 and "Traceback" not in p.stderr
        assert p.stderr.strip().splitlines() == [
            f"sonarservo export: {run['direct']}: an MCAP trial recording already (it opens in Foxglove as it "
            f"is); export writes an old JSON-lines dump as MCAP. Its JSON-lines view: sonarservo export "
            f"{run['direct']} --jsonl OUT.jsonl"]
    assert not out.exists()


def test_cli_jsonl_writes_every_message_of_an_mcap_recording_one_a_line(run, tmp_path):
    out = tmp_path / "view.jsonl"
    p = _cli(str(run["direct"]), "--jsonl", str(out))
    assert p.returncode == 0 and p.stderr == "", p.stderr
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    msgs = [x for x in lines if "topic" in x]
    # the reference: mcap's own reader, in file order
    summary, meta, ref = _read(run["direct"])
    assert [(m["topic"], m["schema"], m["log_time"], m["data"]) for m in msgs] == ref
    assert len(msgs) == summary.statistics.message_count and p.stdout.strip() == f"{out}: {len(msgs)} messages"
    assert {x["metadata"]: x["data"] for x in lines if "metadata" in x} == meta
    assert sum(m["topic"] == "/sonarservo/tick" for m in msgs) == 1000


def test_cli_jsonl_refuses_what_it_cannot_do_in_one_line_naming_it(run, tmp_path):
    p = _cli(str(run["rec"]), "--jsonl", str(tmp_path / "x.jsonl"))
    assert p.returncode == 2 and p.stderr.strip() == (
        f"sonarservo export: --jsonl: {run['rec']}: not an MCAP recording (its first bytes are not the MCAP "
        "magic); --jsonl reads a trial recording (--record X.mcap)")
    p = _cli(str(run["direct"]), "out.mcap", "--jsonl", "-")
    assert p.returncode == 2 and "give no OUT ('out.mcap') with it" in p.stderr
    p = _cli(str(run["rec"]))
    assert p.returncode == 2 and p.stderr.strip() == (
        f"sonarservo export: {run['rec']}: give the MCAP file to write: sonarservo export {run['rec']} OUT.mcap")
    assert sorted(f.name for f in tmp_path.iterdir()) == []


def test_console_refuses_a_jsonl_record_before_starting_its_core(tmp_path):
    """The README's quick start said `sonarservo console --record trial.jsonl`: now one line."""
    rec = tmp_path / "trial.jsonl"
    p = subprocess.run([sys.executable, "-m", "sonarservo", "console", "--record", str(rec)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)
    mcap = tmp_path / "trial.mcap"
    assert p.returncode == 2 and p.stderr.strip() == (
        f"sonarservo console: --record {rec}: recordings are MCAP: --record {mcap}; for JSON lines: "
        f"sonarservo export {mcap} --jsonl {rec}")
    assert list(tmp_path.iterdir()) == []
