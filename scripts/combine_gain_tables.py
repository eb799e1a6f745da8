#!/usr/bin/env python3
"""One table per target from two ``avplug-bench rollouts`` runs on the same scenes and seeds (issue 14): one with
``--planner-param graspability_gain=true`` (every policy), one of AVPLUG with the gain off. The gain-off AVPLUG
records are relabelled ``avplug_no_gain`` ("AVPLUG, gain off"), so the p column of every other row is the paired
one-sided Wilcoxon p-value that AVPLUG *with* the gain needs fewer steps (report_table.summarize).

    .venv/bin/python scripts/combine_gain_tables.py --gain-on DIR --gain-off DIR [--out table.md]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_bridge.bench.report_table import format_table, summarize


def load(path: Path) -> list[dict]:
    data = json.loads((path / 'results.json').read_text())
    return list(data['rollouts'])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--gain-on', required=True, type=Path)
    ap.add_argument('--gain-off', required=True, type=Path)
    ap.add_argument('--out', type=Path, default=None)
    args = ap.parse_args(argv)
    for d in (args.gain_on, args.gain_off):
        if not (d / 'results.json').is_file():
            print(f'combine_gain_tables: no results.json in {d}', file=sys.stderr)
            return 2
    on = load(args.gain_on)
    off = [{**r, 'policy': 'avplug_no_gain'} for r in load(args.gain_off) if r['policy'] == 'avplug']
    text = format_table(summarize(on + off))
    if args.out:
        args.out.write_text(text + '\n')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
