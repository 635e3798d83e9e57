"""PD0 decoder, stream and encoder against the real recordings in tests/data/dvl/."""
from __future__ import annotations

import json
import math
import re
import struct
import subprocess
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from core.protocols import DecodeError
from core.protocols.pd0 import (
    BAD_VELOCITY, Pd0Stream, build_ensemble, checksum, decode_pd0, encode_pd0, iter_pd0,
    to_dvl_sample,
)

_RECORD = re.compile(r"^\s*- ", re.M)
_INT = re.compile(r"\b(\w+):\s*(-?\d+(?:\.\d+)?)(?=[,\s}])")
_TYPE = re.compile(r"particle_type:\s*(\w+)")


def read_ooi_yaml(path) -> list[dict]:
    """Tiny reader for the OOI particle YAML files: one dict per particle holding its scalar
    numeric fields and ``particle_type`` (lists and strings are skipped). Handles both the
    block style and the multi-line flow style ``- {k: v, ...}`` those files mix."""
    text = path.read_text()
    body = text[text.index("data:"):]
    out = []
    for chunk in _RECORD.split(body)[1:]:
        rec: dict = {k: (float(v) if "." in v else int(v)) for k, v in _INT.findall(chunk)}
        m = _TYPE.search(chunk)
        rec["particle_type"] = m.group(1) if m else ""
        out.append(rec)
    return out


def ooi_ensembles(path) -> list[dict]:
    """Group particles per ensemble: a velocity particle (with ensemble_number) opens one,
    the bottom-track particle that follows is merged into it under 'bt'."""
    ens: list[dict] = []
    for rec in read_ooi_yaml(path):
        if "ensemble_number" in rec and rec["particle_type"].startswith("adcp_velocity"):
            ens.append({"vel": rec})
        elif rec["particle_type"].startswith("adcp_bottom_track_") and "config" not in rec["particle_type"]:
            ens[-1]["bt"] = rec
    return ens


# OOI names the four BT velocity slots in wire order; for ship/instrument data it calls slot 0
# "forward" although RDI's ship order is stbd, fwd, up, err (docs/PROTOCOLS.md §1.5) -- only the
# order matters for comparing raw values.
_SLOTS = {
    "adcp_bottom_track_earth": ("eastward", "northward", "upward", "error"),
    "adcp_bottom_track_inst": ("forward", "starboard", "vertical", "error"),
}


@pytest.mark.parametrize("name, yml, n_expected", [
    ("adcp_auv_51.pd0", "adcp_auv_51.yml", 51),
    ("NE051400.PD0", "NE051400.yml", 193),
    ("ND072022.PD0", "ND072022_recov.yml", 1),
])
def test_every_ensemble_matches_ooi_decoded_values(data_dir, name, yml, n_expected):
    data = (data_dir / "dvl" / name).read_bytes()
    stream = Pd0Stream()
    decoded = stream.feed(data)
    assert (stream.errors, stream.skipped_bytes) == (0, 0)
    expected = ooi_ensembles(data_dir / "dvl" / yml)
    assert len(decoded) == len(expected) == n_expected
    n_checked = 0
    for ens, exp in zip(decoded, expected):
        vel, bt = exp["vel"], exp["bt"]
        vl = ens.variable
        assert vl.ensemble_number == vel["ensemble_number"]
        assert (vl.heading_cdeg, vl.pitch_cdeg, vl.roll_cdeg) == (vel["heading"], vel["pitch"], vel["roll"])
        assert vl.temperature_cdegc == vel["temperature"]
        slots = _SLOTS[bt["particle_type"]]
        assert ens.bottom.velocity_mm_s == tuple(bt[f"bt_{s}_velocity"] for s in slots)
        assert ens.bottom.range_cm == tuple(bt[f"bt_beam{i}_range"] for i in range(1, 5))
        assert ens.bottom.correlation == tuple(bt[f"bt_beam{i}_correlation"] for i in range(1, 5))
        n_checked += 1
    assert n_checked == n_expected


