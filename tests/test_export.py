"""sonarservo export / run --mcap: a real lockstep run's recording as MCAP, read back with mcap's reader."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from core.export import export_recording
from core.recorder import read_log
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
LOG_TOPICS = {"mode": "/sonarservo/mode", "alert": "/sonarservo/alert", "command": "/sonarservo/command"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """20 s of paper-calm in lockstep, recorded and written as MCAP in the same run."""
    d = tmp_path_factory.mktemp("export")
    rec, direct = d / "run.jsonl", d / "direct.mcap"
    res = run_scenario(load_scenario("paper-calm"), 1, 20.0, record=str(rec), keep_series=False,
                       mcap=str(direct))
    out = d / "exported.mcap"
    counts = export_recording(rec, out)
    return {"rec": rec, "direct": direct, "log": read_log(rec), "summary": res["summary"],
            "out": out, "counts": counts, "read": _read(out)}


def _read(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [(ch.topic, sch.name, msg.log_time, json.loads(msg.data))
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


def test_run_mcap_writes_the_same_messages_as_export(run):
    assert _read(run["direct"])[1:] == run["read"][1:]


def test_run_mcap_without_record_goes_through_a_temporary_recording(tmp_path, capsys):
    from sim.experiments.run import main
    before = set(Path(tempfile.gettempdir()).glob(".sonarservo-run-*"))
    out = tmp_path / "r.mcap"
    assert main(["paper-calm", "--duration", "2", "--mcap", str(out)]) == 0
    _, meta, msgs = _read(out)
    assert Counter(t for t, *_ in msgs)["/sonarservo/tick"] == 100 and set(meta) == {"header", "summary"}
    assert set(Path(tempfile.gettempdir()).glob(".sonarservo-run-*")) == before
    assert main(["paper-calm", "--duration", "2", "--mcap", str(tmp_path / "no" / "r.mcap")]) == 2
    assert "--mcap: cannot write" in capsys.readouterr().err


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
    ('{"t": 20.5, "kind": "tick"\n', "line 51: not JSON"),
    ('\n{"kind": "tick", "mode": "SERVOING"}\n', "line 52: record has no 't'"),
    ('{"t": 20.5, "mode": "SERVOING"}\n', "line 51: record has no 'kind'"),
    ('{"t": null, "kind": "tick"}\n', "line 51: 't' is None, not a non-negative number"),
])
def test_cli_bad_input_one_line_rc2_and_no_output(run, tmp_path, bad, needle):
    """After 50 good lines (the export has begun), a bad line fails it with no OUT left."""
    rec = tmp_path / "bad.jsonl"
    if bad:
        rec.write_text("".join(run["rec"].read_text().splitlines(keepends=True)[:50]) + bad)
    elif bad is not None:
        rec.write_text("")
    out = tmp_path / "out.mcap"
    p = _cli(str(rec), str(out))
    assert p.returncode == 2
    err = p.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in p.stderr
    assert err.startswith(f"sonarservo export: {rec}: ") and needle in err
    assert not out.exists()
    assert sorted(f.name for f in tmp_path.iterdir()) == ([] if bad is None else ["bad.jsonl"])


def test_core_session_recorded_with_record_exports_to_mcap(tmp_path):
    """`sonarservo core --record`: a served session (here 4 s of warm-up, then serving)
    lands in the same JSON lines as `run --record`, fix points included, and exports."""
    import signal
    import time as _time

    from core.server import start_core_process
    rec, out = tmp_path / "session.jsonl", tmp_path / "session.mcap"
    log = tmp_path / "core.log"
    proc, _ = start_core_process("paper-calm", arm=True, seed=2, log_path=log,
                                 extra=["--warmup", "4", "--hold", "--record", str(rec)])
    try:
        end = _time.monotonic() + 60.0
        while "listening on" not in (log.read_text() if log.exists() else ""):
            assert proc.poll() is None, log.read_text()
            assert _time.monotonic() < end, "core did not start"
            _time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    lines = [json.loads(x) for x in rec.read_text().splitlines()]
    kinds = [x["kind"] for x in lines]
    assert kinds[0] == "header" and lines[0]["source"] == "sonarservo core"
    assert kinds.count("tick") == 200                      # 4 s at 50 Hz
    fixes = [x for x in lines if x["kind"] == "fix"]
    assert len(fixes) >= 7 and all(len(f["points"]) == len(f["points_inlier"]) for f in fixes)
    assert all(len(f["points"]) >= 20 for f in fixes if f["accepted"])  # min_inliers
    assert any(x["kind"] == "mode" and x["to"] == "SERVOING" for x in lines)
    r = subprocess.run([sys.executable, "-m", "sonarservo", "export", str(rec), str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    with open(out, "rb") as fh:
        counts = {}
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/sonarservo/tick"] == 200 and counts["/sonarservo/fix"] == len(fixes)
