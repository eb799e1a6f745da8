"""`avplug-bench` (sim_bridge.bench.cli): a bad command or argument of any sub-command is one line and exit 2."""
import pytest

from sim_bridge.bench import cli


@pytest.mark.parametrize('argv, line', [
    ([], 'avplug-bench: error: the following arguments are required: COMMAND'),
    (['nosuch'], "avplug-bench: error: argument COMMAND: invalid choice: 'nosuch'"),
    (['plan', '--seeds', 'x'], "avplug-bench plan: error: argument --seeds: invalid int value: 'x'"),
    (['map', '--bogus'], 'avplug-bench: error: unrecognized arguments: --bogus'),
    (['ik', '--bogus'], 'avplug-bench: error: unrecognized arguments: --bogus'),
    (['render', '--bogus', '1'], 'avplug-bench: error: unrecognized arguments: --bogus 1'),
    (['rollouts', '--rollouts', '0'], 'avplug-bench rollouts: error: argument --rollouts: must be >= 1, got 0'),
])
def test_bench_cli_bad_arguments_exit_2_with_one_line(argv, line, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(line), err
