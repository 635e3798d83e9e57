"""The hardware link file: which device is on which port, in which format (TOML).

One table per device; every table but ``[autopilot]`` is optional (a missing device is not
polled and reports no health)::

    [dvl]        format = "pd0" | "pd6", port, baud, mounting_deg, stale_s
    [gyro]       port, baud, sign (+1 | -1), stale_s
    [depth]      port, baud, address, echo, rho, p_atm_bar, poll_hz, tob1_every, stale_s
    [sonar]      kind = "oculus" | "glf"; oculus: host, port, range_m, rate (Hz: 2, 5, 10, 15, 40),
                 latency_s, gain_pct, master_mode; glf: path, loop; both: stale_s
    [autopilot]  url (udpin:HOST:PORT, tcp:HOST:PORT or a serial device path), baud, sysid, compid, target_system, target_component, X_full, Y_full, Z_full,
                 N_full, signing_key_file, manual_hz, ack_timeout_s, loop_timeout_s, rho, p_atm_bar,
                 mode
                 (set by DO_SET_MODE before arming unless already; "" = leave it)
    [ident]      the identification manoeuvre this vehicle flies in its tank (IDENT): axes,
                 amplitudes, step_s, rest_s, sweep_s, sweep_hz, sweep_amplitude, lead_s, hold_depth
                 (core.manoeuvre; optional, default its IDENT_DEFAULTS)

Angles at this edge are degrees (``_deg``), everything else SI. Relative paths
(``signing_key_file``, the GLF ``path``) are taken from the link file's folder. Errors name
the file, the table and the key: ``link.toml: [dvl] baud: 'fast' is not an integer`` (the
checks are :mod:`core.validate`'s).
See docs/HARDWARE.md "Hardware link file" for a complete example.
"""
from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

from core.drivers import STALE_S_MAX
from core.drivers.dvl import FORMATS
from core.drivers.serial_port import BAUD_MAX, BAUD_MIN
from core.drivers.sonar import RATES_HZ
from core.manoeuvre import IdentPlan, parse_ident
from core.validate import ParameterError, bounded, choice, flag, integer, number, text


class LinkFileError(ValueError):
    """A link file that cannot be used; the message names file, table and key."""


#: Water density, kg/m^3 (fresh to salt water), and surface pressure, bar (absolute; a tank
#: at sea level or a lake up to ~5 km), for pressure -> depth.
RHO_BOUNDS = (900.0, 1100.0)
P_ATM_BAR_BOUNDS = (0.5, 1.2)
#: Full-scale force (N) and yaw moment (N m) of MANUAL_CONTROL: above 0, at most this.
FULL_SCALE_MAX = 10000.0
#: MANUAL_CONTROL rate, Hz: ArduSub's pilot-input failsafe wants >= 10 Hz.
MANUAL_HZ_BOUNDS = (10.0, 100.0)
#: Longest wait for a COMMAND_ACK, s.
ACK_TIMEOUT_MAX_S = 30.0
#: Longest control-loop silence before the GCS heartbeat stops, s (below ArduSub's
#: FS_GCS_TIMEOUT, 5 s by default, so its failsafe still fires on time).
LOOP_TIMEOUT_MAX_S = 5.0
#: pymavlink connection-string schemes that take HOST:PORT.
NET_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


def _baud(value: int) -> None:
    integer("baud", value, BAUD_MIN, BAUD_MAX)


def _stale(value: float) -> None:
    bounded("stale_s", value, 0.0, STALE_S_MAX, lo_open=True, unit="s")


def _water(rho: float, p_atm_bar: float) -> None:
    bounded("rho", rho, *RHO_BOUNDS, unit="kg/m^3")
    bounded("p_atm_bar", p_atm_bar, *P_ATM_BAR_BOUNDS, unit="bar")


def _url(url: str) -> None:
    """A pymavlink connection string: SCHEME:HOST:PORT (port 1-65535) or a serial device."""
    text("url", url, nonempty=True)
    scheme, _, rest = url.partition(":")
    if scheme in NET_SCHEMES:
        host, colon, port = rest.rpartition(":")
        if not (colon and host and port.isdigit()):
            raise ParameterError(f"url: {url!r} needs HOST:PORT after '{scheme}:' "
                                 f"(e.g. 'udpin:0.0.0.0:14550')")
        try:
            integer("port", int(port), 1, 65535)
        except ParameterError as e:
            raise ParameterError(f"url: {e} in {url!r}") from None
    elif not (url.startswith(("/", "serial:")) or url.upper().startswith("COM")):
        raise ParameterError(f"url: expected a pymavlink connection string like "
                             f"'udpin:127.0.0.1:14550' or a serial device path, got {url!r}")


