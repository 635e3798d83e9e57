"""The hardware link file: which device is on which port, in which format (TOML).

One table per device (``[dvl] kind`` "rdi" or "waterlinked"), each a frozen dataclass below whose keys are declared once
(:mod:`core.fields`: type, unit, bounds, default, one-line doc; docs/HARDWARE.md's key tables
are rendered from them): ``[dvl]`` :class:`DvlConfig`, ``[gyro]`` :class:`GyroConfig`,
``[depth]`` :class:`DepthConfig`, ``[sonar]`` :class:`SonarConfig` (kind "oculus", "glf" or
"ping360"; a Ping360's sector is steered by the engine and its SonarBeams followed),
``[autopilot]`` :class:`AutopilotConfig`, ``[mount]`` :class:`core.mount.MountConfig` (the
water's sound speed, the head's range scale, offset and yaw; or ``file = "mount.toml"``,
``sonarservo calibrate``'s output), and ``[ident]``, the identification manoeuvre this
vehicle flies in its tank (:func:`core.manoeuvre.parse_ident`; default its IDENT_DEFAULTS).
Every table but ``[autopilot]`` is optional (a missing device is not polled and reports no
health).

Angles at this edge are degrees (``_deg``), everything else SI. Relative paths
(``signing_key_file``, the GLF ``path``) are taken from the link file's folder. Errors name
the file, the table and the key: ``link.toml: [dvl] baud: 'fast' is not an integer``.
See docs/HARDWARE.md "Hardware link file" for a complete example.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

from core.drivers import STALE_S_MAX
from core.drivers.dvl import FORMATS
from core.drivers.serial_port import BAUD_MAX, BAUD_MIN
from core.drivers.sonar import RATES_HZ
from core.manoeuvre import IdentPlan, parse_ident
from core.mount import MountConfig, parse_mount
from core.fields import Rule, parse_table, setting, validate
from core.validate import ParameterError, integer, text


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


def _url(key: str, url: str) -> str:
    """A pymavlink connection string: SCHEME:HOST:PORT (port 1-65535) or a serial device."""
    text(key, url, nonempty=True)
    scheme, _, rest = url.partition(":")
    if scheme in NET_SCHEMES:
        host, colon, port = rest.rpartition(":")
        if not (colon and host and port.isdigit()):
            raise ParameterError(f"{key}: {url!r} needs HOST:PORT after '{scheme}:' "
                                 f"(e.g. 'udpin:0.0.0.0:14550')")
        try:
            integer("port", int(port), 1, 65535)
        except ParameterError as e:
            raise ParameterError(f"{key}: {e} in {url!r}") from None
    elif not (url.startswith(("/", "serial:")) or url.upper().startswith("COM")):
        raise ParameterError(f"{key}: expected a pymavlink connection string like "
                             f"'udpin:127.0.0.1:14550' or a serial device path, got {url!r}")
    return url


def _port(doc: str = "serial device (a /dev/serial/by-id/ path keeps its name across boots)"):
    return setting(doc=doc, nonempty=True)


def _baud(default: int):
    return setting(default, lo=BAUD_MIN, hi=BAUD_MAX, doc="line rate, bit/s")


def _stale(default: float):
    return setting(default, lo=0.0, lo_open=True, hi=STALE_S_MAX, unit="s",
                   doc="a sample older than this is stale (the device's health says so)")


def _rho():
    return setting(998.0, lo=RHO_BOUNDS[0], hi=RHO_BOUNDS[1], unit="kg/m^3",
                   doc="water density for pressure -> depth")


def _p_atm():
    return setting(1.01325, lo=P_ATM_BAR_BOUNDS[0], hi=P_ATM_BAR_BOUNDS[1], unit="bar",
                   doc="surface pressure, absolute (take it at the surface before the dive)")


#: The DVL kinds: a Teledyne RDI (PD0 or PD6 on a serial line) or a Water Linked A50 / A125
#: (its JSON API on TCP ``host:tcp_port``, or its ``wrz`` sentences on the serial ``port``).
DVL_KINDS = ("rdi", "waterlinked")
#: Water Linked's JSON API port (core.protocols.waterlinked.TCP_PORT).
WATERLINKED_TCP_PORT = 16171


def _dvl_has_a_line(cfg: "DvlConfig", key) -> None:
    if cfg.kind == "rdi" and not cfg.port.strip():
        raise ParameterError(f"{key('port')}: {cfg.port!r} is empty (kind = \"rdi\" needs the serial device)")
    if cfg.kind == "waterlinked" and not (cfg.host.strip() or cfg.port.strip()):
        raise ParameterError(f"{key('host')}: missing (kind = \"waterlinked\" needs host, for its TCP "
                             f"API, or port, a serial device)")


#: ``[dvl]``'s cross-field rule: a line to the DVL.
DVL_RULES = (Rule("dvl needs a line", 'kind = "rdi" needs port; kind = "waterlinked" needs host or port',
                  _dvl_has_a_line),)


@dataclass(frozen=True, slots=True)
class DvlConfig:
    """``[dvl]``: Teledyne RDI DVL, PD0 or PD6, or a Water Linked A50 / A125 (keys: docs/HARDWARE.md)."""

    port: str = setting("", doc="serial device (a /dev/serial/by-id/ path keeps its name across boots); "
                        'kind = "waterlinked": only for its serial sentences')
    format: str = setting("pd0", choices=FORMATS, only_if=("kind", "rdi"),
                          doc="output format the DVL is set up for")
    baud: int = _baud(115200)
    mounting_deg: float = setting(0.0, lo=-180.0, hi=180.0, unit="deg",
                                  doc="yaw of the DVL forward axis from body x, clockwise positive")
    stale_s: float = _stale(1.0)
    kind: str = setting("rdi", choices=DVL_KINDS, doc="the DVL: a Teledyne RDI or a Water Linked")
    host: str = setting("", doc='the Water Linked DVL\'s address (192.168.194.95 from the factory)')
    tcp_port: int = setting(WATERLINKED_TCP_PORT, lo=1, hi=65535, only_if=("kind", "waterlinked"),
                            doc="its JSON API's TCP port")
    model: str = setting("a50", choices=("a50", "a125"), only_if=("kind", "waterlinked"),
                         doc="whose bounds a report is held to")
    floor_depth_m: float | None = setting(None, lo=0.0, lo_open=True, hi=11000.0, unit="m",
                                          doc="the water's depth where the vehicle works, if "
                                          "known (a z_d within 1 m of it refused); none: the "
                                          "DVL's altitude alone")

    def __post_init__(self) -> None:
        validate(self, DVL_RULES)


@dataclass(frozen=True, slots=True)
class GyroConfig:
    """``[gyro]``: KVH DSP-3000 fibre-optic gyro."""

    port: str = _port()
    baud: int = _baud(38400)
    sign: float = setting(1.0, choices=(1, -1),
                          doc="+1: clockwise (seen from above) positive; calibrate by turning")
    stale_s: float = _stale(0.1)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class DepthConfig:
    """``[depth]``: Keller Series 33X on an RS-485 converter, polled."""

    port: str = _port()
    baud: int = _baud(9600)
    address: int = setting(1, lo=0, hi=255, doc="bus address (250: transparent)")
    echo: bool = setting(False, doc="the converter echoes every byte it sends (K-114: true)")
    rho: float = _rho()
    p_atm_bar: float = _p_atm()
    poll_hz: float = setting(10.0, lo=0.0, lo_open=True, hi=50.0, unit="Hz",
                             doc="pressure polls (F73 P1) per second")
    tob1_every: int = setting(10, lo=0, hi=10000,
                              doc="read the temperature (TOB1) every Nth poll; 0 = never")
    stale_s: float = _stale(0.5)

    def __post_init__(self) -> None:
        validate(self)


def _glf_has_path(cfg: "SonarConfig", key) -> None:
    if cfg.kind == "glf" and not cfg.path:
        raise ParameterError(f"{key('path')}: missing (required for kind = \"glf\")")


def _ping360_keys(cfg: "SonarConfig", key) -> None:
    """A Ping360's keys within its bounds (core.limits: PING360_RANGE, PING360_SOUND_SPEED)."""
    if cfg.kind != "ping360":
        return
    from core.drivers.ping360 import BAUD_MIN as PING_BAUD_MIN
    from core.limits import PING360_RANGE, PING360_SOUND_SPEED
    from core.validate import bounded, choice
    choice(key("transport"), cfg.transport, ("udp", "serial"))
    if cfg.transport == "udp":
        text(key("host"), cfg.host, nonempty=True)
    elif not cfg.path:
        raise ParameterError(f"{key('path')}: missing (a serial device; required for transport = \"serial\")")
    else:
        integer(key("baud"), cfg.baud, PING_BAUD_MIN, BAUD_MAX)
    bounded(key("range_m"), cfg.range_m, PING360_RANGE.lo, PING360_RANGE.hi, unit="m")
    bounded(key("speed_of_sound"), cfg.speed_of_sound, PING360_SOUND_SPEED.lo, PING360_SOUND_SPEED.hi,
            unit="m/s")


