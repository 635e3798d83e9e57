"""What the lockstep recorder's child costs, alone: the same input fed again and again.

    .venv/bin/python bench/bench_record_child.py [--duration 120] [--repeats 4] [--compare-tree DIR] [--keep CAP]

A recorded paper-calm run (``run_scenario(record=...)``, this tree) whose recorder's child
(``core.recording.process._child``) is started through this script, which keeps what it is
given: every object from its pipe and, at each read of the ring, the ring's bytes that read
covers. That capture is then fed, in fresh processes alternated with ``--compare-tree DIR``'s
(another checkout: its ``core``), to that tree's child recorder as its ``_child`` would
(``_ChildRecorder``, ``_RingReader``: the ring rebuilt in memory of its own, the batches in
their order, ``_after_batch`` after each), to a real file, on the thread's CPU clock; the
child's imports are timed apart, in each process. Reported: the feed's CPU, ms per simulated
second, each run and the medians; then the two trees' files compared message for message with
the ``mcap`` package's reader (topic, schema, log and publish time, data; the file's own name
in its Log messages and the recorder's status rows, which hold the wall clock, left out).
``bench_record_lockstep.py`` gives the child's CPU in a real run (start-up, pipe and the other
core's load included).
"""
from __future__ import annotations

import argparse
import json
import mmap
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])


def _capture_child(out_path: str) -> int:
    """The child's ``_child``, keeping its pipe's objects and the ring's bytes it reads."""
    import core.recording.process as P
    out = open(out_path, "wb")
    recv, read = P._recv, P._RingReader.read

    def kept_recv(fh):
        obj = recv(fh)
        pickle.dump(("msg", obj), out)
        return obj

    def kept_read(self, upto):
        a, parts = self.tail, []
        while a < upto:
            off = a & (self.size - 1)
            n = min(upto - a, self.size - off)
            parts.append((off, bytes(self.mm[P._RING_AT + off:P._RING_AT + off + n])))
            a += n
        pickle.dump(("ring", upto, parts), out)
        return read(self, upto)
    P._recv, P._RingReader.read = kept_recv, kept_read
    try:
        return P._child()
    finally:
        out.close()


def capture(duration: float, path: str) -> None:
    """A ``duration`` s recorded paper-calm seed 3 run, its child's input kept in ``path``."""
    sys.path.insert(0, _ROOT)
    import core.recording.process as P
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    popen = subprocess.Popen

    def child_here(cmd, *a, **kw):
        if list(cmd[-2:]) == ["-m", "core.recording.process"]:
            cmd = [cmd[0], os.path.abspath(__file__), "--capture-child", path]
        return popen(cmd, *a, **kw)
    P.subprocess.Popen = child_here
    try:
        with tempfile.TemporaryDirectory(prefix="bench-child-") as d:
            run_scenario(load_scenario("paper-calm"), 3, duration, keep_series=False,
                         record=os.path.join(d, "run.mcap"))
    finally:
        P.subprocess.Popen = popen


def feed(cap: str, out: str) -> dict:
    """The capture ``cap`` fed to this process's tree's child recorder, written to ``out``."""
    c0 = time.process_time()
    import core.recording.process as P
    imports = time.process_time() - c0
    with_index = "index" in P._PixelsInRing.__slots__   # (a tree before the index was dropped)

    def pixels(at, cls, state, *rest):   # a frame's pixels record, as this tree's class takes it
        return P._PixelsInRing(at, cls, state, *((P._IMAGE_AT,) if with_index else ()), *rest[-2:])

    class Unpickler(pickle.Unpickler):
        def find_class(self, module, name):
            return pixels if name == "_PixelsInRing" else super().find_class(module, name)
    groups: list = []   # (a pipe object, the ring's bytes its reads covered)
    with open(cap, "rb") as f:
        while True:
            try:
                e = Unpickler(f).load()
            except EOFError:
                break
            if e[0] == "ring":
                groups[-1][1].extend(e[2])
            else:
                groups.append((e[1], []))
    cfg = groups.pop(0)[0]
    size = cfg[-1]
    fd = os.memfd_create("bench-child-ring")
    os.ftruncate(fd, P._RING_AT + size)
    mm = mmap.mmap(fd, P._RING_AT + size)
    c0 = time.thread_time()
    rec = P._ChildRecorder(out, frame_every=cfg[1], max_pending_frames=cfg[2], flush_s=cfg[3], lossless=True)
    ring = P._RingReader(rec, os.dup(fd), size)
    for msg, parts in groups:
        for off, data in parts:
            mm[P._RING_AT + off:P._RING_AT + off + len(data)] = data
        if msg is None or msg[0] == "close":
            break
        if msg[0] == "anchor":
            rec._anchor = rec._anchor or msg[1]
            continue
        _, head, batch = msg
        for pos, ns, item in batch:   # as _child does
            ring.read(pos)
            if item[0] == "name":
                ring.names[int(item[1])] = item[2]
            else:
                rec.feed(ns, ring.frames(item) if item[0] == "poll" else item)
        ring.read(head)
        rec._after_batch()
    rec.close()
    return {"cpu": time.thread_time() - c0, "imports": imports}


