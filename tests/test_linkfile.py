"""Link file parsing and validation: errors name the file, table and key."""
from __future__ import annotations

import re

import pytest

from core.linkfile import LinkFileError, dump_linkfile, load_linkfile, parse_linkfile

NESSIE = """
[dvl]
format = "pd0"
port = "/dev/serial/by-id/usb-FTDI_DVL-if00"
baud = 115200
mounting_deg = 45.0
stale_s = 1.0

[gyro]
port = "/dev/serial/by-id/usb-FTDI_FOG-if00"
baud = 38400
sign = -1

[depth]
port = "/dev/serial/by-id/usb-Keller_K114-if00"
baud = 9600
address = 1
echo = true
rho = 1000.0
p_atm_bar = 1.0132
poll_hz = 10

[sonar]
kind = "oculus"
host = "192.168.2.10"
port = 52100
range_m = 8.0
rate = 2
latency_s = 0.25

[autopilot]
url = "udpin:0.0.0.0:14550"
target_system = 1
X_full = 40.0
Y_full = 20.0
Z_full = 40.0
N_full = 8.0
"""


def write(tmp_path, text, name="link.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_nessie_example_parses_with_types_and_defaults(tmp_path):
    lf = load_linkfile(write(tmp_path, NESSIE))
    assert lf.devices() == ["dvl", "gyro", "depth", "sonar", "autopilot"]
    assert lf.dvl.mounting_deg == 45.0 and lf.dvl.format == "pd0"
    assert lf.gyro.sign == -1.0 and isinstance(lf.gyro.sign, float)
    assert lf.depth.echo is True and lf.depth.poll_hz == 10.0 and lf.depth.tob1_every == 10
    assert lf.sonar.rate == 2.0 and lf.sonar.latency_s == 0.25
    assert lf.autopilot.sysid == 255 and lf.autopilot.compid == 190 and lf.autopilot.N_full == 8.0


def test_dump_then_parse_round_trips(tmp_path):
    lf = load_linkfile(write(tmp_path, NESSIE))
    again = parse_linkfile(dump_linkfile(lf))
    assert again.dvl == lf.dvl and again.depth == lf.depth and again.autopilot == lf.autopilot


def test_readme_example_is_a_valid_link_file():
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    sec = readme.split("## Hardware link file", 1)[1]
    block = re.search(r"```toml\n(.*?)```", sec, re.S).group(1)
    lf = parse_linkfile(block, "README")
    assert set(lf.devices()) == {"dvl", "gyro", "depth", "sonar", "autopilot"}


@pytest.mark.parametrize("edit, message", [
    (('baud = 115200', 'baud = "fast"'), r"\[dvl\] baud: 'fast' is not an integer"),
    (('format = "pd0"', 'format = "pd4"'), r"\[dvl\] format: 'pd4' is not one of 'pd0', 'pd6'"),
    (('sign = -1', 'sign = 0.5'), r"\[gyro\] sign: 0.5 is not one of 1, -1"),
    (('echo = true', 'echo = 1'), r"\[depth\] echo: 1 is not true or false"),
    (('rho = 1000.0', 'rho = 10.0'), r"\[depth\] rho: 10 is out of bounds \[900, 1100\] kg/m\^3"),
    (('poll_hz = 10', 'poll_hz = 0'), r"\[depth\] poll_hz: 0 is out of bounds \(0, 50\] Hz"),
    (('rate = 2', 'rate = 3'), r"\[sonar\] rate: 3.0 is not one of 2, 5, 10, 15, 40"),
    (('kind = "oculus"', 'kind = "gemini"'), r"\[sonar\] kind: 'gemini' is not one of 'oculus', 'glf'"),
    (('N_full = 8.0', 'N_full = -8.0'), r"\[autopilot\] N_full: -8 is out of bounds \(0, 10000\] N m"),
    (('target_system = 1', 'target_system = 0'), r"\[autopilot\] target_system: 0 is out of bounds \[1, 255\]"),
    (('mounting_deg = 45.0', 'mounting = 45.0'), r"\[dvl\] mounting: unknown key \(known: port, format, baud, mounting_deg, stale_s, kind, host, tcp_port, model, floor_depth_m\)$"),
    (('url = "udpin:0.0.0.0:14550"', ''), r"\[autopilot\] url: missing \(required\)"),
    (('[gyro]', '[fog]'), r"unknown table \[fog\]"),
    (('url = "udpin:0.0.0.0:14550"', 'url = "14550"'), r"\[autopilot\] url: expected a pymavlink connection string"),
    (('rho = 1000.0', 'rho = nan'), r"\[depth\] rho: nan is not a finite number"),
    (('poll_hz = 10', 'poll_hz = "10"'), r"\[depth\] poll_hz: '10' is not a number"),
    (('p_atm_bar = 1.0132', 'p_atm_bar = -5'), r"\[depth\] p_atm_bar: -5 is out of bounds \[0.5, 1.2\] bar"),
    (('N_full = 8.0', 'N_full = inf'), r"\[autopilot\] N_full: inf is not a finite number"),
    (('baud = 115200', 'baud = 1.5'), r"\[dvl\] baud: 1.5 is not an integer"),
    (('baud = 115200', 'baud = true'), r"\[dvl\] baud: True is not an integer"),
])
def test_bad_values_rejected_naming_file_table_and_key(tmp_path, edit, message):
    old, new = edit
    assert old in NESSIE
    p = write(tmp_path, NESSIE.replace(old, new, 1))
    with pytest.raises(LinkFileError, match=re.escape(str(p)) + ": " + message):
        load_linkfile(p)


def test_serial_autopilot_url_with_baud_accepted(tmp_path):
    lf = load_linkfile(write(tmp_path, '[autopilot]\nurl = "/dev/serial/by-id/usb-ArduPilot-if00"\nbaud = 57600\n'))
    assert lf.autopilot.url.startswith("/dev/") and lf.autopilot.baud == 57600


def test_missing_autopilot_table_and_bad_toml(tmp_path):
    with pytest.raises(LinkFileError, match=r"\[autopilot\] table missing"):
        load_linkfile(write(tmp_path, '[gyro]\nport = "/dev/x"\n'))
    with pytest.raises(LinkFileError, match=r"link.toml: not valid TOML"):
        load_linkfile(write(tmp_path, "[dvl\nport = 1"))
    with pytest.raises(LinkFileError, match=r"nope.toml: cannot read link file"):
        load_linkfile(tmp_path / "nope.toml")


def test_signing_key_file_resolved_relative_and_checked(tmp_path):
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "mav.key").write_bytes(bytes(32))
    text = '[autopilot]\nurl = "udpin:127.0.0.1:14550"\nsigning_key_file = "keys/mav.key"\n'
    lf = load_linkfile(write(tmp_path, text))
    assert lf.autopilot.signing_key_file == str((tmp_path / "keys" / "mav.key").resolve())
    (tmp_path / "keys" / "mav.key").write_bytes(bytes(16))
    with pytest.raises(LinkFileError, match=r"\[autopilot\] signing_key_file: .*mav.key holds 16 bytes"):
        load_linkfile(tmp_path / "link.toml")
    with pytest.raises(LinkFileError, match=r"\[autopilot\] signing_key_file: .*other.key does not exist"):
        load_linkfile(write(tmp_path, text.replace("mav.key", "other.key")))


