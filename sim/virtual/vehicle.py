"""The whole virtual vehicle: the simulator paced to the wall clock behind every device,
the DVL stream, the link file, and the ``sonarservo vehicle`` command line."""
from __future__ import annotations

import math
import os
import socket
import sys
import threading
import time
from pathlib import Path

from core.protocols.oculus import TCP_PORT as SONAR_PORT, UDP_STATUS_PORT as SONAR_STATUS_PORT
from sim.virtual.autopilot import MavlinkVehicle
from sim.virtual.gyro import Dsp3000Device
from sim.virtual.keller import KellerSlave
from sim.virtual.oculus import OculusServer
from sim.virtual.pty import PtyDevice


#: The autopilot's endpoints of ``sonarservo vehicle`` (docs/HARDWARE.md): it sends to the
#: core at UDP 127.0.0.1:CORE_PORT and to a ground station at 127.0.0.1:GCS_PORT.
CORE_PORT = 14555
GCS_PORT = 14550
#: The water temperature every simulated sensor reports, degC: the Keller's T/TOB1, the
#: DVL's, the autopilot's SCALED_PRESSURE2 (its depth sensor) and the Oculus ping and status.
WATER_TEMPERATURE_C = 15.0
#: The sonar's endpoints of ``sonarservo vehicle`` are a real Oculus head's: TCP SONAR_PORT
#: (52100) for data, UDP SONAR_STATUS_PORT (52102) for its status, sent to 127.0.0.1 only.


