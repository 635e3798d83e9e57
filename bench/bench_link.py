"""Link latency benchmark: device write -> sample stamped by the driver, against raw baselines.

Run: ``.venv/bin/python bench/bench_link.py [--n 300]``. Shared 2-core machine: figures are
noisy; medians of repeated runs are reported, each with its ratio to a baseline measured in the
same process (raw os.read on a pty; raw socket send/recv on loopback).

* gyro: PtyDevice.write(21-byte record) -> GyroDriver sample (pyserial reader thread + codec)
  vs a thread doing os.read on the pty slave.
* sonar: OculusServer.serve(256 x 400 frame) -> OculusClient frame arrival
  vs raw TCP sendall/recv of the same number of bytes.
* MAVLink: MavlinkAutopilot.send_tau -> MavlinkVehicle MANUAL_CONTROL received
  vs raw UDP sendto/recvfrom of 23 bytes.
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.drivers.gyro import GyroDriver  # noqa: E402
from core.drivers.mavlink import MavlinkAutopilot  # noqa: E402
from core.drivers.sonar import OculusClient  # noqa: E402
from core.messages import SonarFrame  # noqa: E402
from core.protocols.dsp3000 import encode_dsp3000  # noqa: E402
from sim.virtual import MavlinkVehicle, OculusServer, PtyDevice  # noqa: E402


def wait(pred, timeout=2.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.0002)
    return False


def gyro_latency(n: int) -> list[float]:
    d = tempfile.mkdtemp()
    dev = PtyDevice(os.path.join(d, "g"))
    drv = GyroDriver(os.path.join(d, "g"))
    wait(lambda: drv.port.connected)
    time.sleep(0.1)
    drv.drain()
    out = []
    for _ in range(n):
        t0 = time.monotonic()
        dev.write(encode_dsp3000(1.0))
        if wait(lambda: drv.records and drv._samples):
            s = drv.drain()
            out.append(s[-1].t - t0)
        time.sleep(0.005)
    drv.close()
    dev.close()
    return out


def pty_baseline(n: int) -> list[float]:
    master, slave = os.openpty()
    import tty
    tty.setraw(slave)
    got: list[float] = []
    stop = threading.Event()

    def reader():
        buf = b""
        while not stop.is_set():
            buf += os.read(slave, 64)
            while len(buf) >= 21:
                buf = buf[21:]
                got.append(time.monotonic())
    th = threading.Thread(target=reader, daemon=True)
    th.start()
    out = []
    rec = encode_dsp3000(1.0)
    for _ in range(n):
        k = len(got)
        t0 = time.monotonic()
        os.write(master, rec)
        if wait(lambda: len(got) > k):
            out.append(got[k] - t0)
        time.sleep(0.005)
    stop.set()
    os.write(master, rec)
    th.join(1.0)
    os.close(master)
    os.close(slave)
    return out


def sonar_latency(n: int) -> tuple[list[float], int]:
    head = OculusServer()
    cli = OculusClient("127.0.0.1", head.port, range_m=8.0, rate=40.0)
    wait(lambda: head.fires > 0, 3.0)
    img = np.random.default_rng(0).integers(0, 255, (400, 256), dtype=np.uint8)
    fr = SonarFrame(t=0.0, image=img, bearings=np.radians(np.linspace(-60, 60, 256)), range_start=0.0, bin_m=0.02)
    nbytes = len(head.encode(fr))
    out = []
    for _ in range(n):
        k = cli.frames
        t0 = time.monotonic()
        head._last_ping_t = -1e9
        head.serve(fr)
        if wait(lambda: cli.frames > k):
            out.append(cli.drain()[-1].t - t0)
    cli.close()
    head.close()
    return out, nbytes


def tcp_baseline(n: int, nbytes: int) -> list[float]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    c = socket.create_connection(srv.getsockname())
    s, _ = srv.accept()
    payload = bytes(nbytes)
    out = []
    for _ in range(n):
        t0 = time.monotonic()
        s.sendall(payload)
        got = 0
        while got < nbytes:
            got += len(c.recv(1 << 16))
        out.append(time.monotonic() - t0)
    for x in (c, s, srv):
        x.close()
    return out


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def mavlink_latency(n: int) -> list[float]:
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}")
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    wait(lambda: ap.vehicle_seen, 3.0)
    ap.arm()
    out = []
    for i in range(n):
        k = veh.manual_count
        t0 = time.monotonic()
        ap.send_tau(np.array([float(i % 40), 0.0, 0.0, 0.0]))
        if wait(lambda: veh.manual_count > k):
            out.append(veh.last_manual_t - t0)
        time.sleep(0.005)
    ap.close()
    veh.close()
    return out


def udp_baseline(n: int) -> list[float]:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    out = []
    for _ in range(n):
        t0 = time.monotonic()
        a.sendto(bytes(23), b.getsockname())
        b.recvfrom(64)
        out.append(time.monotonic() - t0)
    a.close()
    b.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    rows = []
    for name, run, base in (
        ("gyro pty -> GyroDriver", lambda: gyro_latency(a.n), lambda: pty_baseline(a.n)),
        ("sonar 100 KB -> OculusClient", lambda: sonar_latency(a.n // 3)[0],
         lambda: tcp_baseline(a.n // 3, sonar_latency(3)[1])),
        ("MANUAL_CONTROL -> vehicle", lambda: mavlink_latency(a.n), lambda: udp_baseline(a.n)),
    ):
        meds, bmeds = [], []
        for _ in range(a.repeats):
            meds.append(statistics.median(run()))
            bmeds.append(statistics.median(base()))
        m, b = statistics.median(meds), statistics.median(bmeds)
        rows.append((name, m, b))
        print(f"{name:32s} median {m * 1e3:7.3f} ms   baseline {b * 1e3:7.3f} ms   ratio {m / b:6.1f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