def test_glf_source_needs_existing_path(tmp_path):
    text = '[autopilot]\nurl = "udpin:127.0.0.1:14550"\n[sonar]\nkind = "glf"\n'
    with pytest.raises(LinkFileError, match=r'\[sonar\] path: missing \(required for kind = "glf"\)'):
        load_linkfile(write(tmp_path, text))
    with pytest.raises(LinkFileError, match=r"\[sonar\] path: .*log.glf does not exist"):
        load_linkfile(write(tmp_path, text + 'path = "log.glf"\n'))


def test_ident_table_sizes_the_manoeuvre_the_hardware_core_flies(tmp_path):
    """[ident]: the identification manoeuvre for this vehicle and tank (core.manoeuvre); it
    round-trips, a bad value names the table and key, and the hardware core's engine flies it."""
    from core.engine import EngineConfig
    from core.manoeuvre import parse_ident
    from core.recording import codec
    text = NESSIE + '\n[ident]\naxes = ["surge", "yaw"]\namplitudes = [0.1, 0.2]\nstep_s = 4.0\n'
    lf = load_linkfile(write(tmp_path, text))
    want = parse_ident({"axes": ["surge", "yaw"], "amplitudes": [0.1, 0.2], "step_s": 4.0})
    assert lf.ident == want and lf.devices() == ["dvl", "gyro", "depth", "sonar", "autopilot"]
    assert parse_linkfile(dump_linkfile(lf)).ident == want
    assert load_linkfile(write(tmp_path, NESSIE)).ident is None
    p = write(tmp_path, text.replace("step_s = 4.0", 'step_s = "abc"'))
    with pytest.raises(LinkFileError, match=re.escape(str(p)) + r": \[ident\] step_s: 'abc' is not a number"):
        load_linkfile(p)
    cfg = EngineConfig(ident=lf.ident)   # what core.server.hardware_parts builds from it
    assert codec.config_from_json(codec.config_to_json(cfg)) == cfg   # and a recording keeps it
