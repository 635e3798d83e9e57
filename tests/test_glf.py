"""GLF reader checked against our own writer (no public GLF sample exists) and the spec."""
from __future__ import annotations

import struct
import zipfile

import numpy as np
import pytest

from core.protocols import DecodeError
from core.protocols.glf import (
    COMPRESSION_NONE, GlfStream, decode_glf_record, encode_glf_record, encode_status_record,
    make_glf_image, read_glf, to_sonar_frame, write_glf,
)


def _images(n=3, n_r=120, n_b=256):
    rng = np.random.default_rng(5)
    bearings = np.radians(np.linspace(-60, 60, n_b))
    return [make_glf_image(rng.integers(0, 256, (n_r, n_b), dtype=np.uint8), bearings, 0.02,
                           time=1.3e9 + 0.1 * k, sound_speed=1480.0) for k in range(n)]


def test_written_file_reads_back_images_bearings_and_range(tmp_path):
    imgs = _images()
    p = write_glf(tmp_path / "log.glf", imgs, config={"sonar": "Gemini 720i"}, status_every=1)
    with zipfile.ZipFile(p) as zf:
        assert sorted(zf.namelist()) == ["log.cfg", "log.dat"]
    cfg, back = read_glf(p)
    assert cfg.root == "GLF" and ("sonar", "Gemini 720i") in cfg.values
    assert len(back) == 3
    for a, b in zip(imgs, back):
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.bearings, b.bearings)
        assert b.time == a.time and b.sound_speed == pytest.approx(1480.0)
    b = back[0]
    assert b.modulation_frequency == 37000  # 1480 / (2 * 0.02)
    assert b.range_m == pytest.approx(120 * 0.02) and b.bin_m == pytest.approx(0.02)
    f = to_sonar_frame(b, t=7.0)
    assert f.source == "glf" and f.image.shape == (120, 256) and f.bin_m == pytest.approx(0.02)
    assert f.range_max == pytest.approx(2.4)
    assert b.datetime.year == 2021


def test_range_formula_with_compression_code():
    img = make_glf_image(np.zeros((100, 4), np.uint8), np.radians([-3, -1, 1, 3]), 0.05)
    rec = encode_glf_record(img)
    # set range_compression = 0x22 (explicit factor 2): comp cancels in the spec formula
    body_rc = 21 + 6 + 8
    rec2 = rec[:body_rc] + struct.pack("<H", 0x22) + rec[body_rc + 2:]
    b, _ = decode_glf_record(rec2)
    assert b.range_compression == 0x22 and b.compression_factor == 2
    assert b.range_m == pytest.approx((100 / 2) * (1500 / 2) / (15000 / 2))


def test_descending_bearing_table_is_flipped_into_increasing_columns():
    im = np.arange(12, dtype=np.uint8).reshape(3, 4)
    b, _ = decode_glf_record(encode_glf_record(make_glf_image(im, np.radians([3, 1, -1, -3]), 0.1)))
    f = to_sonar_frame(b, 0.0)
    assert np.all(np.diff(f.bearings) > 0)
    np.testing.assert_array_equal(f.image, im[:, ::-1])


def test_uncompressed_image_and_status_records_are_skipped():
    img = make_glf_image(np.full((10, 8), 7, np.uint8), np.linspace(-1, 1, 8), 0.1, compression=COMPRESSION_NONE)
    data = encode_status_record(0.0, payload=b"\x01" * 30) + encode_glf_record(img)
    s = GlfStream()
    out = []
    for i in range(len(data)):
        out += s.feed(data[i:i + 1])
    assert len(out) == 1 and out[0].image[0, 0] == 7 and s.ignored == 1 and s.errors == 0


def test_stream_resyncs_after_garbage_and_a_corrupted_record():
    a, b, c = (encode_glf_record(x) for x in _images(3, n_r=20, n_b=16))
    bad = bytearray(b)
    bad[-1] ^= 0xFF  # end tag broken
    s = GlfStream()
    out = s.feed(b"xx*\x00" + a + bytes(bad) + c)
    assert len(out) == 2 and s.errors >= 2
    assert s.skipped_bytes >= 4 + len(bad)


