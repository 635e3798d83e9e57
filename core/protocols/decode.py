"""``sonarservo decode FORMAT FILE``: print a device recording as JSON lines.

One JSON object per record on stdout: ``{"record": <type>, "offset": <byte offset>, ...}``
with the raw fields and the SI properties of the record (nested records likewise). Arrays
longer than :data:`INLINE_MAX` elements are summarised as ``{"shape", "dtype", "min", "max",
"mean"}`` unless ``--full`` is given; NaN becomes ``null``.

Bytes that do not decode are reported on stderr as ``FILE: offset N: problem`` (the scan
then resynchronises on the format's sync pattern and goes on); bytes between records that
hold no sync pattern at all are reported as warnings. The exit status is 1 if any decode
error occurred (or no record was found), 2 for a usage error or a file that cannot be read,
0 otherwise. Never a traceback for bad input.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import struct
import sys
import zipfile
from datetime import datetime
from pathlib import Path
from typing import Iterator

import numpy as np

from core.protocols import FORMATS, DecodeError

INLINE_MAX = 16
MAX_ERRORS_SHOWN = 20


# --------------------------------------------------------------------------- JSON
def to_jsonable(obj, full: bool = False):
    """A JSON-serialisable view of a record: dataclass fields plus its properties."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            out[f.name] = to_jsonable(getattr(obj, f.name), full)
        for name in dir(type(obj)):
            if name.startswith("_") or name in out:
                continue
            if isinstance(getattr(type(obj), name, None), property):
                try:
                    out[name] = to_jsonable(getattr(obj, name), full)
                except Exception:  # a property that does not apply to this record
                    continue
        return out
    if isinstance(obj, np.ndarray):
        if full or obj.size <= INLINE_MAX:
            return to_jsonable(obj.tolist(), full)
        a = obj.astype(np.float64)
        finite = a[np.isfinite(a)]
        stats = (float(finite.min()), float(finite.max()), float(finite.mean())) if finite.size else (None,) * 3
        return {"shape": list(obj.shape), "dtype": str(obj.dtype),
                "min": stats[0], "max": stats[1], "mean": stats[2]}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(x, full) for x in obj]
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, full) for k, v in obj.items()}
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return None if not math.isfinite(x) else x
    if isinstance(obj, datetime):
        return obj.isoformat()
    if isinstance(obj, bytes):
        return obj.hex(" ")
    return obj


# --------------------------------------------------------------------------- scanners
class Gap(DecodeError):
    """Bytes between records that hold no sync pattern at all: reported as a warning, not an
    error (PD0 files from some loggers have two 0x00 after each checksum)."""


# Each yields (offset, record) or (offset, DecodeError); the caller prints.
def _scan_sync(data: bytes, sync: bytes, decode) -> Iterator[tuple[int, object]]:
    """Generic length-delimited scan: ``decode(data, o) -> (record, n_bytes)``."""
    o = data.find(sync)
    if o < 0 and data:
        yield 0, DecodeError(f"no {sync.hex(' ').upper()} sync in {len(data)} bytes: not this format")
    if o > 0:
        yield 0, Gap(f"{o} bytes before the first {sync.hex(' ').upper()} skipped")
    while 0 <= o < len(data):
        try:
            rec, n = decode(data, o)
        except DecodeError as e:
            yield o, e
            o = data.find(sync, o + 1)
            continue
        if rec is not None:
            yield o, rec
        o += n
        nxt = data.find(sync, o)
        if nxt > o:
            yield o, Gap(f"{nxt - o} bytes between records skipped")
        elif nxt < 0 and o < len(data):
            yield o, Gap(f"{len(data) - o} trailing bytes hold no record")
        o = nxt


def scan_pd0(data: bytes):
    from core.protocols.pd0 import SYNC, decode_pd0

    def dec(d, o):
        e = decode_pd0(memoryview(d)[o:])
        return e, e.n_bytes
    yield from _scan_sync(data, SYNC, dec)


def scan_oculus(data: bytes):
    from core.protocols.oculus import (
        HEADER_BYTES, MSG_SIMPLE_FIRE, MSG_SIMPLE_PING_RESULT, SYNC, decode_header, decode_simple_fire,
        decode_simple_ping,
    )

    def dec(d, o):
        mv = memoryview(d)[o:]
        h = decode_header(mv)
        total = HEADER_BYTES + h.payload_size
        if len(mv) < total:
            raise DecodeError(f"Oculus message truncated: header says {total} bytes, have {len(mv)}")
        if h.msg_id == MSG_SIMPLE_PING_RESULT:
            return decode_simple_ping(mv[:total]), total
        if h.msg_id == MSG_SIMPLE_FIRE:
            return decode_simple_fire(mv[:total]), total
        return h, total  # other messages: the header only
    yield from _scan_sync(data, SYNC, dec)


def scan_glf(path: Path):
    from core.protocols.glf import decode_glf_record
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        yield 0, DecodeError("not a GLF file (not a ZIP archive)")
        return
    with zf:
        dats = [n for n in zf.namelist() if n.lower().endswith(".dat")]
        if not dats:
            yield 0, DecodeError(f"GLF archive has no .dat member (members: {zf.namelist()})")
            return
        data = zf.read(dats[0])
    yield from _scan_sync(data, b"*", lambda d, o: decode_glf_record(d, o))


