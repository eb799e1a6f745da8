"""The launcher, ``ros_ws/run_graph.sh``, never loses a SIGINT (a fresh-clone CI failure, 2026-12-24).

Bash 5.2 runs no trap for a SIGINT that lands while it waits for a command substitution's child to exit (its
``wait_for`` handles the trap only for children in the jobs table). A Ctrl-C 0.22 s after the start fell into one, and
the launcher ran the whole episode (exit 0, ``success: true``) instead of stopping. The launcher therefore runs no
``$(...)`` once its traps are set: the static test holds it to that. ``scripts/stress_launcher_signals.py`` measures
it: SIGINT at random moments of the launcher's start-up over stand-in nodes, four CPU hogs running, missed 3 of 300
trials before the fix and 0 of 300 after (2026-12-24, this machine, side by side); the race is too rare for a short
run to catch, so the suite runs only a few trials, as a check that the launcher stops at all from anywhere in its
start-up.
"""
from __future__ import annotations

import re
from pathlib import Path

from bench_scripts import load_script

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / 'ros_ws' / 'run_graph.sh'
TRAP_LINE = "trap 'on_signal TERM' TERM"


def _code_lines_after_traps(text: str) -> list[tuple[int, str]]:
    """The launcher's lines after its traps are set, without comments and here-document bodies."""
    lines = text.splitlines()
    start = lines.index(TRAP_LINE) + 1
    out, heredoc_end = [], None
    for number, line in enumerate(lines[start:], start + 1):
        if heredoc_end is not None:
            if line.strip() == heredoc_end:
                heredoc_end = None
            continue
        match = re.search(r"<<-?\s*(['\"]?)(\w+)\1", line.replace('<<<', ''))
        if match:
            heredoc_end = match.group(2)
        code = re.sub(r"'[^']*'", "''", line)  # single-quoted text: Python programs and literal strings
        code = re.split(r'(?:^|\s)#', code, maxsplit=1)[0]  # a comment starts a word ($# and ${#a} do not)
        out.append((number, code))
    return out


def test_launcher_runs_no_command_substitution_once_its_traps_are_set():
    text = LAUNCHER.read_text()
    assert TRAP_LINE in text.splitlines()
    offending = [(n, code.strip()) for n, code in _code_lines_after_traps(text)
                 if re.search(r'\$\((?!\()', code) or '`' in code]
    assert not offending, f'command substitutions after the traps (a SIGINT in one is lost): {offending}'


def test_launcher_stops_when_interrupted_anywhere_in_its_start_up():
    run = load_script('stress_launcher_signals').run
    report = run(trials=12, parallel=4, latest_s=0.5, launcher=LAUNCHER, seed='suite')
    assert report['missed'] == 0, report
