"""``sonarservo run`` refuses bad flags with one line naming the flag, before any simulation."""
from __future__ import annotations

import pytest

from sim.experiments.run import main


@pytest.mark.parametrize("args, message", [
    (["--duration", "1e12"], "--duration: 1e+12 is out of bounds (0, 86400] s"),
    (["--duration", "nan"], "--duration: nan is not a finite number"),
    (["--duration", "0"], "--duration: 0 is out of bounds (0, 86400] s"),
    (["--csv", "/nonexistent-dir/series.csv"], "--csv: cannot write '/nonexistent-dir/series.csv'"),
    (["--json", "/nonexistent-dir/m.json"], "--json: cannot write '/nonexistent-dir/m.json'"),
])
def test_bad_flag_fails_in_one_line_naming_it(args, message, capsys):
    assert main(["paper-calm", *args]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"sonarservo run: {message}" + err.split(message, 1)[1].strip()]
    assert "Traceback" not in err


def test_unwritable_csv_is_refused_before_the_run_starts(tmp_path, capsys):
    rec = tmp_path / "run.jsonl"  # the run would create this at its first tick
    assert main(["paper-calm", "--record", str(rec), "--csv", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"sonarservo run: --csv: {str(tmp_path)!r} is a directory"
    assert not rec.exists()