def test_worked_example_first_ensemble_of_adcp_auv_51(data_dir):
    data = (data_dir / "dvl/adcp_auv_51.pd0").read_bytes()
    ens = decode_pd0(data)
    assert ens.n_bytes == 432 and ens.checksum == 0x94A8
    assert ens.data_types == (0x0000, 0x0080, 0x0100, 0x0200, 0x0300, 0x0400, 0x0600, 0x2000)
    f, v, b = ens.fixed, ens.variable, ens.bottom
    assert (f.firmware_version, f.firmware_revision, f.system_config, f.ex) == (19, 13, 0x424B, 0x17)
    assert f.coord_frame == "ship" and f.tilts_used and f.three_beam_allowed and f.bin_mapping
    assert f.frequency_hz == 600e3 and f.convex and not f.up_facing
    assert math.isclose(math.degrees(f.beam_angle), 30.0)
    assert (f.n_beams, f.n_cells) == (4, 8)
    assert v.ensemble_number == 14
    assert v.time == datetime(2014, 12, 19, 17, 17, 55, 940000)
    assert v.speed_of_sound_m_s == 1500
    assert math.isclose(math.degrees(v.heading), 260.67)
    assert math.isclose(math.degrees(v.pitch), -4.58)
    assert math.isclose(math.degrees(v.roll), 3.40)
    assert math.isclose(v.temperature, 5.18)
    assert (b.pings_per_ensemble, b.corr_min, b.amp_min, b.percent_good_min, b.mode) == (4, 220, 30, 0, 5)
    assert b.error_velocity_max_mm_s == 1000
    assert b.range_cm == (1423, 1426, 1369, 1481)
    np.testing.assert_allclose(b.range_m, [14.23, 14.26, 13.69, 14.81])
    assert b.velocity_mm_s == (-58, -137, 12, -3)
    assert b.eval_amplitude == (73, 69, 70, 67) and b.percent_good == (100,) * 4
    assert ens.velocity.shape == (8, 4) and ens.velocity.dtype == np.int16
    s = to_dvl_sample(ens, t=12.5)
    assert s.valid and s.t == 12.5
    assert (s.u, s.v, s.w) == pytest.approx((0.137, 0.058, 0.012), abs=1e-12)
    assert s.altitude == pytest.approx(np.mean([14.23, 14.26, 13.69, 14.81]))


def test_mounting_rotation_45deg_turns_forward_into_both_axes(data_dir):
    ens = decode_pd0((data_dir / "dvl/adcp_auv_51.pd0").read_bytes())
    s0 = to_dvl_sample(ens, 0.0)
    s45 = to_dvl_sample(ens, 0.0, mounting_deg=45.0)
    c = math.cos(math.radians(45))
    assert s45.u == pytest.approx(c * (s0.u - s0.v))
    assert s45.v == pytest.approx(c * (s0.u + s0.v))
    assert s45.w == pytest.approx(s0.w)


def test_ne051400_ensemble_32_earth_frame_values(data_dir):
    ens = iter_pd0((data_dir / "dvl/NE051400.PD0").read_bytes())
    e = next(x for x in ens if x.variable.ensemble_number == 32)
    assert e.fixed.ex == 0x1F and e.fixed.coord_frame == "earth" and e.fixed.length == 58
    assert e.bottom.range_cm == (6879, 7125, 6561, 7626)
    assert e.bottom.velocity_mm_s == (59, 156, -38, 3)
    s = to_dvl_sample(e, 0.0)
    assert s.valid
    # speed over ground is preserved by the rotation: |(E, N, U)| = |(u, v, w)|
    assert math.hypot(s.u, s.v, s.w) == pytest.approx(math.hypot(0.059, 0.156, 0.038))
    # with zero attitude the earth frame maps straight onto NED: u = -N, v = -E, w = +U
    s0 = to_dvl_sample(e, 0.0, attitude=(0.0, 0.0, 0.0))
    assert (s0.u, s0.v, s0.w) == pytest.approx((-0.156, -0.059, -0.038))
    n_valid = sum(to_dvl_sample(x, 0.0).valid for x in ens)
    assert n_valid == 163  # data/README.md: 163 of 193 with valid bottom track


