"""Regression tests for the faults that stopped or outlived a shipped core (issue 13, items 1-4).

Each runs against the real thing where the fault lived: a real ``sonarservo core`` process
(``python -m sonarservo core``) over real ZMQ sockets on loopback, real signals, real process
trees. The command budget and rate limit are also checked on a server with an injected clock,
so those tests count, they do not time.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zmq

from core.channel import (MAX_COMMAND_BYTES, MAX_COMMAND_DEPTH, CommandBudget, CommandTimeout, CoreClient,
                          CoreServer, parse_command, read_authkey)
from core.server import free_port_pair, start_core_process
from helpers import wait_for

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- helpers
def _core(tmp_path, *extra, arm=True, name="core"):
    proc, addr = start_core_process("paper-calm", arm=arm, seed=2, log_path=tmp_path / f"{name}.log",
                                    extra=["--defaults", str(tmp_path / "defaults.toml"),
                                           "--rt-priority", "0", *extra])
    return proc, addr


def _first_telemetry(client, timeout=120.0):
    """First telemetry (a fresh clone's first core compiles numba kernels as it starts)."""
    out = {}
    assert wait_for(lambda: out.setdefault("t", client.poll_telemetry()) is not None
                    or out.pop("t", None) is not None, timeout, 0.05), "no telemetry from the core"
    return out["t"]


def _newest(client, after_t, timeout=10.0):
    """Newest telemetry whose core time is later than ``after_t``."""
    box = {}

    def fresh():
        tel = client.poll_telemetry()
        if tel is not None and tel["t"] > after_t:
            box["tel"] = tel
            return True
        return False
    assert wait_for(fresh, timeout, 0.02), f"no telemetry after core time {after_t}"
    return box["tel"]


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _raw_dealer(ctx, addr):
    port = int(addr.rsplit(":", 1)[1])
    d = ctx.socket(zmq.DEALER)
    d.setsockopt(zmq.LINGER, 0)
    d.connect(f"tcp://127.0.0.1:{port + 1}")
    return d


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


# --------------------------------------------------------------------------- item 1: one short message
def test_parse_command_names_what_is_wrong_and_never_raises():
    assert parse_command(b"[" * 1000 + b"]" * 1000) == (None, "command is nested too deeply")
    assert "not JSON" in parse_command(b"\xff\xfe")[1]
    assert "not JSON" in parse_command(b"{")[1]
    assert "string 'op'" in parse_command(b"[1, 2]")[1]
    assert "string 'op'" in parse_command(b'{"op": 3}')[1]
    big = json.dumps({"op": "set", "pad": "x" * MAX_COMMAND_BYTES}).encode()
    assert parse_command(big)[1] == f"command is {len(big)} bytes; the limit is {MAX_COMMAND_BYTES}"
    assert parse_command(b'{"op": "arm", "id": 4}') == ({"op": "arm", "id": 4}, None)


def test_a_command_nested_past_the_depth_bound_is_refused_undecoded_and_one_within_it_decodes():
    inner = MAX_COMMAND_DEPTH - 2   # inside the command's object and its values
    deep = b'{"op": "set", "values": {"kx": ' + b"[" * inner + b"]" * inner + b"}}"
    cmd, error = parse_command(deep)   # MAX_COMMAND_DEPTH deep: decoded (the engine refuses the value)
    assert error is None and cmd["op"] == "set"
    deeper = deep.replace(b"[", b"[[", 1).replace(b"]", b"]]", 1)
    assert parse_command(deeper) == (None, "command is nested too deeply")
    # what is too deep is refused as such before its other faults (not JSON after the brackets)
    assert parse_command(b"[" * (MAX_COMMAND_DEPTH + 1) + b"x") == (None, "command is nested too deeply")
    # brackets inside a string are text, not depth
    text = json.dumps({"op": "set", "key": "[" * 100, "value": 1}).encode()
    assert parse_command(text) == ({"op": "set", "key": "[" * 100, "value": 1}, None)


def test_2kb_of_nested_json_is_refused_and_the_core_keeps_steering(tmp_path):
    proc, addr = _core(tmp_path)
    ctx = zmq.Context()
    client = CoreClient(addr)
    try:
        tel0 = _first_telemetry(client)
        d = _raw_dealer(ctx, addr)
        d.send_multipart([b"", b"[" * 1000 + b"]" * 1000])
        assert d.poll(5000), "no ack for the nested message"
        ack = json.loads(d.recv_multipart()[-1])
        assert ack["ok"] is False and ack["error"] == "command is nested too deeply"
        # 40 kB (over the parser's limit, under the wire limit): refused by size, unread
        d.send_multipart([b"", b'{"op": "set", "pad": "' + b"x" * 40000 + b'"}'])
        assert d.poll(5000)
        assert "the limit is" in json.loads(d.recv_multipart()[-1])["error"]
        # 10 MB with 400k keys: libzmq drops the connection before Python sees a byte
        huge = ("{" + ",".join(f'"k{i}":0' for i in range(400_000)) + "}").encode()
        d2 = _raw_dealer(ctx, addr)
        d2.send_multipart([b"", huge])
        assert client.command({"op": "set", "key": "kx", "value": 0.9}, timeout_s=5)["applied"] == 0.9
        tel = _newest(client, tel0["t"] + 1.0)
        # the newest telemetry may be from before the set was applied (a loaded machine: the 10 MB
        # send took more than that second of core time): the first one that shows it
        box = {"tel": tel}

        def shows_kx() -> bool:
            t = client.poll_telemetry()
            if t is not None:
                box["tel"] = t
            return box["tel"]["gains"]["kx"] == 0.9
        assert wait_for(shows_kx, 10, 0.02), box["tel"]["gains"]
        tel = box["tel"]
        assert proc.poll() is None and tel["mode"] == "SERVOING" and tel["gains"]["kx"] == 0.9
        assert tel["commands"]["refused"] >= 2
        d.close()
        d2.close()
    finally:
        client.close()
        ctx.destroy(linger=0)
        _stop(proc)
    assert "Traceback" not in (tmp_path / "core.log").read_text()


# --------------------------------------------------------------------------- item 2: command flood
class _FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _server_with_clients(budget, clock, n_clients=1):
    port = free_port_pair()
    srv = CoreServer(f"tcp://127.0.0.1:{port}", budget=budget, clock=clock)
    ctx = zmq.Context()
    dealers = []
    for _ in range(n_clients):
        d = ctx.socket(zmq.DEALER)
        d.setsockopt(zmq.LINGER, 0)
        d.connect(f"tcp://127.0.0.1:{port + 1}")
        dealers.append(d)
    return srv, ctx, dealers


def _queue(dealers, msgs_per_dealer, body=b'{"op": "set", "key": "kx", "value": 1}'):
    for d in dealers:
        for _ in range(msgs_per_dealer):
            d.send_multipart([b"", body])


def _serve_until(srv, handler, n_answered, timeout=10.0):
    """Ticks (each one ``serve_commands`` call, the injected clock standing still between them)
    until ``n_answered`` messages have been answered in all, however libzmq hands them over:
    the count each tick answered, in order."""
    per_tick = []

    def tick():
        per_tick.append(srv.serve_commands(handler, timeout_s=0.01))
        return srv.commands_handled + srv.commands_refused + srv.commands_dropped >= n_answered
    assert wait_for(tick, timeout, 0.0), (sum(per_tick), n_answered)
    return [n for n in per_tick if n]


def test_one_tick_answers_at_most_the_budgeted_commands_and_the_rest_wait():
    clock = _FakeClock()
    srv, ctx, (d,) = _server_with_clients(CommandBudget(max_commands=32, rate_hz=1e6, burst=1e6), clock)
    calls = []
    try:
        _queue([d], 200)
        ticks = _serve_until(srv, lambda c: calls.append(c) or {"ok": True}, 200)
        assert max(ticks) == 32 and sum(ticks) == 200 and len(calls) == 200, ticks  # nothing lost
        # only spread over ticks: each tick that stopped at the budget left the rest waiting
        assert 1 <= srv.budget_exhausted <= sum(1 for n in ticks if n == 32), (srv.budget_exhausted, ticks)
    finally:
        srv.close()
        ctx.destroy(linger=0)


def test_commands_stop_once_the_ticks_time_budget_is_spent():
    clock = _FakeClock()
    srv, ctx, (d,) = _server_with_clients(CommandBudget(max_time_s=0.002, rate_hz=1e6, burst=1e6), clock)

    def slow(cmd):  # every command costs 0.7 ms of (injected) wall time
        clock.t += 0.0007
        return {"ok": True}
    try:
        _queue([d], 50)
        ticks = _serve_until(srv, slow, 50)
        assert max(ticks) == 3 and sum(ticks) == 50, ticks  # 0, 0.7, 1.4 ms started; 2.1 ms > budget
    finally:
        srv.close()
        ctx.destroy(linger=0)


def test_flooding_client_is_rate_limited_but_another_clients_stop_goes_through():
    clock = _FakeClock()
    srv, ctx, (flood, console) = _server_with_clients(
        CommandBudget(max_commands=64, rate_hz=50, burst=25), clock, 2)
    handled = []
    try:
        _queue([flood], 300)
        console.send_multipart([b"", b'{"op": "stop", "id": 7}'])
        # ticks in one instant of the injected clock until all 301 are answered
        _serve_until(srv, lambda c: handled.append(c["op"]) or {"ok": True, "op": c["op"]}, 301)
        assert handled.count("stop") == 1
        assert handled.count("set") == 25  # the burst, no more, at one instant
        assert srv.commands_dropped == 300 - 25
        clock.t += 1.0  # one second later the client has 50 fresh tokens (capped at the burst)
        flood.send_multipart([b"", b'{"op": "set", "key": "kx", "value": 1}'])
        assert srv.serve_commands(lambda c: handled.append(c["op"]) or {"ok": True}, timeout_s=5) == 1
        assert handled.count("set") == 26
        acks = []
        while console.poll(100):
            acks.append(json.loads(console.recv_multipart()[-1]))
        assert acks == [{"ok": True, "op": "stop", "id": 7}]
        limited = json.loads(flood.recv_multipart()[-1])
        assert limited["ok"] is True or "rate limited" in limited["error"]
    finally:
        srv.close()
        ctx.destroy(linger=0)


def test_command_flood_from_four_sockets_never_starves_thrust_and_stop_still_lands(tmp_path):
    proc, addr = _core(tmp_path)
    client = CoreClient(addr)
    ctx = zmq.Context()
    stop_flood = threading.Event()
    sent = [0, 0, 0, 0]

    def flood(i):
        d = _raw_dealer(ctx, addr)
        d.setsockopt(zmq.SNDHWM, 100_000)
        body = b'{"op": "set", "key": "kx", "value": 0.7}'
        for _ in range(200_000):  # bounded: ~5 s at most
            if stop_flood.is_set():
                break
            try:
                d.send_multipart([b"", body], zmq.NOBLOCK)
                sent[i] += 1
            except zmq.Again:
                time.sleep(0.0005)
            while d.poll(0):
                d.recv_multipart()
        d.close()

    threads = [threading.Thread(target=flood, args=(i,), daemon=True) for i in range(4)]
    try:
        tel0 = _first_telemetry(client)
        for th in threads:
            th.start()
        assert wait_for(lambda: sum(sent) > 20_000, 30, 0.05)
        t_flood = _newest(client, tel0["t"])["t"]
        ack = client.command({"op": "stop"}, timeout_s=2.0)
        assert ack["ok"] and ack["applied"]["mode"] == "FAILSAFE"
        # two seconds of core time under the flood: thrust went out every period, on the wall
        # clock (the loop's own period is measured there now; it was link time, 20.0 ms, before)
        tel = _newest(client, t_flood + 2.0, timeout=20)
        # and the flood was real: over 1000 of its commands dropped by the rate limit (on a
        # loaded machine the flooding threads may need longer than 2 s to get there)
        box = {"tel": tel}

        def dropped_many() -> bool:
            t = client.poll_telemetry()
            if t is not None:
                box["tel"] = t
            return box["tel"]["commands"]["dropped"] > 1000
        assert wait_for(dropped_many, 20, 0.02), box["tel"]["commands"]
        stop_flood.set()
        assert tel["mode"] == "FAILSAFE" and tel["tau"] == [0.0, 0.0, 0.0, 0.0]
        tel = box["tel"]
        assert tel["mode"] == "FAILSAFE" and tel["tau"] == [0.0, 0.0, 0.0, 0.0]
        assert tel["loop"]["period_ms_max"] < 250.0, tel["loop"]  # 10 s gaps before the budget
        assert tel["loop"]["link_period_ms_p99"] == pytest.approx(20.0)
    finally:
        stop_flood.set()
        for th in threads:
            th.join(5)
        client.close()
        ctx.destroy(linger=0)
        _stop(proc)


# --------------------------------------------------------------------------- item 3: keyed core
CLIENT_ONLY = textwrap.dedent("""
    import sys
    from core.channel import CoreClient, read_authkey   # nothing server-side imported here
    c = CoreClient(sys.argv[1], read_authkey(sys.argv[2]))
    ack = c.command({"op": "set", "key": "kz", "value": 0.45}, timeout_s=60)
    print(ack["ok"], ack["applied"])
    c.close()
""")


def test_a_fresh_client_process_reaches_a_keyed_core_on_loopback(tmp_path):
    keyfile = tmp_path / "core.key"
    keyfile.write_bytes(b"a-secret-for-the-loopback-test-42")
    os.chmod(keyfile, 0o600)
    proc, addr = _core(tmp_path, "--authkey-file", str(keyfile), arm=False)
    keyless = CoreClient(addr)
    keyed = CoreClient(addr, read_authkey(keyfile))
    try:
        _first_telemetry(keyed)
        r = subprocess.run([sys.executable, "-c", CLIENT_ONLY, addr, str(keyfile)], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["True", "0.45"]
        # a key on loopback is a key: no key, no telemetry and no commands
        assert keyless.poll_telemetry() is None
        with pytest.raises(CommandTimeout):
            keyless.command({"op": "arm"}, timeout_s=0.5)
    finally:
        keyless.close()
        keyed.close()
        _stop(proc)


# --------------------------------------------------------------------------- item 4: lifetime
CONSOLE_THAT_DIES = textwrap.dedent("""
    import os, sys
    from core.server import start_core_process
    proc, addr = start_core_process("paper-calm", arm=True, log_path=sys.argv[1],
                                    extra=["--defaults", sys.argv[2], "--rt-priority", "0"])
    print(proc.pid, flush=True)
    os._exit(0)    # the console dies at once, long before the core has even imported
""")


def test_embedded_core_ends_when_its_console_dies_during_start_up(tmp_path):
    r = subprocess.run([sys.executable, "-c", CONSOLE_THAT_DIES, str(tmp_path / "core.log"),
                        str(tmp_path / "d.toml")], cwd=REPO, capture_output=True, text=True, timeout=60)
    pid = int(r.stdout.split()[0])
    assert wait_for(lambda: not _alive(pid), 60, 0.1), "the orphaned core is still running"
    log = (tmp_path / "core.log").read_text()
    assert "listening on" not in log  # it never started its loop, so it never armed


def test_embedded_core_ends_when_its_console_is_killed_while_running(tmp_path):
    script = CONSOLE_THAT_DIES.replace("os._exit(0)", "import time; time.sleep(600)")
    console = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "core.log"),
                                str(tmp_path / "d.toml")], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        pid = int(console.stdout.readline())
        assert wait_for(lambda: "listening on" in (tmp_path / "core.log").read_text(), 120, 0.1)
        console.kill()
        console.wait()
        assert wait_for(lambda: not _alive(pid), 20, 0.1), "the orphaned core is still running"
        assert "stopping (SIGTERM)" in (tmp_path / "core.log").read_text()
    finally:
        if console.poll() is None:
            console.kill()


def _sig_mask(status: Path, field: str) -> int:
    for line in status.read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1], 16)
    raise AssertionError(field)


def test_core_blocks_shutdown_signals_and_ends_cleanly_on_each(tmp_path):
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        proc, addr = _core(tmp_path, name=sig.name)
        client = CoreClient(addr)
        try:
            _first_telemetry(client)
            bit = 1 << (sig - 1)
            # no Python handler runs inside the main thread's code (the old handler's
            # Event.set could deadlock on the Event the main thread was waiting on): the
            # signal is blocked and collected by sigtimedwait instead
            # signal is blocked in every other thread (the main thread collects it with
            # sigtimedwait, which unblocks it only while it waits; no handler ever runs)
            others = [t for t in Path(f"/proc/{proc.pid}/task").iterdir() if t.name != str(proc.pid)]
            assert others and all(_sig_mask(t / "status", "SigBlk") & bit for t in others)
            proc.send_signal(sig)
            assert proc.wait(timeout=20) == 0
        finally:
            client.close()
            _stop(proc)
        assert f"stopping ({sig.name})" in (tmp_path / f"{sig.name}.log").read_text()
