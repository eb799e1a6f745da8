"""`avplug_nodes/tools/cli.py`: the argparse types every command line shares (`avplug-bag`, the cloud probes,
`avplug-bench`, the scripts in `scripts/`): a bad value is one line naming the option, exit 2."""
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


def _scripts_with_main() -> list:
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / 'scripts'
    return sorted(p for p in root.glob('*.py') if '\ndef main(' in p.read_text())


@pytest.mark.parametrize('script', _scripts_with_main(), ids=lambda p: p.name)
def test_every_script_refuses_a_bad_argument_with_one_line(script, capsys, monkeypatch):
    """The measurement scripts are command lines too: an unknown option is one line naming the script, exit 2."""
    import importlib.util
    import inspect

    monkeypatch.setattr('sys.argv', [str(script), '--no-such-option'])  # main() reads it where it takes no argv
    spec = importlib.util.spec_from_file_location(f'_script_{script.stem}', script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    takes_argv = bool(inspect.signature(module.main).parameters)
    with pytest.raises(SystemExit) as exc:
        module.main(['--no-such-option']) if takes_argv else module.main()
    assert exc.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'{script.name}: error: '), lines