def test_bad_records_name_offset_and_problem(tmp_path):
    rec = bytearray(encode_glf_record(_images(1, 10, 8)[0]))
    with pytest.raises(DecodeError, match="expected '\\*' \\(2A\\), got 2B"):
        decode_glf_record(b"+" + bytes(rec[1:]))
    bad = bytearray(rec)
    bad[23:25] = b"\x00\x00"
    with pytest.raises(DecodeError, match="magic at offset 23: expected EFEF, got 0000"):
        decode_glf_record(bytes(bad))
    with pytest.raises(DecodeError, match="runs past the data end"):
        decode_glf_record(bytes(rec[:-5]))
    p = tmp_path / "x.glf"
    p.write_bytes(b"not a zip")
    with pytest.raises(DecodeError, match="x.glf: not a GLF file"):
        read_glf(p)
    with zipfile.ZipFile(tmp_path / "y.glf", "w") as zf:
        zf.writestr("y.dat", bytes(rec) + b"junk")
    with pytest.raises(DecodeError, match=rf"y.glf:y.dat: GLF record at offset {len(rec)}: .*need the 21-byte header"):
        read_glf(tmp_path / "y.glf")


def test_decode_glf_refuses_status_record_and_decodes_image():
    from core.protocols.glf import decode_glf, encode_glf
    with pytest.raises(DecodeError, match="type 3 is not an image record"):
        decode_glf(encode_status_record(0.0))
    img = make_glf_image(np.arange(6, dtype=np.uint8).reshape(2, 3), np.array([-0.1, 0.0, 0.1]), 0.1)
    np.testing.assert_array_equal(decode_glf(encode_glf(img)).image, img.image)


def _archive(tmp_path):
    img = make_glf_image(np.full((30, 8), 9, np.uint8), np.linspace(-1, 1, 8), 0.05)
    p = write_glf(tmp_path / "s.glf", [img, img])
    data = p.read_bytes()
    return p, bytearray(data), data.rfind(b"PK\x05\x06"), data.rfind(b"PK\x01\x02")


@pytest.mark.parametrize("damage, problem", [
    (lambda b, eocd, cd: struct.pack_into("<I", b, eocd + 16, 600), "a member offset points outside the file"),
    (lambda b, eocd, cd: b.__setitem__(136, b[136] ^ 1), "Bad magic number for file header"),
    (lambda b, eocd, cd: b.__setitem__(136 + 30 + 5 + 40, b[136 + 30 + 5 + 40] ^ 1), "Bad CRC-32 for file 's.dat'"),
    (lambda b, eocd, cd: struct.pack_into("<I", b, cd + 42, 0xFFFFFFF0), "Truncated file header"),
    (lambda b, eocd, cd: struct.pack_into("<I", b, eocd + 12, 600), "Bad offset for central directory"),
])
def test_bit_flipped_archive_is_a_decode_error_naming_the_damage(tmp_path, damage, problem):
    """Each of these ended in a zipfile traceback (BadZipFile, 'negative seek value')."""
    p, b, eocd, cd = _archive(tmp_path)
    damage(b, eocd, cd)
    p.write_bytes(bytes(b))
    with pytest.raises(DecodeError, match=f"s.glf: .*{problem}"):
        read_glf(p)


def test_member_over_the_read_limit_is_refused_before_inflating(tmp_path):
    from core.protocols.glf import read_glf_members
    p, *_ = _archive(tmp_path)
    with pytest.raises(DecodeError, match=r"s.glf: member 's.dat' is 324 bytes, over the read limit of 200"):
        read_glf_members(p, limit=200)
    assert len(read_glf_members(p, limit=400)[2]) == 324  # two records and the DE DE trailer


def test_image_over_16_mib_is_refused_before_decompressing():
    """A header claiming 70000 ranges x 70000 beams (4.9 GB) is refused, not allocated."""
    rec = bytearray(encode_glf_record(_images(1, 10, 8)[0]))
    struct.pack_into("<II", rec, 27, 0, 70000)      # range_start, range_end
    struct.pack_into("<II", rec, 37, 0, 70000)      # bearing_start, bearing_end
    with pytest.raises(DecodeError, match="image of 70000 ranges x 70000 beams exceeds 16777216 bytes"):
        decode_glf_record(bytes(rec))


# ------------------------------------------------------------------ against pytritech, an independent reader
def _pytritech():
    return pytest.importorskip("pytritech.glf", reason="pytritech (test extra) is not installed")


