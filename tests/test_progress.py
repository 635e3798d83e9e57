"""The long commands' progress (sim/experiments/progress.py): plain lines with the elapsed time,
the time left and the failures so far when the output is a pipe or a file, rich's bar on a
terminal; tune's trial numbers; every built-in scenario in the commands' -h."""
from __future__ import annotations

import csv
import io
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sim.experiments.progress import CommandProgress, clock_text
from sim.scenario import BUILTINS

REPO = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^sonarservo sweep: (\d+)/3 runs, (\d+) failed, elapsed (\d+:\d\d:\d\d), "
                  r"left (--|\d+:\d\d:\d\d)$")


class Clock:
    """A clock the test moves."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_piped_sweep_says_its_progress_in_plain_lines_with_elapsed_left_and_failures():
    """A real sweep, its stderr a pipe: after each run a line with k/N, the failures so far
    (runs out of the paper's bounds, as its own per-run lines say), elapsed and left; no
    terminal escape codes."""
    p = subprocess.run([sys.executable, "-m", "sonarservo", "sweep", "paper-calm", "--factors", "mass",
                        "--duration", "4", "--seeds", "1"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "\x1b[" not in p.stderr
    lines = p.stderr.splitlines()
    progress = [(i, LINE.match(ln)) for i, ln in enumerate(lines) if ln.startswith("sonarservo sweep: ") and "/3 runs" in ln]
    assert [int(m.group(1)) for _, m in progress] == [1, 2, 3], p.stderr
    for i, m in progress:
        failed_so_far = sum("out of bounds" in ln or "diverged" in ln for ln in lines[:i] if ln.startswith("  ["))
        assert int(m.group(2)) == failed_so_far
    assert progress[-1][1].group(4) == "0:00:00"   # done: nothing left


def test_plain_lines_every_5_percent_with_rich_s_estimate_of_the_time_left():
    clock, out = Clock(), io.StringIO()
    with CommandProgress("sonarservo campaign", 100, "runs", stream=out, clock=clock) as bar:
        for k in range(100):
            clock.t += 2.0   # 2 s a run
            bar.advance(failed=int(k in (3, 50)))
            if k == 49:
                assert bar.left_s == pytest.approx(100.0, rel=0.05)
    lines = out.getvalue().splitlines()
    assert len(lines) == 20 and lines[0] == "sonarservo campaign: 5/100 runs, 1 failed, elapsed 0:00:10, left 0:03:10"
    assert lines[9].startswith("sonarservo campaign: 50/100 runs, 1 failed, elapsed 0:01:40, left 0:01:4")
    assert lines[-1] == "sonarservo campaign: 100/100 runs, 2 failed, elapsed 0:03:20, left 0:00:00"


def test_slow_work_says_a_line_at_least_every_30_s_and_a_quick_one_nothing():
    clock, out = Clock(), io.StringIO()
    with CommandProgress("sonarservo tune", 1000, "runs", stream=out, clock=clock) as bar:
        for _ in range(3):
            clock.t += 31.0   # far less than 5 % of the work per line
            bar.advance()
    assert [ln.split(",")[0] for ln in out.getvalue().splitlines()] == [f"sonarservo tune: {k}/1000 runs" for k in (1, 2, 3)]
    clock, out = Clock(), io.StringIO()
    with CommandProgress("sonarservo replay", 600, "ticks", stream=out, clock=clock, quiet_s=2.0) as bar:
        clock.t += 1.0
        bar.advance(600)
    assert out.getvalue() == ""


def test_on_a_terminal_it_is_rich_s_progress_bar_with_the_same_figures():
    clock, out = Clock(), io.StringIO()
    with CommandProgress("sonarservo sweep", 4, "runs", stream=out, terminal=True, clock=clock) as bar:
        for k in range(4):
            clock.t += 5.0
            bar.advance(failed=int(k == 1), note=f"  [{k + 1}/4] case {k}")
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.getvalue())
    assert "\x1b[" in out.getvalue() and "\u2501" in text   # a live bar, drawn with escape codes
    last = text.replace("\r", "\n").strip().splitlines()[-1]
    assert re.search(r"sonarservo sweep .*4/4 runs 1 failed elapsed 0:00:20 left 0:00:00", last), last
    assert "  [3/4] case 2" in text   # the notes above the bar


def test_clock_text_is_h_mm_ss():
    assert (clock_text(None), clock_text(65.4), clock_text(3 * 3600 + 7)) == ("--", "0:01:05", "3:00:07")


def test_tune_names_its_trials_by_their_optuna_number_everywhere(tmp_path, capsys):
    """The progress lines, the best-so-far, the CSV, the final 'best' line: one numbering,
    Optuna's (trial 0: the defaults); was "trial 1/6 ... best (trial 0)". The command's
    ``main`` in the test's process (its output not a terminal: the plain lines a pipe gets;
    the installed command's own process: test_tune, test_hostile_inputs)."""
    from sim.experiments import tune
    code = tune.main(["paper-calm", "--param", "kv=2:40:log", "--seeds", "1", "--duration", "3",
                      "--trials", "3", "--batch", "1", "--dir", str(tmp_path)])
    p = capsys.readouterr()
    assert code == 0, p.err
    trials = [re.match(r"  trial (\d+) \((\d+)/3 complete\): kv ([\d.]+): (.*); (.*)$", ln)
              for ln in p.err.splitlines() if ln.startswith("  trial ")]
    assert [int(m.group(1)) for m in trials] == [0, 1, 2] and [int(m.group(2)) for m in trials] == [1, 2, 3]
    with open(tmp_path / "trials.csv", newline="") as fh:
        rows = {int(r["trial"]): r for r in csv.DictReader(fh)}
    for m in trials:   # each line's gain is the CSV's for that trial number
        assert float(rows[int(m.group(1))]["kv"]) == pytest.approx(float(m.group(3)), rel=1e-3)
    best = re.search(r"best: trial (\d+), cost ([\d.]+)", p.out)
    said = re.search(r"best ([\d.]+) \(trial (\d+)\)", trials[-1].group(5))
    assert best and said and best.group(1) == said.group(2) and best.group(2)[:6] == said.group(1)[:6]
    assert float(rows[0]["kv"]) == 10.0   # trial 0 is the defaults


@pytest.mark.parametrize("module", ["sim.experiments.run", "sim.experiments.sweep", "sim.experiments.campaign",
                                    "sim.experiments.tune"])
def test_help_lists_every_built_in_scenario_of_the_registry(module, capsys):
    import importlib
    assert importlib.import_module(module).main(["-h"]) == 0
    text = capsys.readouterr().out
    missing = [name for name in BUILTINS if not re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text)]
    assert not missing, f"{module} -h does not name {missing}"


def test_work_of_unknown_length_says_what_is_done_by_time_alone():
    """An unfinished recording has no summary: identify reads it without knowing its length."""
    clock, out = Clock(), io.StringIO()
    with CommandProgress("sonarservo identify", None, "messages", stream=out, clock=clock) as bar:
        for _ in range(40):
            clock.t += 1.0
            bar.advance(2000)
    assert out.getvalue().splitlines() == [
        "sonarservo identify: 60000 messages, 0 failed, elapsed 0:00:30, left --",
        "sonarservo identify: 80000 messages, 0 failed, elapsed 0:00:40, left --"]
