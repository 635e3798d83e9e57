"""PD6 ASCII: the Pathfinder example, padding variants, stream, encoder round trip."""
from __future__ import annotations

import math
from datetime import datetime

import numpy as np
import pytest

from core.protocols import DecodeError
from core.protocols.pd0 import BAD_VELOCITY
from core.protocols.pd6 import (
    Pd6Stream, build_ensemble, decode_pd6, decode_pd6_line, encode_pd6, iter_pd6, to_dvl_sample,
)

# docs/PROTOCOLS.md §1.7 (extract of the Pathfinder Guide's PD13 example, p.222)
EXAMPLE = (b":SA, -2.31, +1.92, 75.20\r\n"
           b":TS,04081111563644,35.0,+21.0, 0.0,1524.0, 0\r\n"
           b":BI, +24, -6, -20, -4,A\r\n"
           b":BS, -13, +21, -20,A\r\n"
           b":BD, -0.02, -0.03, +0.02, 7.13, 0.21\r\n")


def test_pathfinder_example_decodes_to_stated_values():
    e = decode_pd6(EXAMPLE)
    assert (e.sa.pitch_deg, e.sa.roll_deg, e.sa.heading_deg) == (-2.31, 1.92, 75.20)
    assert e.ts.time == datetime(2004, 8, 11, 11, 56, 36, 440000)
    assert (e.ts.salinity_ppt, e.ts.temperature, e.ts.depth, e.ts.speed_of_sound, e.ts.bit) == (35.0, 21.0, 0.0, 1524.0, 0)
    assert e.bi.components_mm_s == (24, -6, -20, -4) and e.bi.status == "A"
    assert e.bs.components_mm_s == (-13, 21, -20) and e.bs.valid
    assert (e.bd.east, e.bd.north, e.bd.up, e.bd.range, e.bd.time_since_good) == (-0.02, -0.03, 0.02, 7.13, 0.21)
    assert e.wi is None and e.we is None
    s = to_dvl_sample(e, 5.0)
    # u = L, v = T, w = -N
    assert s.valid and (s.u, s.v, s.w) == pytest.approx((0.021, -0.013, 0.020))
    assert s.altitude == 7.13


def test_zero_padding_and_bad_status():
    tag, rec = decode_pd6_line(":BS,+00021,-00013,-32768,V")
    assert tag == "BS" and rec.components_mm_s == (21, -13, BAD_VELOCITY) and not rec.valid
    assert math.isnan(rec.velocity[2])
    e = decode_pd6(b":BS,+00021,-00013,+00005,V\r\n:BD,0,0,0,0,9.9\r\n")
    assert not to_dvl_sample(e, 0.0).valid


@pytest.mark.parametrize("line, msg", [
    ("BS, -13, +21, -20,A", "expected ':' at offset 0"),
    (":BS, -13, +21,A", "expected 4 fields, got 3"),
    (":BS, -13, x21, -20,A", r":BS field 2: 'x21' is not an integer"),
    (":BS, -13, +21, -20,Q", "status 'Q', expected A or V"),
    (":TS,0408111156,35.0,+21.0, 0.0,1524.0, 0", "is not YYMMDDHHmmsshh"),
])
def test_bad_lines_name_the_field(line, msg):
    with pytest.raises(DecodeError, match=msg):
        decode_pd6_line(line)


def test_stream_byte_at_a_time_with_interleaved_order_garbage_and_bad_line():
    t0 = datetime(2026, 12, 14, 3, 0, 0)
    ens = [build_ensemble(time=t0, u=0.1 * k, v=-0.05, w=0.01, altitude=3.0 + k, heading=math.radians(30))
           for k in range(5)]
    wire = b"".join(encode_pd6(e) for e in ens)
    # garbage before the first line, a corrupted line in ensemble 2
    cut = wire.index(b":BS", wire.index(b":BS") + 10)
    data = b"\x00\xffnoise\r\n" + wire[:cut] + b":BS,zz\r\n" + wire[cut:]
    s = Pd6Stream()
    out = []
    for i in range(len(data)):
        out += s.feed(data[i:i + 1])
    assert len(out) == 5 and s.errors == 1 and "BS" in s.last_error
    assert s.skipped_bytes == len(b"\x00\xffnoise\r\n") + len(b":BS,zz\r\n")
    us = [to_dvl_sample(e, 0.0).u for e in out]
    assert us == pytest.approx([0.1 * k for k in range(5)], abs=1e-3)


def test_ensemble_without_bd_closes_on_repeated_tag():
    data = b":SA,1,2,3\r\n:BS,1,2,3,A\r\n:SA,4,5,6\r\n:BS,4,5,6,A\r\n:HM,x\r\n"
    out = iter_pd6(data)
    assert [e.bs.components_mm_s for e in out] == [(1, 2, 3), (4, 5, 6)]
    assert out[1].extra == (("HM", ("x",)),)


def test_build_encode_decode_round_trip_with_mounting_and_lost_bottom():
    t = datetime(2026, 12, 14, 3, 0, 1, 230000)
    e = build_ensemble(time=t, u=0.42, v=-0.11, w=0.03, altitude=2.5, heading=math.radians(200.0),
                       pitch=math.radians(-3.0), roll=math.radians(2.0), temperature=12.3, depth=4.5,
                       mounting_deg=45.0)
    back = decode_pd6(encode_pd6(e))
    assert back == e
    s = to_dvl_sample(back, 1.0, mounting_deg=45.0)
    assert (s.u, s.v, s.w) == pytest.approx((0.42, -0.11, 0.03), abs=1.5e-3) and s.altitude == 2.5
    # earth frame has the same speed as the body velocity
    assert np.linalg.norm(back.be.velocity) == pytest.approx(math.sqrt(0.42**2 + 0.11**2 + 0.03**2), abs=2e-3)
    assert back.ts.time == t
    lost = decode_pd6(encode_pd6(build_ensemble(time=t, u=0, v=0, w=0, altitude=2.0, valid=False)))
    assert lost.bs.status == "V" and lost.bs.components_mm_s == (BAD_VELOCITY,) * 3
    assert not to_dvl_sample(lost, 0.0).valid