@dataclass(frozen=True, slots=True)
class DvlConfig:
    port: str
    format: str = "pd0"
    baud: int = 115200
    mounting_deg: float = 0.0
    stale_s: float = 1.0

    def check(self) -> None:
        text("port", self.port, nonempty=True)
        choice("format", self.format, FORMATS)
        _baud(self.baud)
        bounded("mounting_deg", self.mounting_deg, -180.0, 180.0, unit="deg")
        _stale(self.stale_s)


@dataclass(frozen=True, slots=True)
class GyroConfig:
    port: str
    baud: int = 38400
    sign: float = 1.0
    stale_s: float = 0.1

    def check(self) -> None:
        text("port", self.port, nonempty=True)
        _baud(self.baud)
        choice("sign", self.sign, (1, -1))
        _stale(self.stale_s)


@dataclass(frozen=True, slots=True)
class DepthConfig:
    port: str
    baud: int = 9600
    address: int = 1
    echo: bool = False
    rho: float = 998.0
    p_atm_bar: float = 1.01325
    poll_hz: float = 10.0
    tob1_every: int = 10
    stale_s: float = 0.5

    def check(self) -> None:
        text("port", self.port, nonempty=True)
        _baud(self.baud)
        integer("address", self.address, 0, 255)      # 250: transparent
        _water(self.rho, self.p_atm_bar)
        bounded("poll_hz", self.poll_hz, 0.0, 50.0, lo_open=True, unit="Hz")
        integer("tob1_every", self.tob1_every, 0, 10000)
        _stale(self.stale_s)


@dataclass(frozen=True, slots=True)
class SonarConfig:
    kind: str
    host: str = "127.0.0.1"
    port: int = 52100
    range_m: float = 8.0
    rate: float = 2.0
    latency_s: float = 0.0
    gain_pct: float = 50.0
    master_mode: int = 1
    path: str = ""
    loop: bool = False
    stale_s: float = 2.0

    def check(self) -> None:
        choice("kind", self.kind, ("oculus", "glf"))
        if self.kind == "oculus":
            text("host", self.host, nonempty=True)
            integer("port", self.port, 1, 65535)
            bounded("range_m", self.range_m, 0.1, 120.0, unit="m")
            choice("rate", self.rate, RATES_HZ)   # Hz, the Oculus ping rates
            choice("master_mode", self.master_mode, (1, 2))  # 1: LF wide, 2: HF narrow
            bounded("gain_pct", self.gain_pct, 0.0, 100.0, unit="%")
        elif not self.path:
            raise ParameterError("path: missing (required for kind = \"glf\")")
        bounded("latency_s", self.latency_s, 0.0, 2.0, unit="s")
        _stale(self.stale_s)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    url: str
    baud: int = 115200
    sysid: int = 255
    compid: int = 190
    target_system: int = 1
    target_component: int = 1
    X_full: float = 40.0
    Y_full: float = 20.0
    Z_full: float = 40.0
    N_full: float = 8.0
    signing_key_file: str = ""
    manual_hz: float = 10.0
    ack_timeout_s: float = 1.5
    rho: float = 998.0
    p_atm_bar: float = 1.01325
    mode: str = "MANUAL"
    loop_timeout_s: float = 1.0

    def check(self) -> None:
        _url(self.url)
        choice("mode", self.mode, ("MANUAL", "STABILIZE", "ALT_HOLD", "POSHOLD", ""))
        for k in ("sysid", "compid", "target_system", "target_component"):
            integer(k, getattr(self, k), 1, 255)
        for k in ("X_full", "Y_full", "Z_full", "N_full"):
            bounded(k, getattr(self, k), 0.0, FULL_SCALE_MAX, lo_open=True,
                    unit="N m" if k == "N_full" else "N")
        bounded("manual_hz", self.manual_hz, *MANUAL_HZ_BOUNDS, unit="Hz")
        bounded("ack_timeout_s", self.ack_timeout_s, 0.0, ACK_TIMEOUT_MAX_S, lo_open=True, unit="s")
        # the control loop counts as dead (GCS heartbeat stops) after this long without a command
        bounded("loop_timeout_s", self.loop_timeout_s, 0.0, LOOP_TIMEOUT_MAX_S, lo_open=True, unit="s")
        _water(self.rho, self.p_atm_bar)
        _baud(self.baud)


TABLES = {"dvl": DvlConfig, "gyro": GyroConfig, "depth": DepthConfig, "sonar": SonarConfig,
          "autopilot": AutopilotConfig}