class VirtualVehicle:
    """The simulator, paced to the wall clock, behind every device's real wire format.

    Parameters
    ----------
    scenario : str
        Scenario name or TOML path (``sim.scenario.load_scenario``).
    run_dir : path
        Where the pty symlinks and the link file go.
    speed : float
        Simulated seconds per wall second (1 = real time; device rates scale with it, so the
        core's arrival-time stamps are only faithful at 1).
    seed : int or None
        Overrides the scenario's seed.
    keller_echo : bool
        The virtual RS-485 converter echoes requests (and the link file says so).
    signing_key : bytes or None
        MAVLink 2 signing on the autopilot link.
    dvl_hz, gyro_hz : float
        DSP-3000 output rate; DVL rate when the simulator has no sensor suite (else the
        suite's DVL rate).
    dvl_format : {"pd0", "pd6"}
        What the DVL streams.
    step_s : float
        Simulation step per pacing tick, s (the simulator's own physics dt must divide it).
    truth_out : path or None
        CSV of the true wall distance/yaw/depth at 10 Hz (``t_monotonic,sim_t,x,psi,z,armed``)
        for scoring a run from outside; never sent to the core.
    core_port : int
        UDP port on 127.0.0.1 the autopilot sends to for the core (the link file's
        ``udpin:127.0.0.1:PORT``); 0 = a free port (``mav_port`` says which).
    gcs_port : int or None
        A second autopilot endpoint, UDP 127.0.0.1:PORT, for a ground station (QGroundControl's
        and MAVProxy's default ``udpin`` port 14550); messages are routed between the two, so
        both see everything and both can command. None: no ground-station endpoint.
    sonar_port : int
        TCP port on 127.0.0.1 of the simulated Oculus (the link file's sonar port); 0 = a free
        port. ``sonarservo vehicle`` uses a real head's 52100.
    sonar_status_port : int or None
        UDP port on 127.0.0.1 the Oculus sends its status datagram to once a second (a real
        head broadcasts on 52102); None = no status.
    js_gain : float
        The autopilot's JS_GAIN_DEFAULT: 1.0, the pilot gain a wall-following core needs (its
        full scale is the law's tau_max at gain 1; ArduSub's own default 0.5 would deliver
        half of it, and the core refuses to arm on that: ``HardwareLink.arm_refusal``).
    """

    def __init__(self, scenario: str = "paper-calm", run_dir: str | os.PathLike | None = None, *,
                 speed: float = 1.0, seed: int | None = None, keller_echo: bool = False,
                 signing_key: bytes | None = None, signing_key_file: str = "",
                 dvl_hz: float = 5.0, gyro_hz: float = 100.0, step_s: float = 0.01,
                 rho: float = 1000.0, p_atm_bar: float = 1.01325,
                 truth_out: str | os.PathLike | None = None, dvl_format: str = "pd0",
                 core_port: int = 0, gcs_port: int | None = GCS_PORT, sonar_port: int = 0,
                 sonar_status_port: int | None = None, js_gain: float = 1.0) -> None:
        import tempfile

        from core.drivers.mavlink import ManualScaling
        from sim.scenario import build, load_scenario

        if not 0 < speed <= 20:
            raise ValueError(f"vehicle: speed must be in (0, 20], got {speed!r}")
        if dvl_format not in ("pd0", "pd6"):
            raise ValueError(f"vehicle: dvl_format must be pd0 or pd6, got {dvl_format!r}")
        self.dvl_format = dvl_format
        self.scenario = load_scenario(scenario)
        self.simulator, self.simlink, self.engine_config = build(self.scenario, seed)
        self.params = getattr(self.simulator, "params", None)
        self.run_dir = Path(run_dir or tempfile.mkdtemp(prefix="sonarservo-vehicle-"))
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.speed = float(speed)
        self.step_s = float(step_s)
        self.rho, self.p_atm_bar = rho, p_atm_bar
        self.dvl_period = 1.0 / dvl_hz
        self.keller_echo = keller_echo
        self.signing_key_file = signing_key_file
        tau_max = (40.0, 20.0, 40.0, 8.0)
        if isinstance(self.params, dict) and "tau_max" in self.params:
            tau_max = tuple(float(v) for v in self.params["tau_max"])
        self.scaling = ManualScaling(*tau_max)
        self._sonar_rate_hz = 0.0  # the rate the simulator renders at once the head was fired
        self.sonar = None
        self._make_devices(keller_echo, gyro_hz, sonar_port, sonar_status_port)
        if core_port:
            self.mav_port = int(core_port)
        else:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.mav_port = s.getsockname()[1]
            s.close()
        self.gcs_port = gcs_port
        urls = [f"udpout:127.0.0.1:{self.mav_port}"]
        if gcs_port is not None:
            urls.append(f"udpout:127.0.0.1:{int(gcs_port)}")
        self.mav = MavlinkVehicle(urls, scaling=self.scaling, signing_key=signing_key,
                                  p_atm_bar=p_atm_bar, rho=rho, js_gain=js_gain)
        # state shared with the devices
        self.depth = float(self.scenario.z0)
        self.attitude = (0.0, 0.0, 0.0)
        self.rates = (0.0, 0.0, 0.0)
        self.dvl_last = None
        self.truth = None  # latest WallTruth from a rendered frame, with its sim time
        self.truth_log: list[tuple[float, float, float, float]] = []  # (wall t, x, psi, z) at 10 Hz
        self.dvl_ensembles = 0
        self.frames_rendered = 0
        self.sim_t = 0.0
        self._next_dvl = 0.0
        self._next_att = 0.0
        self._ens = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sonar_latency_s = float(getattr(getattr(self.simulator, "sonar", None), "latency_s", 0.0) or 0.0)
        self.truth_out = None
        if truth_out is not None:  # scoring only: the core never sees this
            self.truth_out = open(truth_out, "w")
            self.truth_out.write("t_monotonic,sim_t,x,psi,z,armed\n")

    # ------------------------------------------------------------------ devices
    def _make_devices(self, keller_echo: bool, gyro_hz: float, sonar_port: int, sonar_status_port) -> None:
        """The Nessie suite: DVL, gyro and Keller on ptys, the Oculus on TCP (a subclass serves
        another vehicle's: sim.virtual.bluerov2)."""
        self.dvl_dev = PtyDevice(self.run_dir / "dvl")
        self.gyro_dev = PtyDevice(self.run_dir / "gyro")
        self.depth_dev = PtyDevice(self.run_dir / "depth")
        self.gyro = Dsp3000Device(self.gyro_dev, gyro_hz)
        self.keller = KellerSlave(self.depth_dev, self._p1_bar, lambda: WATER_TEMPERATURE_C,
                                  echo=keller_echo)
        self.sonar = OculusServer("127.0.0.1", int(sonar_port), status_port=sonar_status_port,
                                  temperature_c=lambda: WATER_TEMPERATURE_C)

    def _close_devices(self) -> None:
        self.sonar.close()
        self.keller.close()
        for d in (self.dvl_dev, self.gyro_dev, self.depth_dev):
            d.close()

    # ------------------------------------------------------------------ device feeds
    def _p1_bar(self) -> float:
        return self.p_atm_bar + self.rho * 9.80665 * self.depth / 1e5

    def _emit_dvl(self, sample) -> None:
        from datetime import datetime, timezone

        self._ens += 1
        alt = sample.altitude
        if not math.isfinite(alt):  # the sensor model gave none: the true height over the floor
            alt = float(self.simulator.world.floor_depth - self.simulator.eta[2])
        kw = dict(time=datetime.now(timezone.utc), u=sample.u if sample.valid else 0.0,
                  v=sample.v if sample.valid else 0.0, w=sample.w if sample.valid else 0.0,
                  valid=sample.valid, heading=self.attitude[2], pitch=self.attitude[1],
                  roll=self.attitude[0], depth=self.depth, temperature=WATER_TEMPERATURE_C)
        if self.dvl_format == "pd0":
            from core.protocols.pd0 import build_ensemble, encode_pd0
            data = encode_pd0(build_ensemble(ensemble_number=self._ens, ranges_m=alt, **kw))
        else:
            from core.protocols.pd6 import build_ensemble, encode_pd6
            data = encode_pd6(build_ensemble(altitude=alt, **kw))
        self.dvl_dev.write(data)
        self.dvl_ensembles += 1

    def _handle_samples(self, samples, dt: float) -> None:
        """Feed the devices: sensor-suite samples when the simulator has a suite (noise, rates
        and dropouts as modelled there), else the true state (noise-free)."""
        from core.messages import (AttitudeSample, DepthSample, DvlSample, GyroSample,
                                   SonarFrame)
        gyro_r = None
        for s in samples:
            if isinstance(s, GyroSample):
                if s.valid:
                    gyro_r = s.r
            elif isinstance(s, DvlSample):
                self.dvl_last = s
                self._emit_dvl(s)
            elif isinstance(s, DepthSample):
                self.depth = s.z
            elif isinstance(s, AttitudeSample):
                self.attitude = (s.phi, s.theta, s.psi)
            elif isinstance(s, SonarFrame):
                self.frames_rendered += 1
                self.sonar.serve(s)
        sim = self.simulator
        if sim.sensors is None:  # no sensor models: the devices report the true state
            eta, nu = sim.eta, sim.nu
            self.attitude = (float(eta[3]), float(eta[4]), float(eta[5]))
            self.depth = float(eta[2])
            gyro_r = float(nu[5])
            self.rates = (float(nu[3]), float(nu[4]), float(nu[5]))
            if self.sim_t + 1e-9 >= self._next_dvl:
                self._emit_dvl(DvlSample(self.sim_t, float(nu[0]), float(nu[1]), float(nu[2]),
                                         altitude=float(sim.world.floor_depth - eta[2])))
                self._next_dvl += self.dvl_period
        elif gyro_r is not None:
            self.rates = (0.0, 0.0, gyro_r)
        self.gyro.feed(self.rates[2], dt, self.sim_t)
        if self.sim_t + 1e-9 >= self._next_att:
            nu, eta = sim.nu, sim.eta
            self.mav.publish(*self.attitude, *self.rates, self.depth, WATER_TEMPERATURE_C,
                             u=float(nu[0]), v=float(nu[1]), w=float(nu[2]),
                             north=float(eta[0]), east=float(eta[1]))
            self._next_att += 0.1  # the autopilot's state at 10 Hz (it sends at its own rates)
            tr = sim.wall_truth()
            if tr is not None:
                self.truth = tr
                row = (time.monotonic(), tr.x, tr.psi, float(sim.eta[2]))
                self.truth_log.append(row)
                if self.truth_out is not None:
                    self.truth_out.write(f"{row[0]:.4f},{self.sim_t:.3f},{row[1]:.5f},{row[2]:.6f},"
                                         f"{row[3]:.5f},{int(self.mav.armed)}\n")
                    self.truth_out.flush()

    def step(self) -> None:
        """One pacing tick: thrust from the autopilot, advance, serve the devices."""
        if self.mav.armed and not self.simlink.armed:
            self.simlink.arm()
        elif not self.mav.armed and self.simlink.armed:
            self.simlink.disarm()
        self.simlink.send_tau(self.mav.tau())
        rate = self.sonar.rate_hz if self.sonar is not None else 0.0
        if rate > 0 and rate != self._sonar_rate_hz and hasattr(self.simulator, "set_sonar_rate"):
            self.simulator.set_sonar_rate(rate)  # render as often as the head was told to ping
            self._sonar_rate_hz = rate
        self.simlink.advance(self.step_s)
        self.sim_t += self.step_s
        self._handle_samples(self.simlink.poll(), self.step_s)

    def run(self, duration_s: float | None = None) -> None:
        """Run paced to the wall clock until :meth:`stop` (or ``duration_s`` wall seconds)."""
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            due = int((now - t0) * self.speed / self.step_s)
            n = 0
            while k < due and n < 50:  # catch up, but never spiral
                self.step()
                k += 1
                n += 1
            if k < due:
                k = due  # fell more than 0.5 s behind: drop the backlog rather than burst
            self._stop.wait(max(0.0, t0 + (k + 1) * self.step_s / self.speed - time.monotonic()))

    def start(self) -> "VirtualVehicle":
        self._thread = threading.Thread(target=self.run, name="virtual-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def close(self) -> None:
        self.stop()
        self.mav.close()
        self._close_devices()
        if self.truth_out is not None:
            self.truth_out.close()
            self.truth_out = None

    # ------------------------------------------------------------------ link file
    def linkfile(self):
        from core.linkfile import (AutopilotConfig, DepthConfig, DvlConfig, GyroConfig, LinkFile,
                                   SonarConfig)
        sc = self.scenario.sonar
        rate = float(sc.get("rate_hz", 2.0))
        return LinkFile(
            dvl=DvlConfig(port=str(self.run_dir / "dvl"), format=self.dvl_format, baud=115200, stale_s=1.0),
            gyro=GyroConfig(port=str(self.run_dir / "gyro"), baud=38400, sign=1.0, stale_s=0.1),
            depth=DepthConfig(port=str(self.run_dir / "depth"), baud=9600, address=1,
                              echo=self.keller_echo, rho=self.rho, p_atm_bar=self.p_atm_bar,
                              poll_hz=10.0, stale_s=0.5),
            sonar=SonarConfig(kind="oculus", host="127.0.0.1", port=self.sonar.port,
                              range_m=float(sc.get("range_m", 8.0)), rate=rate if rate in (2.0, 5.0, 10.0) else 2.0,
                              latency_s=self.sonar_latency_s, stale_s=2.0),
            autopilot=AutopilotConfig(url=f"udpin:127.0.0.1:{self.mav_port}", X_full=self.scaling.X_full,
                                      Y_full=self.scaling.Y_full, Z_full=self.scaling.Z_full,
                                      N_full=self.scaling.N_full, rho=self.rho, p_atm_bar=self.p_atm_bar,
                                      signing_key_file=self.signing_key_file))

    def write_linkfile(self, path: str | os.PathLike) -> Path:
        from core.linkfile import dump_linkfile
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(dump_linkfile(self.linkfile()))
        os.replace(tmp, path)
        return path


def main(argv: list[str] | None = None) -> int:
    """``sonarservo vehicle [SCENARIO] --link-out LINK.toml [--speed S] [--seed N]``."""
    import signal

    from core.validate import OptionParser, option
    port = option(int, 0, 65535)
    ap = OptionParser(prog="sonarservo vehicle",
                                 description="Run a virtual vehicle that serves the real device "
                                             "protocols on loopback (ptys, TCP, UDP).")
    ap.add_argument("scenario", nargs="?", default="paper-calm", help="scenario name or TOML (default paper-calm)")
    ap.add_argument("--link-out", required=True, help="write the link file for the core here")
    ap.add_argument("--speed", type=option(float, 0, 1000, lo_open=True), default=1.0,
                    help="simulated seconds per wall second, (0, 1000] (default 1)")
    ap.add_argument("--seed", type=option(int, 0), default=None, help="override the scenario's seed")
    ap.add_argument("--run-dir", default=None, help="folder for the pty links (default: a temp folder)")
    ap.add_argument("--keller-echo", action="store_true", help="echo Keller requests like a K-114 converter")
    ap.add_argument("--dvl-format", choices=("pd0", "pd6"), default="pd0", help="DVL output format (default pd0)")
    ap.add_argument("--signing-key", default=None, help="32-byte MAVLink 2 signing key file (both ends)")
    ap.add_argument("--duration", type=option(float, 0, lo_open=True, unit="s"), default=None,
                    help="stop after this many wall seconds")
    ap.add_argument("--truth-out", default=None, help="CSV of the true wall distance, yaw, depth at 10 Hz (scoring)")
    ap.add_argument("--core-port", type=port, default=CORE_PORT,
                    help=f"UDP port on 127.0.0.1 the autopilot sends to for the core (default {CORE_PORT}; 0: a free one)")
    ap.add_argument("--sonar-port", type=port, default=SONAR_PORT,
                    help=f"TCP port on 127.0.0.1 of the simulated Oculus (default {SONAR_PORT}, a real head's; 0: a free one)")
    ap.add_argument("--sonar-status-port", type=port, default=SONAR_STATUS_PORT,
                    help=f"UDP port on 127.0.0.1 for the Oculus status datagrams (default {SONAR_STATUS_PORT}; 0: none)")
    ap.add_argument("--gcs-port", type=port, default=GCS_PORT,
                    help=f"UDP port on 127.0.0.1 for a ground station beside the core (default {GCS_PORT}, "
                         "QGroundControl's and MAVProxy's; 0: none)")
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:   # -h, or a bad option: its one-line error printed
        return int(e.code or 0)
    key = None
    key_file = ""
    if a.signing_key:
        from core.drivers.mavlink import load_signing_key
        try:
            key = load_signing_key(a.signing_key)
        except (OSError, ValueError) as e:
            print(f"sonarservo vehicle: {e}", file=sys.stderr)
            return 2
        key_file = str(Path(a.signing_key).resolve())
    try:
        veh = VirtualVehicle(a.scenario, a.run_dir, speed=a.speed, seed=a.seed, keller_echo=a.keller_echo,
                             signing_key=key, signing_key_file=key_file, truth_out=a.truth_out,
                             dvl_format=a.dvl_format, core_port=a.core_port,
                             gcs_port=a.gcs_port or None, sonar_port=a.sonar_port,
                             sonar_status_port=a.sonar_status_port or None)
    except (ValueError, OSError) as e:
        print(f"sonarservo vehicle: {e}", file=sys.stderr)
        return 2
    out = veh.write_linkfile(a.link_out)
    gcs = f", ground station udpin:127.0.0.1:{veh.gcs_port}" if veh.gcs_port else ""
    status = f", status to udp 127.0.0.1:{veh.sonar.status_addr[1]}" if veh.sonar.status_addr else ""
    print(f"sonarservo vehicle: scenario {veh.scenario.name}, link file {out}, autopilot to the core "
          f"at udpin:127.0.0.1:{veh.mav_port}{gcs}, Oculus at tcp 127.0.0.1:{veh.sonar.port}{status}", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: (stop.set(), veh._stop.set()))
    try:
        veh.run(a.duration)
    finally:
        veh.close()
    return 0