def test_written_dat_ends_with_the_de_de_trailer_and_tx_time_is_the_ping_time(tmp_path):
    from core.protocols.glf import DAT_TRAILER, read_glf_members
    imgs = _images(2)
    p = write_glf(tmp_path / "t.glf", imgs)
    dat = read_glf_members(p)[2]
    assert dat.endswith(DAT_TRAILER) and DAT_TRAILER == b"\xde\xde"
    _, back = read_glf(p)
    assert [b.tx_time for b in back] == [a.time for a in imgs] and back[1].tx_time == 1.3e9 + 0.1
    assert make_glf_image(imgs[0].image, imgs[0].bearings, 0.02, time=5.0, tx_time=4.9).tx_time == 4.9


def test_pytritech_reads_every_image_status_and_tx_time_we_write(tmp_path):
    ptglf = _pytritech()
    from core.protocols.glf import GlfStatus, read_glf_status
    imgs = _images(4, n_r=90, n_b=64)
    p = write_glf(tmp_path / "log.glf", imgs, status_every=2)
    with ptglf.GLF(str(p)) as g:
        assert len(g.images) == 4 and len(g.statuses) == 2
        for ours, rec in zip(imgs, g.images):
            pix, (n_b, n_r) = g.extract_image(rec)
            assert (n_b, n_r) == (64, 90)
            np.testing.assert_array_equal(np.frombuffer(pix, np.uint8).reshape(n_r, n_b), ours.image)
            np.testing.assert_array_equal(np.asarray(rec.bearing_table), ours.bearings)
            assert rec.modulation_freq == ours.modulation_frequency == 37000
            assert rec.sos_at_xd == pytest.approx(1480.0) and rec.percent_gain == 50
            # pytritech reads both times the same way (1980 epoch, ms): equal, and 0.1 s apart
            assert rec.db_tx_time == rec.header.time
        assert (g.images[1].db_tx_time - g.images[0].db_tx_time).total_seconds() == pytest.approx(0.1, abs=2e-3)  # it truncates to ms
        assert all(s.record_size == 218 and s.device_id == 0 for s in g.statuses)
    st = read_glf_status(p)
    assert [t for t, _, _ in st] == [imgs[1].time, imgs[3].time] and st[0][2] == GlfStatus()


def test_a_status_record_with_temperatures_reads_the_same_in_pytritech_and_ours(tmp_path):
    ptglf = _pytritech()
    from core.protocols.glf import DAT_TRAILER, GlfStatus, encode_glf_record, read_glf_status
    st = GlfStatus(bf_version=3, device_id=7, die_t=41.25, tx_t=30.5, psu_t=35.0, afe_t=tuple(20.0 + k for k in range(8)),
                   packet_count=1234, mac=bytes.fromhex("0050c2123456"), fpga_time=987654321, net_adapter_found=1)
    img = _images(1, n_r=20, n_b=16)[0]
    dat = encode_status_record(img.time, 7, st) + encode_glf_record(img) + DAT_TRAILER
    with zipfile.ZipFile(tmp_path / "s.glf", "w") as zf:  # a file as the Gemini software leaves it
        zf.writestr("s.cfg", "<GLF/>")
        zf.writestr("s.dat", dat)
    with ptglf.GLF(str(tmp_path / "s.glf")) as g:
        s = g.statuses[0]
        assert (s.bf_version, s.device_id, s.die_T, s.tx_T, s.psu_T, s.afe3_bot_temp) == (3, 7, 41.25, 30.5, 35.0, 27.0)
        assert (s.packet_count, s.mac_addr, s.fpga_time, s.net_adap_found) == (1234, st.mac, 987654321, True)
        assert len(g.images) == 1
    assert read_glf_status(tmp_path / "s.glf") == [(img.time, 7, st)]
    _, back = read_glf(tmp_path / "s.glf")  # our reader: the status skipped, the trailer accepted
    assert len(back) == 1 and np.array_equal(back[0].image, img.image)


def test_trailer_anywhere_but_the_end_is_still_an_error(tmp_path):
    from core.protocols.glf import DAT_TRAILER
    rec = encode_glf_record(_images(1, 10, 8)[0])
    with zipfile.ZipFile(tmp_path / "m.glf", "w") as zf:
        zf.writestr("m.dat", rec + DAT_TRAILER + rec)
    with pytest.raises(DecodeError, match=rf"m.glf:m.dat: GLF record at offset {len(rec)}: expected '\*' \(2A\), got DE"):
        read_glf(tmp_path / "m.glf")