@dataclass(frozen=True, slots=True)
class LinkFile:
    """A validated link file. ``path`` is where it was read from (None if built in code)."""

    autopilot: AutopilotConfig
    dvl: DvlConfig | None = None
    gyro: GyroConfig | None = None
    depth: DepthConfig | None = None
    sonar: SonarConfig | None = None
    path: Path | None = None
    #: the ``[ident]`` table: the identification manoeuvre sized for this vehicle and tank
    ident: IdentPlan | None = None

    def devices(self) -> list[str]:
        return [k for k in TABLES if getattr(self, k) is not None]


#: the validator of each field type (core.validate); an int field takes a whole number
_BY_TYPE = {bool: flag, int: integer, float: number, str: text}


def _build(cls, table: str, data, where: str):
    if not isinstance(data, dict):
        raise LinkFileError(f"{where}: [{table}] must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kw = {}
    try:
        for k in data:
            if k not in names:
                raise ValueError(f"unknown key {k!r} (expected one of: {', '.join(names)})")
        for f in dataclasses.fields(cls):
            if f.name in data:
                kw[f.name] = _BY_TYPE[hints[f.name]](f.name, data[f.name])
            elif f.default is dataclasses.MISSING:
                raise ValueError(f"{f.name}: missing (required)")
        cfg = cls(**kw)
        cfg.check()
    except ValueError as e:
        raise LinkFileError(f"{where}: [{table}] {e}") from None
    return cfg


def parse_linkfile(text: str, where: str = "<link file>", base: Path | None = None) -> LinkFile:
    """Parse and validate link-file text. Relative paths are resolved against ``base``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise LinkFileError(f"{where}: not valid TOML: {e}") from None
    for k in doc:
        if k not in TABLES and k != "ident":
            raise LinkFileError(f"{where}: unknown table [{k}] (expected: {', '.join(TABLES)}, ident)")
    if "autopilot" not in doc:
        raise LinkFileError(f"{where}: [autopilot] table missing (required: thrusters and arming)")
    cfgs = {k: _build(cls, k, doc[k], where) for k, cls in TABLES.items() if k in doc}
    if "ident" in doc:
        try:
            cfgs["ident"] = parse_ident(doc["ident"])
        except ValueError as e:
            raise LinkFileError(f"{where}: [ident] {e}") from None
    base = base or Path(".")
    ap = cfgs["autopilot"]
    if ap.signing_key_file:
        key = (base / ap.signing_key_file).resolve()
        if not key.is_file():
            raise LinkFileError(f"{where}: [autopilot] signing_key_file: {key} does not exist")
        if key.stat().st_size != 32:
            raise LinkFileError(f"{where}: [autopilot] signing_key_file: {key} holds "
                                f"{key.stat().st_size} bytes, a MAVLink 2 key is 32")
        cfgs["autopilot"] = dataclasses.replace(ap, signing_key_file=str(key))
    son = cfgs.get("sonar")
    if son is not None and son.kind == "glf":
        p = (base / son.path).resolve()
        if not p.is_file():
            raise LinkFileError(f"{where}: [sonar] path: {p} does not exist")
        cfgs["sonar"] = dataclasses.replace(son, path=str(p))
    return LinkFile(**cfgs)


def load_linkfile(path: str | Path) -> LinkFile:
    """Read, parse and validate a link file (errors name the file, table and key)."""
    path = Path(path)
    try:
        body = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise LinkFileError(f"{path}: cannot read link file: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise LinkFileError(f"{path}: not a text (UTF-8) file: byte {e.object[e.start]:#04x} "
                            f"at offset {e.start}") from None
    lf = parse_linkfile(body, where=str(path), base=path.parent)
    return dataclasses.replace(lf, path=path)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def dump_linkfile(lf: LinkFile) -> str:
    """TOML text for a link file (every key written, defaults included); parse_linkfile inverts it."""
    out = ["# sonarservo hardware link file (see README, 'Hardware link file')"]
    for table in TABLES:
        cfg = getattr(lf, table)
        if cfg is None:
            continue
        out.append(f"\n[{table}]")
        for f in dataclasses.fields(cfg):
            out.append(f"{f.name} = {_toml_value(getattr(cfg, f.name))}")
    if lf.ident is not None:
        out.append("\n[ident]")
        for k, v in lf.ident.as_dict().items():
            out.append(f"{k} = " + (f"[{', '.join(_toml_value(x) for x in v)}]" if isinstance(v, list)
                                    else _toml_value(v)))
    return "\n".join(out) + "\n"
