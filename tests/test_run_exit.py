"""``sonarservo run`` as the program ends at once after its run (``sonarservo.cli._exit_at_once``:
``os._exit``, not the interpreter's teardown): its outputs whole, its atexit handlers run, its
printed summary all there, its exit status the run's."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path


def test_sonarservo_run_ends_at_once_with_its_outputs_whole_and_its_atexit_handlers_run(tmp_path):
    root = Path(__file__).resolve().parents[1]
    js, table, mark, rec, torn = (tmp_path / n for n in ("m.json", "s.csv", "atexit", "r.mcap", "teardown"))
    code = ("import atexit, sys\n"
            f"atexit.register(lambda: open({str(mark)!r}, 'w').write('ran'))\n"
            "class Torn:\n"   # finalized in the interpreter's teardown only
            f"    def __del__(self, open=open): open({str(torn)!r}, 'w').write('torn down')\n"
            "kept = Torn()\n"
            "from sonarservo.cli import main\n"
            f"sys.argv = ['sonarservo', 'run', 'paper-calm', '--seed', '1', '--duration', '2', '--no-defaults',"
            f" '--json', {str(js)!r}, '--csv', {str(table)!r}, '--record', {str(rec)!r}]\n"
            "raise SystemExit(main())\n"
            "print('never here: main ended the process')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, PYTHONPATH=str(root)))
    assert out.returncode == 0, out.stderr
    assert "never here" not in out.stdout
    assert out.stdout.rstrip().splitlines()[-1].lstrip().startswith("wall time"), out.stdout[-400:]
    assert mark.read_text() == "ran" and not torn.exists()   # atexit run, no teardown
    summary = json.loads(js.read_text())
    assert summary["scenario"] == "paper-calm" and summary["ticks"] == 100
    with open(table, newline="") as fh:
        assert len(list(csv.reader(fh))) == 101   # the header and every tick
    from core.recording.reader import read_recording
    r = read_recording(rec)
    assert r.finished and not r.damage and len(r.topic("/sonarservo/tick")) == 100