def compare_files(a: str, b: str) -> str:
    """The two files' messages compared (module docstring)."""
    from mcap.reader import make_reader

    def messages(p: str) -> list:
        with open(p, "rb") as f:
            return [(ch.topic, s.name, m.log_time, m.publish_time, m.data.replace(p.encode(), b"FILE"))
                    for s, ch, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)
                    if ch.topic != "/sonarservo/recorder"]
    ma, mb = messages(a), messages(b)
    differ = sum(x != y for x, y in zip(ma, mb)) + abs(len(ma) - len(mb))
    return f"{len(ma)} and {len(mb)} messages, {differ} differ"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated s of the captured run")
    ap.add_argument("--repeats", type=int, default=4, help="feeds per tree")
    ap.add_argument("--compare-tree", metavar="DIR", help="also DIR's child, feeds alternated")
    ap.add_argument("--keep", metavar="CAP", help="the capture's file: made if missing, else used again")
    ap.add_argument("--capture-child", metavar="CAP", help=argparse.SUPPRESS)
    ap.add_argument("--feed", nargs=2, metavar=("CAP", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.capture_child:
        return _capture_child(args.capture_child)
    if args.feed:
        print(json.dumps(feed(*args.feed)))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-child-") as d:
        cap = args.keep or os.path.join(d, "child.cap")
        if not os.path.exists(cap):
            capture(args.duration, cap)
        trees = [_ROOT] + ([str(Path(args.compare_tree).resolve())] if args.compare_tree else [])
        got: dict = {t: [] for t in trees}
        for r in range(args.repeats):
            for t in (trees if r % 2 == 0 else trees[::-1]):
                env = dict(os.environ, PYTHONPATH=t)
                out = os.path.join(d, f"{len(got[t])}-{trees.index(t)}.mcap")
                res = subprocess.run([sys.executable, os.path.abspath(__file__), "--feed", cap, out],
                                     env=env, cwd=t, capture_output=True, text=True, check=True)
                got[t].append((json.loads(res.stdout.strip().splitlines()[-1]), out))
                print(f"round {r} {t}: feed {got[t][-1][0]['cpu']:.3f} s CPU, imports "
                      f"{got[t][-1][0]['imports']:.3f} s, load {os.getloadavg()[0]:.1f}", flush=True)
        for t in trees:
            cpu = [g[0]["cpu"] / args.duration * 1e3 for g in got[t]]
            print(f"{t}: the child's feed {statistics.median(cpu):.2f} ms CPU per simulated s "
                  f"({' '.join(f'{c:.2f}' for c in cpu)}), imports "
                  f"{statistics.median(g[0]['imports'] for g in got[t]):.3f} s")
        if len(trees) == 2:
            ratios = [a[0]["cpu"] / b[0]["cpu"] for a, b in zip(got[trees[0]], got[trees[1]])]
            print(f"this tree over the other, same round: median {statistics.median(ratios):.3f} "
                  f"({' '.join(f'{x:.3f}' for x in ratios)}); files: "
                  f"{compare_files(got[trees[1]][0][1], got[trees[0]][0][1])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
