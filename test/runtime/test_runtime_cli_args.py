"""`avplug_nodes/tools/cli.py`: the argparse types every command line shares (`avplug-bag`, the cloud probes,
`avplug-bench`): a bad value is one line naming the option, exit 2."""
from __future__ import annotations

import pytest

from avplug_nodes.tools.cli import OneLineArgumentParser, int_at_least, positive_float


def _parser() -> OneLineArgumentParser:
    parser = OneLineArgumentParser(prog='tool')
    parser.add_argument('--count', type=int_at_least(1))
    parser.add_argument('--jobs', type=int_at_least(0))
    parser.add_argument('--period-s', type=positive_float)
    return parser


def test_cli_types_accept_the_bounds():
    args = _parser().parse_args(['--count', '1', '--jobs', '0', '--period-s', '1e-3'])
    assert (args.count, args.jobs, args.period_s) == (1, 0, 1e-3)


@pytest.mark.parametrize('argv, line', [
    (['--count', '0'], 'tool: argument --count: must be >= 1, got 0'),
    (['--jobs', '-1'], 'tool: argument --jobs: must be >= 0, got -1'),
    (['--count', 'many'], "tool: argument --count: invalid int value: 'many'"),
    (['--period-s', '0'], 'tool: argument --period-s: must be > 0, got 0'),
    (['--period-s', 'nan'], 'tool: argument --period-s: must be a finite number, got nan'),
    (['--period-s', 'inf'], 'tool: argument --period-s: must be a finite number, got inf'),
    (['--period-s', 'soon'], "tool: argument --period-s: expected a number, got 'soon'"),
])
def test_cli_types_refuse_with_one_line_naming_the_option(argv, line, capsys):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(argv)
    assert exc.value.code == 2
    assert capsys.readouterr().err.splitlines() == [line]