def test_lost_bottom_gives_invalid_sample_with_nan(data_dir):
    ens = decode_pd0((data_dir / "dvl/ND072022.PD0").read_bytes())
    assert ens.bottom.velocity_mm_s == (BAD_VELOCITY,) * 4 and ens.bottom.range_cm == (0, 0, 0, 0)
    assert np.all(np.isnan(ens.bottom.velocity)) and np.all(np.isnan(ens.bottom.range_m))
    s = to_dvl_sample(ens, 1.0)
    assert not s.valid and math.isnan(s.u) and math.isnan(s.altitude)


def test_nd161646_status_data_type_decodes(data_dir):
    ens = iter_pd0((data_dir / "dvl/ND161646.PD0").read_bytes())
    assert len(ens) == 38
    assert all(0x0500 in e.data_types and e.status.shape == (40, 4) for e in ens)
    assert not any(to_dvl_sample(e, 0.0).valid for e in ens)


def test_vmdas02_os_beam_coordinates_all_690_decode(data_dir):
    data = (data_dir / "dvl/vmdas02_os.ENR").read_bytes()
    s = Pd0Stream()
    ens = s.feed(data)
    assert len(ens) == 690 and s.errors == 0 and s.skipped_bytes == 0
    assert all(e.fixed.coord_frame == "beam" for e in ens)
    assert all(0x3000 in e.data_types for e in ens)
    assert ens[0].fixed.frequency_hz == 75e3 and ens[0].velocity.shape == (80, 4)
    numbers = [e.variable.ensemble_number for e in ens]
    assert numbers == list(range(numbers[0], numbers[0] + 690))
    assert ens[0].bottom.range_cm == (34783, 33445, 33111, 34114)
    # beam -> instrument: Z = (b1+b2+b3+b4) / (4 cos 30deg); first ensemble beams -49 52 37 -31 mm/s
    d = to_dvl_sample(ens[0], 0.0)
    assert d.valid and d.w == pytest.approx((-49 + 52 + 37 - 31) / 1000 / (4 * math.cos(math.radians(30))))


def test_stream_one_byte_at_a_time_gives_the_same_51_ensembles(data_dir):
    data = (data_dir / "dvl/adcp_auv_51.pd0").read_bytes()
    s = Pd0Stream()
    out = []
    for i in range(len(data)):
        out += s.feed(data[i:i + 1])
    assert [e.ensemble_number for e in out] == [e.ensemble_number for e in iter_pd0(data)]
    assert len(out) == 51 and s.errors == 0 and s.skipped_bytes == 0


def test_stream_resyncs_over_garbage_and_counts_bad_checksums(data_dir):
    data = (data_dir / "dvl/adcp_auv_51.pd0").read_bytes()
    ens = iter_pd0(data)
    n0, n1 = ens[0].n_bytes, ens[1].n_bytes
    first, second, rest = data[:n0], data[n0:n0 + n1], data[n0 + n1:]
    corrupt = bytearray(second)
    corrupt[100] ^= 0xFF  # checksum now wrong
    garbage = b"\x00\x00\x7f\x7f\x05" + bytes(range(7))  # includes a false sync
    s = Pd0Stream()
    out = s.feed(garbage + first + b"\x00\x00" + bytes(corrupt) + rest)
    assert len(out) == 50
    assert out[0].ensemble_number == 14 and out[1].ensemble_number == ens[2].ensemble_number
    assert s.errors >= 2  # the false sync and the corrupted ensemble
    assert "checksum" in s.last_error or "offset" in s.last_error
    assert s.skipped_bytes >= len(garbage) + 2 + len(corrupt) - 1


def test_decode_rejects_bad_checksum_naming_offset_and_values(data_dir):
    data = bytearray((data_dir / "dvl/adcp_auv_51.pd0").read_bytes()[:432])
    data[50] ^= 0x01
    with pytest.raises(DecodeError, match=r"checksum at offset 430: expected 0x[0-9A-F]{4} .* got 0x94A8"):
        decode_pd0(data)