def _lines(data: bytes) -> Iterator[tuple[int, bytes]]:
    o = 0
    while o < len(data):
        j = data.find(b"\n", o)
        end = len(data) if j < 0 else j + 1
        yield o, data[o:end]
        o = end


def scan_dsp3000(data: bytes):
    from core.protocols.dsp3000 import RECORD_BYTES, decode_dsp3000
    for k, (o, line) in enumerate(_lines(data)):
        if k == 0 and len(line) != RECORD_BYTES and line.endswith(b"\r\n"):
            continue  # a capture usually starts mid-record
        try:
            yield o, decode_dsp3000(line)
        except DecodeError as e:
            yield o, e


def scan_pd6(data: bytes):
    from core.protocols.pd6 import END_TAGS, _Accumulator, decode_pd6_line
    acc, start = _Accumulator(), None
    for o, line in _lines(data):
        if not line.strip():
            continue
        try:
            tag, rec = decode_pd6_line(line)
        except DecodeError as e:
            yield o, e
            continue
        if acc.has(tag):
            yield start, acc.build()
            acc, start = _Accumulator(), None
        if start is None:
            start = o
        acc.add(tag, rec)
        if tag in END_TAGS:
            yield start, acc.build()
            acc, start = _Accumulator(), None
    if start is not None and not acc.empty():
        yield start, DecodeError("incomplete PD6 ensemble at the end (no :BD)")


def scan_keller(data: bytes):
    """A bus capture: requests and replies in any order, told apart by their CRC."""
    from core.protocols.keller import (
        _REQUEST_LEN, crc16_modbus, decode_request, decode_response, response_length,
    )

    def crc_ok(frame: bytes) -> bool:
        return len(frame) >= 4 and crc16_modbus(frame[:-2]) == (frame[-2] << 8 | frame[-1])

    o, bad_from = 0, None
    while o < len(data):
        rec, n = None, 0
        if o + 2 <= len(data):
            func = data[o + 1]
            nq, nr = _REQUEST_LEN.get(func), response_length(func)
            if nq and crc_ok(data[o:o + nq]):
                rec, n = decode_request(data[o:o + nq]), nq
            elif nr and crc_ok(data[o:o + nr]):
                rec, n = decode_response(data[o:o + nr]), nr
        if rec is None:
            if bad_from is None:
                bad_from = o
            o += 1
            continue
        if bad_from is not None:
            yield bad_from, DecodeError(f"{o - bad_from} bytes form no Keller frame (no request or reply "
                                        f"with a valid CRC starts there)")
            bad_from = None
        yield o, rec
        o += n
    if bad_from is not None:
        yield bad_from, DecodeError(f"{len(data) - bad_from} bytes form no Keller frame")


# --------------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sonarservo decode",
                                description="Decode a device recording to one JSON object per record.")
    p.add_argument("format", choices=FORMATS, help="wire format of the file")
    p.add_argument("file", help="recording (raw bytes as captured; GLF: the .glf ZIP)")
    p.add_argument("--full", action="store_true", help="print whole arrays (images) instead of summaries")
    p.add_argument("--limit", type=int, default=0, help="stop after N records (0 = all)")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:  # argparse already printed the usage error
        return int(e.code or 0)
    path = Path(args.file)
    name = str(path)
    try:
        if args.format == "glf":
            if not path.is_file():
                raise FileNotFoundError(name)
            records = scan_glf(path)
        else:
            data = path.read_bytes()
            records = {"pd0": scan_pd0, "pd6": scan_pd6, "dsp3000": scan_dsp3000, "keller": scan_keller,
                       "oculus": scan_oculus}[args.format](data)
    except FileNotFoundError:
        print(f"sonarservo decode: {name}: no such file", file=sys.stderr)
        return 2
    except IsADirectoryError:
        print(f"sonarservo decode: {name}: is a directory", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"sonarservo decode: {name}: cannot read: {e.strerror or e}", file=sys.stderr)
        return 2
    n_rec = n_err = n_warn = 0
    out = sys.stdout
    try:
        for offset, rec in records:
            if isinstance(rec, Gap):
                n_warn += 1
                if n_warn <= MAX_ERRORS_SHOWN:
                    print(f"sonarservo decode: {name}: offset {offset}: warning: {rec}", file=sys.stderr)
                continue
            if isinstance(rec, DecodeError):
                n_err += 1
                if n_err <= MAX_ERRORS_SHOWN:
                    print(f"sonarservo decode: {name}: offset {offset}: {rec}", file=sys.stderr)
                continue
            obj = {"record": type(rec).__name__, "offset": offset}
            obj.update(to_jsonable(rec, args.full))
            out.write(json.dumps(obj, allow_nan=False) + "\n")
            n_rec += 1
            if args.limit and n_rec >= args.limit:
                break
    except BrokenPipeError:  # `| head`
        return 0
    if n_err > MAX_ERRORS_SHOWN:
        print(f"sonarservo decode: {name}: {n_err - MAX_ERRORS_SHOWN} more errors not shown", file=sys.stderr)
    if n_rec == 0 and n_err == 0:
        print(f"sonarservo decode: {name}: no {args.format} records found", file=sys.stderr)
        return 1
    print(f"sonarservo decode: {name}: {n_rec} records, {n_err} errors, {n_warn} gaps", file=sys.stderr)
    return 1 if n_err else 0


if __name__ == "__main__":
    raise SystemExit(main())
