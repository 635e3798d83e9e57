"""END-TO-END (the one long test, ~45 s): the core against the virtual vehicle, all real.

``sonarservo vehicle paper-calm`` runs in its own process, paced to the wall clock (speed 1:
the core stamps samples on arrival with time.monotonic(), so a sim speed-up would not be
faithful). It serves the DVL (PD0) and DSP-3000 on ptys, the Keller 33X slave on a pty (with
K-114 echo), the sonar as an Oculus head on TCP and the autopilot as an ArduSub-like MAVLink
vehicle on UDP (MAVLink 2 signed), and writes the link file. In this process the core is the real Engine on a
HardwareLink built from that link file: every sample goes through the real drivers and
codecs, thrust goes out as MANUAL_CONTROL and arming as COMMAND_LONG.

Shown: over 40 s of paper-calm the true sonar-to-wall distance converges from 4.0 m towards
x_d = 2.5 m (error 1.5 m at the start), yaw and depth settle, and each device delivers at
its configured rate (within 10 %) with no decode errors. Scored from the vehicle's truth CSV,
which the core never sees.
"""
from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest

from core.clock import run_realtime
from core.engine import SERVOING, Engine
from core.hwlink import HardwareLink
from core.messages import (AttitudeSample, AutopilotState, DepthSample, DvlSample, GyroSample,
                           SonarFrame)
from sim.scenario import build, load_scenario

from helpers import wait_for as _wait_for

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

RUN_S = 40.0
EXPECTED_HZ = {"dvl": 5.0, "gyro": 100.0, "depth": 10.0, "sonar": 2.0, "attitude": 10.0, "heartbeat": 1.0}
KIND = {DvlSample: "dvl", GyroSample: "gyro", DepthSample: "depth", SonarFrame: "sonar",
        AttitudeSample: "attitude", AutopilotState: "heartbeat"}


class CountingLink:
    """Delegates to the HardwareLink and records the arrival time of every polled sample."""

    def __init__(self, link: HardwareLink) -> None:
        self.link = link
        self.arrivals: dict[str, list[float]] = {k: [] for k in EXPECTED_HZ}

    def poll(self):
        out = self.link.poll()
        for s in out:
            self.arrivals[KIND[type(s)]].append(s.t)
        return out

    def __getattr__(self, name):
        return getattr(self.link, name)

    @property
    def armed(self) -> bool:
        return self.link.armed


def wait_for(pred, timeout, step=0.05):
    """:func:`helpers.wait_for`, polling every 50 ms (a whole vehicle in a subprocess)."""
    return _wait_for(pred, timeout, step)


@pytest.fixture
def vehicle(tmp_path):
    link = tmp_path / "link.toml"
    truth = tmp_path / "truth.csv"
    key = tmp_path / "mav.key"
    key.write_bytes(os.urandom(32))  # MAVLink 2 signing on both ends
    log = open(tmp_path / "vehicle.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sonarservo", "vehicle", "paper-calm", "--link-out", str(link),
         "--run-dir", str(tmp_path / "dev"), "--truth-out", str(truth), "--keller-echo",
         "--signing-key", str(key), "--core-port", "0", "--gcs-port", "0",  # free port, no GCS
         "--sonar-port", "0", "--sonar-status-port", "0"],  # a free Oculus port, no status datagrams
        stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        if not wait_for(lambda: link.exists() or proc.poll() is not None, 120.0):  # numba may compile first
            pytest.fail("virtual vehicle wrote no link file within 120 s")
        if proc.poll() is not None:
            pytest.fail(f"virtual vehicle exited: {(tmp_path / 'vehicle.log').read_text()}")
        yield link, truth
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def last_truth_armed(path) -> str:
    """The ``armed`` field of the truth CSV's last complete row ("" if none yet)."""
    lines = [ln for ln in open(path).read().split("\n")[1:-1] if ln]  # the last piece may be a torn row
    return lines[-1].rsplit(",", 1)[1] if lines else ""


def read_truth(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_core_converges_on_virtual_vehicle_through_link_file_40s(vehicle):
    linkfile, truth_csv = vehicle
    _, _, cfg = build(load_scenario("paper-calm"))
    hw = HardwareLink(linkfile)
    link = CountingLink(hw)
    try:
        assert hw.linkfile.depth.echo is True and hw.linkfile.autopilot.signing_key_file
        # navigation fresh and the autopilot heard before arming
        assert wait_for(lambda: all(not h.stale and h.connected for h in hw.health().values()), 15.0), \
            {k: (h.stale, h.connected, h.detail) for k, h in hw.health().items()}
        engine = Engine(link, cfg)
        engine.tick()
        ack = engine.command({"op": "arm"})
        assert ack["ok"], ack
        t_arm = time.monotonic()
        modes = Counter()
        run_realtime(engine, link, duration=RUN_S, on_tick=lambda e: modes.update([e.mode]))
        health = hw.health()
        ack = engine.command({"op": "disarm"})
        assert ack["ok"] and not ack["applied"]["armed"], ack
        assert wait_for(lambda: not hw.armed, 2.0)
        assert wait_for(lambda: last_truth_armed(truth_csv) == "0", 3.0)  # a truth row after it
    finally:
        hw.close()

    tr = read_truth(truth_csv)
    t = tr["t_monotonic"] - t_arm
    at_arm = tr["x"][np.argmin(np.abs(t))]
    e0 = abs(at_arm - cfg.setpoint.x_d)
    last = (t > RUN_S - 10.0) & (t <= RUN_S)
    e_end = np.abs(tr["x"][last] - cfg.setpoint.x_d)
    print(f"\ne2e: |e_x| at arm {e0:.3f} m, last 10 s mean {e_end.mean():.3f} max {e_end.max():.3f} m; "
          f"psi last 10 s max {np.degrees(np.abs(tr['psi'][last])).max():.2f} deg; "
          f"z last 10 s mean {tr['z'][last].mean():.3f} m; modes {dict(modes)}")
    assert e0 == pytest.approx(1.5, abs=0.1)  # paper-calm starts 4.0 m from the wall, x_d 2.5 m
    assert e_end.max() < 0.15 and e_end.mean() < 0.1 * e0  # error shrunk by > 90 %
    assert np.degrees(np.abs(tr["psi"][last])).max() < 3.0
    assert abs(tr["z"][last].mean() - cfg.setpoint.z_d) < 0.1
    assert modes[SERVOING] > 0.8 * sum(modes.values())
    assert tr["armed"][-1] == 0  # the disarm reached the vehicle

    # each device at its configured rate, measured at the core over the armed run
    rates = {}
    for k, ts in link.arrivals.items():
        ts = np.array([x for x in ts if t_arm + 5.0 <= x <= t_arm + RUN_S - 1.0])
        rates[k] = (len(ts) - 1) / (ts[-1] - ts[0])
    print("e2e rates at the core (Hz):", {k: round(v, 2) for k, v in rates.items()})
    for k, hz in EXPECTED_HZ.items():
        assert rates[k] == pytest.approx(hz, rel=0.10), (k, rates[k])
    for k in ("dvl", "gyro", "depth", "sonar"):
        assert health[k].decode_errors == 0, (k, health[k])
        assert health[k].connected and not health[k].stale