def test_decode_rejects_truncated_and_bad_sync(data_dir):
    data = (data_dir / "dvl/adcp_auv_51.pd0").read_bytes()[:432]
    with pytest.raises(DecodeError, match="truncated: header says 432 bytes, have 200"):
        decode_pd0(data[:200])
    with pytest.raises(DecodeError, match="expected 7F 7F, got 7F 00"):
        decode_pd0(b"\x7f\x00" + data[2:])


def test_offset_past_end_is_rejected():
    body = bytearray(struct.pack("<2BHBB2H", 0x7F, 0x7F, 12, 0, 2, 10, 40)) + b"\x00\x00"
    body += struct.pack("<H", checksum(body))
    with pytest.raises(DecodeError, match="entry 1 at offset 8: data type offset 40 outside 10..10"):
        decode_pd0(body)


def test_encoder_round_trips_real_ensembles(data_dir):
    for name in ("adcp_auv_51.pd0", "NE051400.PD0", "vmdas02_os.ENR"):
        src = iter_pd0((data_dir / "dvl" / name).read_bytes()[:60000])
        for e in src[:20]:
            back = decode_pd0(encode_pd0(e))
            assert back.bottom.range_cm == e.bottom.range_cm
            assert back.bottom.velocity_mm_s == e.bottom.velocity_mm_s
            assert back.variable.ensemble_number == e.variable.ensemble_number
            assert (back.variable.heading_cdeg, back.variable.pitch_cdeg, back.variable.roll_cdeg) == \
                (e.variable.heading_cdeg, e.variable.pitch_cdeg, e.variable.roll_cdeg)
            assert back.fixed.ex == e.fixed.ex and back.fixed.system_config == e.fixed.system_config
            np.testing.assert_array_equal(back.velocity, e.velocity)
            np.testing.assert_array_equal(back.echo, e.echo)


def test_build_ensemble_round_trips_body_velocity_and_high_range_bytes():
    t = datetime(2026, 12, 14, 2, 40, 1, 250000)
    ens = build_ensemble(ensemble_number=70_001, time=t, u=0.31, v=-0.12, w=0.05,
                         ranges_m=(700.0, 2.5, float("nan"), 3.0), heading=math.radians(123.45),
                         pitch=math.radians(-2.0), roll=math.radians(1.5), temperature=11.25,
                         depth=4.2, mounting_deg=45.0)
    wire = encode_pd0(ens)
    assert wire[:2] == b"\x7f\x7f" and struct.unpack_from("<H", wire, len(wire) - 2)[0] == checksum(wire[:-2])
    back = decode_pd0(wire)
    assert back.variable.ensemble_number == 70_001
    assert back.variable.time == t
    assert back.bottom.range_cm == (70000, 250, 0, 300)  # 70000 cm needs the high byte at 77
    assert math.degrees(back.variable.heading) == pytest.approx(123.45)
    assert back.variable.depth == pytest.approx(4.2) and back.variable.temperature == pytest.approx(11.25)
    s = to_dvl_sample(back, 3.0, mounting_deg=45.0)
    assert s.valid and (s.u, s.v, s.w) == pytest.approx((0.31, -0.12, 0.05), abs=1.5e-3)
    lost = decode_pd0(encode_pd0(build_ensemble(ensemble_number=1, time=t, u=0, v=0, w=0, ranges_m=2.0,
                                                valid=False)))
    assert lost.bottom.velocity_mm_s == (BAD_VELOCITY,) * 4 and not to_dvl_sample(lost, 0.0).valid


def test_false_sync_with_plausible_length_does_not_hold_back_real_ensembles(data_dir):
    data = (data_dir / "dvl/adcp_auv_51.pd0").read_bytes()
    n = 432
    # garbage shaped like a PD0 header claiming 60000 bytes, then two real ensembles
    fake = struct.pack("<2BHBB2H", 0x7F, 0x7F, 60000, 0, 2, 10, 500)
    s = Pd0Stream()
    out = []
    for i in range(0, 2 * n + len(fake), 7):
        out += s.feed((fake + data[:2 * n])[i:i + 7])
    # the first real ensemble is released as soon as it is complete, not after 60 kB
    assert [e.ensemble_number for e in out] == [14, iter_pd0(data[n:2 * n])[0].ensemble_number]
    assert s.errors == 1 and "false sync" in s.last_error and s.skipped_bytes == len(fake)


