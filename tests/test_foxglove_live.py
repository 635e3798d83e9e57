"""The live Foxglove view (core/foxglove_live.py): a real core on the simulator serves the
recording's topics over the Foxglove WebSocket protocol; a client of that protocol (the
``websockets`` package, the protocol's JSON ops and binary message frames as documented)
subscribes and decodes what arrives with the recording's schemas."""
from __future__ import annotations

import base64
import json
import os
import signal
import struct
import subprocess
import sys
import time

import cv2
import jsonschema
import numpy as np
import pytest

from core.channel import ChannelError
from core.foxglove_live import FoxgloveLive, known_topics, parse_listen
from core.recording import schemas as S
from core.recording.reader import message_value, read_recording
from core.server import free_port_pair, start_core_process

websockets = pytest.importorskip("websockets")
from websockets.sync.client import connect  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk's server speaks (the foxglove.websocket.v1 ops)
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    """A client of the Foxglove WebSocket protocol: serverInfo and advertise in, subscribe
    out, message data binary frames (opcode 1, subscription id u32, log time u64, payload) in."""

    def __init__(self, url: str, timeout: float = 60.0):
        deadline = time.monotonic() + timeout
        while True:  # the core may still be starting (the first start JIT-compiles)
            try:
                self.ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5, max_size=None).__enter__()
                break
            except (OSError, websockets.exceptions.InvalidHandshake):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.info: dict | None = None
        self.channels: dict[str, dict] = {}   # topic -> advertised channel
        self.status: list[dict] = []
        self._subs: dict[int, str] = {}
        self.got: dict[str, list[tuple[int, bytes]]] = {}

    def _take(self, msg) -> None:
        if isinstance(msg, bytes):
            assert msg[0] == OP_MESSAGE_DATA, msg[:1]
            sub, ns = struct.unpack_from("<IQ", msg, 1)
            self.got.setdefault(self._subs[sub], []).append((ns, msg[13:]))
            return
        m = json.loads(msg)
        if m["op"] == "serverInfo":
            self.info = m
        elif m["op"] == "advertise":
            for ch in m["channels"]:
                self.channels[ch["topic"]] = ch
        elif m["op"] == "status":
            self.status.append(m)

    def pump(self, until, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                self._take(self.ws.recv(timeout=min(left, 1.0)))
            except TimeoutError:
                pass
        return True

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sid = len(self._subs) + 1
            self._subs[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def close(self) -> None:
        self.ws.close()


#: a CDR channel's JSON schema: the records it decodes into (core.recording.cdr) are those
_AS_JSON = {S.TICK_CDR.title: S.TICK_SCHEMA, S.POLL_CDR.title: S.POLL_SCHEMA, S.FIX_CDR.title: S.FIX_SCHEMA,
            **{c.title: S.SAMPLE_SCHEMAS[n] for n, c in S.SAMPLE_CDR.items()}}


def _decoded(client: FoxgloveClient, topic: str, payload: bytes) -> dict:
    """The message as the recording's reader gives it: by its channel's encoding (JSON, or CDR)."""
    ch = client.channels[topic]
    return message_value(ch["schemaName"], ch["encoding"], payload)


def _validate(client: FoxgloveClient, topic: str, payload: bytes) -> dict:
    """The message decoded and validated against the schema its channel advertised (a CDR
    channel's record against the JSON schema it stands for)."""
    msg = _decoded(client, topic, payload)
    ch = client.channels[topic]
    schema = _AS_JSON[ch["schemaName"]] if ch["schemaEncoding"] == "ros2msg" else json.loads(ch["schema"])
    jsonschema.validate(msg, schema)
    return msg


def test_live_view_of_a_real_core_serves_tick_fix_and_image_as_the_recording_holds_them(tmp_path):
    """A real `sonarservo core paper-calm --arm --foxglove PORT --record X.mcap`: the client sees
    no capability (read-only), the recording's topics with their schemas, and the tick, fix and
    sonar image messages it subscribed to, each valid against its schema; the image decodes
    with cv2 to the frame's bins x beams; every tick and fix that arrived is in the recording
    with the same JSON; what the client sends (a client channel, message data, parameters, a
    service call) is refused and reaches no engine: the recording holds only the start's arm."""
    port = free_port_pair()
    rec = tmp_path / "trial.mcap"
    log = tmp_path / "core.log"
    proc, _ = start_core_process("paper-calm", arm=True, log_path=log,
                                 extra=["--foxglove", str(port), "--record", str(rec),
                                        "--record-dir", str(tmp_path), "--defaults", str(tmp_path / "d.toml")])
    client = None
    try:
        client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=120.0)
        topics = (S.TICK_TOPIC, S.FIX_TOPIC, S.IMAGE_TOPIC, S.SONAR_TOPIC)
        assert client.pump(lambda: client.info and all(t in client.channels for t in topics), 30), client.channels
        assert client.info["capabilities"] == []      # no client publish, services, parameters
        assert not client.info.get("supportedEncodings")
        for topic, schema in known_topics().items():  # every topic, the recording's schema
            ch = client.channels[topic]
            name, schema_encoding, data, encoding = S.schema_record(schema)
            assert (ch["encoding"], ch["schemaEncoding"]) == (encoding, schema_encoding)
            assert ch["schemaName"] == name and ch["schema"].encode() == data, topic
        assert client.channels[S.TICK_TOPIC]["encoding"] == "cdr"   # the high-rate ones
        client.subscribe(*topics)

        # what a client could send: refused by the server, nothing of it reaches the engine
        client.ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 7, "topic": "/cmd", "encoding": "json", "schemaName": "cmd"}]}))
        client.ws.send(b"\x01" + struct.pack("<I", 7) + json.dumps({"op": "disarm"}).encode())
        client.ws.send(json.dumps({"op": "setParameters", "parameters": [{"name": "kx", "value": 9.0}]}))
        client.ws.send(json.dumps({"op": "getParameters", "parameterNames": ["kx"], "id": "p"}))
        client.ws.send(b"\x02" + struct.pack("<III", 1, 1, 4) + b"json" + b"{}")  # a service call

        def accepted_fix_of_a_frame_seen() -> bool:  # a fix and the frame it came from, both seen
            frame_t = {json.loads(p)["t"] for _, p in client.got.get(S.SONAR_TOPIC, [])}
            fixes = [_decoded(client, S.FIX_TOPIC, p) for _, p in client.got.get(S.FIX_TOPIC, [])]
            return any(f["accepted"] and f["t"] in frame_t for f in fixes)
        enough = lambda: (len(client.got.get(S.TICK_TOPIC, [])) >= 40 and client.got.get(S.IMAGE_TOPIC)
                          and accepted_fix_of_a_frame_seen())
        assert client.pump(enough, 90), {k: len(v) for k, v in client.got.items()}
        assert len(client.status) >= 3 and all(s["level"] == 2 for s in client.status), client.status
        said = [s["message"] for s in client.status]
        assert "Server does not support clientPublish capability" in said, said
        assert "Server does not support parameters capability" in said, said

        ticks = [_validate(client, S.TICK_TOPIC, p) for _, p in client.got[S.TICK_TOPIC]]
        ts = [m["t"] for m in ticks]
        assert all(b > a for a, b in zip(ts, ts[1:])), ts       # in order, none twice
        assert all(m["mode"] != "DISARMED" for m in ticks), ticks[-1]   # armed at the start, and stays so
        fixes = [_validate(client, S.FIX_TOPIC, p) for _, p in client.got[S.FIX_TOPIC]]
        frames = [_validate(client, S.SONAR_TOPIC, p) for _, p in client.got[S.SONAR_TOPIC]]
        images = [_validate(client, S.IMAGE_TOPIC, p) for _, p in client.got[S.IMAGE_TOPIC]]
        assert images[0]["format"] == "png" and images[0]["frame_id"]
        img = cv2.imdecode(np.frombuffer(base64.b64decode(images[0]["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert img is not None and img.dtype == np.uint8
        assert img.shape == (frames[0]["n_bins"], frames[0]["n_beams"])   # rows = range bins, columns = beams
        assert img.max() > img.min()                                      # a picture, not a blank
        truth = {f["t"]: f["truth"] for f in frames}                      # the simulator's wall
        seen = [f for f in fixes if f["accepted"] and f["t"] in truth]
        assert seen and all(abs(f["x"] - truth[f["t"]]["x"]) < 0.3 for f in seen), (seen, truth)
    finally:
        if client is not None:
            client.close()
        os.kill(proc.pid, signal.SIGTERM)
        rc = proc.wait(timeout=30)
    out = log.read_text()
    assert rc == 0 and "Traceback" not in out, out
    assert f"foxglove ws://127.0.0.1:{port}" in out and "foxglove view:" in out, out

    got = read_recording(rec)
    by_t = {m.data["t"]: m.data for m in got.topic(S.TICK_TOPIC)}
    for _, payload in client.got[S.TICK_TOPIC]:            # the same messages as the file's
        assert by_t[_decoded(client, S.TICK_TOPIC, payload)["t"]] == _decoded(client, S.TICK_TOPIC, payload)
    fix_t = {m.data["t"]: m.data for m in got.topic(S.FIX_TOPIC)}
    live_fixes = [_decoded(client, S.FIX_TOPIC, p) for _, p in client.got[S.FIX_TOPIC]]
    assert live_fixes and all(fix_t[f["t"]] == f for f in live_fixes)
    rec_images = {m.data["data"] for m in got.topic(S.IMAGE_TOPIC)}
    assert all(json.loads(p)["data"] in rec_images for _, p in client.got[S.IMAGE_TOPIC])
    commands = [m.data for m in got.topic(f"{S.JOURNAL}/command")]
    assert [c["command"]["op"] for c in commands] == ["arm"], commands  # nothing the client sent
    assert [m.data["to"] for m in got.topic(f"{S.JOURNAL}/mode")].count("DISARMED") == 0


def test_core_refuses_foxglove_off_loopback_without_the_authkey():
    r = subprocess.run([sys.executable, "-m", "sonarservo", "core", "--foxglove", "0.0.0.0:8765"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert line == ("sonarservo core: --foxglove 0.0.0.0:8765: refusing to listen on 0.0.0.0 "
                    "(not loopback) without an authkey: pass --authkey-file"), r.stderr
    with pytest.raises(ChannelError, match="--authkey-file"):
        FoxgloveLive("0.0.0.0", 0)


def test_foxglove_option_value_errors_name_the_value():
    assert parse_listen("8765") == ("127.0.0.1", 8765)
    assert parse_listen(":9000") == ("127.0.0.1", 9000)
    assert parse_listen("10.0.0.2:9000") == ("10.0.0.2", 9000)
    with pytest.raises(ChannelError, match="--foxglove 'paper-calm': expected PORT or HOST:PORT"):
        parse_listen("paper-calm")


def test_a_slow_view_drops_and_counts_frames_instead_of_queueing_them():
    """Frames beyond the bound are dropped and counted in the loop thread's call (the view's
    health row shows them); nothing is queued while no client subscribes."""
    from core import messages as M
    live = FoxgloveLive("127.0.0.1", 0, max_pending_frames=2)
    client = None
    try:
        frame = M.SonarFrame(t=1.0, image=np.zeros((50, 20), np.uint8), bearings=np.linspace(-0.5, 0.5, 20),
                             range_start=0.5, bin_m=0.05)
        live.inputs(1.0, [frame] * 5, True)
        assert live.frames_dropped == 0 and live._pending == 0          # nobody watches: nothing held
        client = FoxgloveClient(live.url, timeout=10)
        assert client.pump(lambda: S.IMAGE_TOPIC in client.channels, 10)
        client.subscribe(S.IMAGE_TOPIC)
        assert client.pump(lambda: live._watching == 1, 10)
        live.inputs(1.0, [frame] * 5, True)                            # one poll, five frames
        assert live.frames_dropped == 3
        row = live.link_health()
        assert row.name == "foxglove" and row.decode_errors == 3 and row.connected and not row.stale
        assert "3 dropped" in row.detail
        assert client.pump(lambda: len(client.got.get(S.IMAGE_TOPIC, [])) == 2, 10)
    finally:
        if client is not None:
            client.close()
        live.close()


def test_the_view_goes_on_across_the_record_command_and_shows_in_the_link_panel(tmp_path):
    """A real core with --foxglove and no --record: the console's record and record_stop put
    a recorder behind the view and take it away; the view's ticks go on through both, the
    recording holds the ticks of its span, and the telemetry's links hold the view's row."""
    from core.channel import CoreClient
    port = free_port_pair()
    log = tmp_path / "core.log"
    proc, address = start_core_process("paper-calm", arm=True, log_path=log,
                                       extra=["--foxglove", str(port), "--record-dir", str(tmp_path),
                                              "--defaults", str(tmp_path / "d.toml")])
    client = core = None
    try:
        client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=120.0)
        assert client.pump(lambda: S.TICK_TOPIC in client.channels, 30)
        client.subscribe(S.TICK_TOPIC)
        n = lambda: len(client.got.get(S.TICK_TOPIC, []))
        assert client.pump(lambda: n() >= 10, 60)
        core = CoreClient(address)
        tel = None

        def telemetry():
            nonlocal tel
            tel = core.poll_telemetry() or tel
            return tel
        assert client.pump(lambda: telemetry() is not None and "foxglove" in tel["links"]
                           and tel["links"]["foxglove"]["rate_hz"] > 10, 30), tel and tel["links"]  # ticks alone: 50/s
        row = tel["links"]["foxglove"]
        assert row["connected"] and not row["stale"] and f"ws://127.0.0.1:{port}" in row["detail"], row
        ack = core.command({"op": "record", "path": "live.mcap"}, timeout_s=5)
        assert ack["ok"], ack
        at = n()
        assert client.pump(lambda: n() >= at + 25, 30)         # ticks while the recorder is behind it
        ack = core.command({"op": "record_stop"}, timeout_s=5)
        assert ack["ok"], ack
        at = n()
        assert client.pump(lambda: n() >= at + 25, 30)         # and after it went
    finally:
        for c in (client, core):
            if c is not None:
                c.close()
        os.kill(proc.pid, signal.SIGTERM)
        rc = proc.wait(timeout=30)
    assert rc == 0, log.read_text()
    assert wait_closed(tmp_path / "live.mcap")
    got = read_recording(tmp_path / "live.mcap")
    rec_t = sorted(m.data["t"] for m in got.topic(S.TICK_TOPIC))
    assert got.finished and len(rec_t) >= 5
    live_t = {_decoded(client, S.TICK_TOPIC, p)["t"] for _, p in client.got[S.TICK_TOPIC]}
    # the view saw every recorded tick, the recording every tick of its span, and the view
    # went on after it (the count during the span is the view's, which lags under load)
    assert set(rec_t) <= live_t
    assert {t for t in live_t if rec_t[0] <= t <= rec_t[-1]} == set(rec_t)
    assert max(live_t) > rec_t[-1] and min(live_t) < rec_t[0]


def wait_closed(path, timeout: float = 30.0) -> bool:
    """The record_stop's recording closed (its marker gone)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not os.path.exists(f"{path}.recording"):
            return True
        time.sleep(0.05)
    return False


def test_console_connect_refuses_foxglove_it_is_the_cores(capsys):
    from console.app import main
    assert main(["--connect", "tcp://127.0.0.1:47800", "--foxglove"]) == 2
    assert "--foxglove" in capsys.readouterr().err


def test_a_taken_port_is_refused_naming_option_and_address():
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ChannelError, match=f"--foxglove: cannot listen on 127.0.0.1:{port}"):
            FoxgloveLive("127.0.0.1", port)