#: ``[sonar]``'s cross-field rules: a Gemini log replay names its file; a Ping360's range and
#: speed of sound are the head's (core.limits), its line a host or a serial path.
SONAR_RULES = (Rule("glf needs a path", 'kind = "glf" needs path', _glf_has_path),
               Rule("ping360 keys", 'kind = "ping360": range_m 0.3-50 m, speed_of_sound 1350-1650 m/s, '
                    'transport = "udp" needs host, "serial" needs path', _ping360_keys))
#: The sonar kinds, and the port each listens on when the link file names none (0).
SONAR_KINDS = ("oculus", "glf", "ping360")
#: An Oculus's TCP data port; an Ethernet Ping360's UDP port (BlueOS bridges a serial Ping360
#: to UDP 9092 instead: give ``port = 9092`` then).
SONAR_DEFAULT_PORT = {"oculus": 52100, "ping360": 12345}


@dataclass(frozen=True, slots=True)
class SonarConfig:
    """``[sonar]``: an Oculus M-series over TCP, or a Gemini log (``.glf``) replayed."""

    kind: str = setting(doc="the sonar", choices=SONAR_KINDS)
    host: str = setting("127.0.0.1", nonempty=True, only_if=("kind", "oculus"),
                        doc="the Oculus's (or the Ping360's, kind = \"ping360\") address")
    port: int = setting(0, lo=0, hi=65535, doc="its TCP (Oculus) or UDP (Ping360) port; 0: the kind's own, "
                        "52100 or 12345 (BlueOS bridges a serial Ping360 to 9092)")
    range_m: float = setting(8.0, lo=0.1, hi=120.0, unit="m", only_if=("kind", "oculus"),
                             doc="range fired (SimpleFire)")
    rate: float = setting(2.0, choices=RATES_HZ, only_if=("kind", "oculus"),
                          doc="ping rate, Hz (SimpleFire pingRate)")
    latency_s: float = setting(0.0, lo=0.0, hi=2.0, unit="s",
                               doc="frames are stamped on arrival minus this")
    gain_pct: float = setting(50.0, lo=0.0, hi=100.0, unit="%", only_if=("kind", "oculus"),
                              doc="receiver gain")
    master_mode: int = setting(1, choices=(1, 2), only_if=("kind", "oculus"),
                               doc="1: low frequency, wide; 2: high frequency, narrow")
    path: str = setting("", doc='the Gemini log (kind = "glf"; relative to the link file)')
    loop: bool = setting(False, doc="replay the log over and over")
    stale_s: float = _stale(2.0)
    transport: str = setting("udp", choices=("udp", "serial"), only_if=("kind", "ping360"),
                             doc="Ping360: udp (host, port) or serial (path, baud)")
    baud: int = _baud(115200)
    speed_of_sound: float = setting(1500.0, unit="m/s", doc="Ping360: the water's (the head does not know it)")
    sector_deg: float = setting(360.0, lo=0.0, lo_open=True, hi=360.0, unit="deg",
                                doc="Ping360: width of the sector scanned")
    heading_deg: float = setting(0.0, lo=-360.0, hi=360.0, unit="deg",
                                 doc="Ping360: centre of the sector from the head's mark, clockwise")
    step_grad: int = setting(1, lo=1, hi=10, doc="Ping360: gradians between pings (1 = 0.9 deg)")
    gain_setting: int = setting(1, choices=(0, 1, 2), doc="Ping360: 0 low, 1 normal, 2 high")

    def __post_init__(self) -> None:
        validate(self, SONAR_RULES)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """``[autopilot]``: ArduSub over MAVLink 2; the core is its ground station."""

    url: str = setting(doc="pymavlink connection string: udpin:HOST:PORT, tcp:HOST:PORT or a "
                       "serial device path", check=_url,
                       allowed="`udpin`/`udpout`/`udp`/`tcp`/`tcpin:HOST:PORT`, a device path")
    baud: int = _baud(115200)
    sysid: int = setting(255, lo=1, hi=255, doc="the core's MAVLink system id (a GCS's)")
    compid: int = setting(190, lo=1, hi=255, doc="the core's component id (MAV_COMP_ID_MISSIONPLANNER)")
    target_system: int = setting(1, lo=1, hi=255, doc="the vehicle's system id")
    target_component: int = setting(1, lo=1, hi=255, doc="the autopilot's component id")
    X_full: float = setting(40.0, lo=0.0, lo_open=True, hi=FULL_SCALE_MAX, unit="N",
                            doc="surge force at full stick (x = 1000) at pilot gain 1")
    Y_full: float = setting(20.0, lo=0.0, lo_open=True, hi=FULL_SCALE_MAX, unit="N",
                            doc="sway force at y = 1000, gain 1")
    Z_full: float = setting(40.0, lo=0.0, lo_open=True, hi=FULL_SCALE_MAX, unit="N",
                            doc="heave force at z = 0 / 1000 (500 neutral), gain 1")
    N_full: float = setting(8.0, lo=0.0, lo_open=True, hi=FULL_SCALE_MAX, unit="N m",
                            doc="yaw moment at r = 1000, gain 1")
    signing_key_file: str = setting("", doc="MAVLink 2 signing key, 32 bytes (relative to the "
                                    "link file); empty = unsigned")
    manual_hz: float = setting(10.0, lo=MANUAL_HZ_BOUNDS[0], hi=MANUAL_HZ_BOUNDS[1], unit="Hz",
                               doc="MANUAL_CONTROL rate (ArduSub's pilot-input failsafe wants >= 10)")
    ack_timeout_s: float = setting(1.5, lo=0.0, lo_open=True, hi=ACK_TIMEOUT_MAX_S, unit="s",
                                   doc="longest wait for a COMMAND_ACK")
    rho: float = _rho()
    p_atm_bar: float = _p_atm()
    mode: str = setting("MANUAL", choices=("MANUAL", "STABILIZE", "ALT_HOLD", "POSHOLD", ""),
                        doc='set by DO_SET_MODE before arming unless already; "" = leave it')
    # the control loop counts as dead (GCS heartbeat stops) after this long without a command
    loop_timeout_s: float = setting(1.0, lo=0.0, lo_open=True, hi=LOOP_TIMEOUT_MAX_S, unit="s",
                                    doc="no command from the loop for this long: the GCS "
                                    "heartbeat stops (under ArduSub's FS_GCS_TIMEOUT)")
    nav_latency_s: float = setting(0.03, lo=0.0, hi=0.5, unit="s",
                                   doc="ATTITUDE and SCALED_PRESSURE2 are stamped at arrival minus this "
                                   "(the autopilot as gyro and depth; docs/HARDWARE.md)")

    def __post_init__(self) -> None:
        validate(self)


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
    #: the ``[mount]`` table: sound speed and the sonar head's calibration (None: defaults)
    mount: MountConfig | None = None

    def devices(self) -> list[str]:
        return [k for k in TABLES if getattr(self, k) is not None]