def test_three_beam_solution_is_valid_with_altitude_from_three_ranges(data_dir):
    ens = iter_pd0((data_dir / "dvl/NE051400.PD0").read_bytes())
    e = next(x for x in ens if x.variable.ensemble_number == 31)
    assert e.bottom.range_cm == (7088, 7135, 6403, 0) and e.bottom.velocity_mm_s[3] == BAD_VELOCITY
    s = to_dvl_sample(e, 0.0)
    assert s.valid and s.altitude == pytest.approx((70.88 + 71.35 + 64.03) / 3)
    assert math.hypot(s.u, s.v, s.w) == pytest.approx(math.hypot(0.018, 0.304, 0.419))


# ------------------------------------------------------------------ what dolfyn reads
#: the side venv ``./dev setup`` makes for dolfyn (numpy<2, scipy<1.14, dolfyn 1.0.2): dolfyn (1.0.2
#: as 1.3.0) does not import with this venv's numpy 2 / scipy >= 1.14 (np.RankWarning, np.NaN,
#: scipy.integrate.cumtrapz), so it is no test extra; tests/dolfyn_reference.py reads the files
#: there and hands the values over as JSON
_DOLFYN_PY = Path(__file__).resolve().parents[1] / ".venv-dolfyn" / "bin" / "python"
#: the files dolfyn 1.0.2 reads. It reads 0 ensembles from adcp_auv_51.pd0 and raises "End of
#: file" on the one-ensemble ND072022.PD0; 1.3.0, the newest, reads none of the PD0 files here
#: (a day out of range in adcp_auv_51's clock, an IndexError on NE051400 and ND161646, "No header"
#: on ND072022), so it is not the one installed.
_DOLFYN_FILES = ("NE051400.PD0", "ND161646.PD0", "vmdas02_os.ENR")


@pytest.fixture(scope="module")
def dolfyn_read(data_dir):
    """What dolfyn reads from each of ``_DOLFYN_FILES`` (tests/dolfyn_reference.py's JSON)."""
    if not _DOLFYN_PY.exists():
        pytest.skip(f"no .venv-dolfyn (./dev setup makes it): dolfyn does not import with numpy "
                    f"{np.__version__} (np.RankWarning) nor scipy >= 1.14 (scipy.integrate.cumtrapz)")
    script = Path(__file__).resolve().parent / "dolfyn_reference.py"
    out = subprocess.run([str(_DOLFYN_PY), str(script), *(str(data_dir / "dvl" / f) for f in _DOLFYN_FILES)],
                         capture_output=True, text=True, timeout=180, check=True)
    ref = json.loads(out.stdout)
    assert ref["dolfyn"] == "1.0.2"
    return ref["files"]


@pytest.mark.parametrize("name", _DOLFYN_FILES)
def test_every_ensemble_dolfyn_reads_matches_ours_field_for_field(data_dir, dolfyn_read, name):
    d = {k: (np.array(v, dtype=float) if isinstance(v, list) else v) for k, v in dolfyn_read[name].items()}
    assert "error" not in d
    ours = [e for e in Pd0Stream().feed((data_dir / "dvl" / name).read_bytes()) if e.variable is not None]
    n = d["n_ensembles"]
    # dolfyn 1.0.2 drops a file's last ensemble ("Encountered end of file. Cleaning up data."):
    # every one it keeps is ours, in order
    assert n == len(ours) - 1 and n > 30
    ours = ours[:n]
    v = [e.variable for e in ours]
    np.testing.assert_array_equal([x.ensemble_number for x in v], d["number"])
    np.testing.assert_array_equal([x.heading_std_deg for x in v], d["heading_std"])
    np.testing.assert_allclose([np.degrees(x.pitch_std) for x in v], d["pitch_std"], atol=1e-5)  # dolfyn: float32
    np.testing.assert_allclose([np.degrees(x.roll_std) for x in v], d["roll_std"], atol=1e-5)
    for ours_field, scale, theirs in (("heading_cdeg", 0.01, "heading"), ("pitch_cdeg", 0.01, "pitch"),
                                      ("roll_cdeg", 0.01, "roll"), ("temperature_cdegc", 0.01, "temp"),
                                      ("speed_of_sound_m_s", 1.0, "c_sound"), ("depth_dm", 0.1, "depth"),
                                      ("salinity_ppt", 1.0, "salinity")):
        np.testing.assert_allclose([getattr(x, ours_field) * scale for x in v], d[theirs], atol=2e-5,
                                   err_msg=theirs)
    np.testing.assert_allclose(ours[0].fixed.cell_ranges, d["range"], atol=1e-6)
    assert ours[0].fixed.cell_ranges.shape == (ours[0].fixed.n_cells,)
    # the profile, (beam, cell, ensemble) like dolfyn's; a bad velocity is NaN there
    vel = np.stack([e.velocity for e in ours], axis=-1).transpose(1, 0, 2)
    bad = vel == BAD_VELOCITY
    assert bad.any() and (~bad).any()
    np.testing.assert_array_equal(np.isnan(d["vel"]), bad)
    np.testing.assert_allclose(vel[~bad] / 1000.0, d["vel"][~bad], atol=1e-6)
    for ours_field, theirs in (("echo", "amp"), ("correlation", "corr"), ("percent_good", "prcnt_gd")):
        np.testing.assert_array_equal(np.stack([getattr(e, ours_field) for e in ours], axis=-1).transpose(1, 0, 2),
                                      d[theirs], err_msg=theirs)
    # bottom track, (beam, ensemble); dolfyn 1.0.2 keeps a bad velocity as -32.768 m/s
    bt = [e.bottom for e in ours]
    np.testing.assert_allclose(np.array([b.range_cm for b in bt]).T / 100.0, d["dist_bt"], atol=1e-5)
    np.testing.assert_allclose(np.array([b.velocity_mm_s for b in bt]).T / 1000.0, d["vel_bt"], atol=1e-6)
    for ours_field, theirs in (("correlation", "corr_bt"), ("eval_amplitude", "amp_bt"),
                               ("percent_good", "prcnt_gd_bt")):
        np.testing.assert_array_equal(np.array([getattr(b, ours_field) for b in bt]).T, d[theirs], err_msg=theirs)


def test_std_and_adc_round_trip_through_the_encoder(data_dir):
    from core.protocols.pd0 import ADC_CHANNELS, Pd0Stream, encode_pd0
    e = next(x for x in Pd0Stream().feed((data_dir / "dvl" / "NE051400.PD0").read_bytes()) if x.variable)
    back = decode_pd0(encode_pd0(e))
    v, w = e.variable, back.variable
    assert (w.heading_std_deg, w.pitch_std_ddeg, w.roll_std_ddeg, w.adc, w.pre_ping_wait) == \
        (v.heading_std_deg, v.pitch_std_ddeg, v.roll_std_ddeg, v.adc, v.pre_ping_wait)
    assert len(ADC_CHANNELS) == len(v.adc) == 8


def test_std_adc_and_cell_ranges_read_from_the_bytes_the_offset_table_points_at(data_dir):
    import struct as st
    data = (data_dir / "dvl" / "adcp_auv_51.pd0").read_bytes()
    e = decode_pd0(data)
    n_types = data[5]
    offsets = st.unpack_from(f"<{n_types}H", data, 6)
    vl = next(o for o in offsets if st.unpack_from("<H", data, o)[0] == 0x0080)
    v = e.variable
    assert (v.heading_std_deg, v.pitch_std_ddeg, v.roll_std_ddeg) == tuple(data[vl + 31:vl + 34])
    assert v.adc == tuple(data[vl + 34:vl + 42]) and v.pre_ping_wait == tuple(data[vl + 28:vl + 31])
    assert v.pitch_std == pytest.approx(np.radians(data[vl + 32] / 10.0))
    # OOI's reference: bin 1 at 117 cm, 50 cm cells, 8 cells -> centres 1.17 .. 4.67 m
    np.testing.assert_allclose(e.fixed.cell_ranges, 1.17 + 0.5 * np.arange(8))