def _build(cls, table: str, data, where: str):
    return parse_table(cls, data, where, table, error=LinkFileError)


def parse_linkfile(text: str, where: str = "<link file>", base: Path | None = None) -> LinkFile:
    """Parse and validate link-file text. Relative paths are resolved against ``base``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise LinkFileError(f"{where}: not valid TOML: {e}") from None
    for k in doc:
        if k not in TABLES and k not in ("ident", "mount"):
            raise LinkFileError(f"{where}: unknown table [{k}] (expected: {', '.join(TABLES)}, "
                                f"ident, mount)")
    if "autopilot" not in doc:
        raise LinkFileError(f"{where}: [autopilot] table missing (required: thrusters and arming)")
    cfgs = {k: _build(cls, k, doc[k], where) for k, cls in TABLES.items() if k in doc}
    if "ident" in doc:
        try:
            cfgs["ident"] = parse_ident(doc["ident"])
        except ValueError as e:
            raise LinkFileError(f"{where}: [ident] {e}") from None
    base = base or Path(".")
    if "mount" in doc:
        cfgs["mount"] = parse_mount(doc["mount"], where, base, error=LinkFileError)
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
    if son is not None and son.port == 0 and son.kind in SONAR_DEFAULT_PORT:
        son = cfgs["sonar"] = dataclasses.replace(son, port=SONAR_DEFAULT_PORT[son.kind])
    if son is not None and son.kind == "ping360" and son.transport == "serial" and not son.path.startswith("/"):
        cfgs["sonar"] = dataclasses.replace(son, path=str((base / son.path).resolve()))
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
            if getattr(cfg, f.name) is not None:   # (an optional key not given: TOML has no none)
                out.append(f"{f.name} = {_toml_value(getattr(cfg, f.name))}")
    if lf.mount is not None:
        from core.fields import as_table
        out.append("\n[mount]")
        out += [f"{k} = {_toml_value(v)}" for k, v in as_table(lf.mount).items() if v is not None]
    if lf.ident is not None:
        out.append("\n[ident]")
        for k, v in lf.ident.as_dict().items():
            out.append(f"{k} = " + (f"[{', '.join(_toml_value(x) for x in v)}]" if isinstance(v, list)
                                    else _toml_value(v)))
    return "\n".join(out) + "\n"
