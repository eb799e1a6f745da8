"""Shared command-line plumbing of the robot-side tools (and of `avplug-bench`, which may import them).

The argparse types make a bad value argparse's error naming the option (``argument --rollouts: must be >= 1, got 0``).
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Callable


class OneLineArgumentParser(argparse.ArgumentParser):
    """A bad argument -> one line ``<prog>: <reason>`` on stderr and exit status 2 (no usage dump)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f'{self.prog}: {message}\n')


def one_line_error(prog: str) -> Callable[[str], None]:
    """An ``ArgumentParser.error`` for a parser that argparse builds itself (a sub-command's): a bad argument ->
    ``<prog>: error: <reason>`` on stderr and exit status 2, no usage dump."""
    def error(message: str) -> None:
        print(f'{prog}: error: {message}', file=sys.stderr)
        sys.exit(2)
    return error


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse ``type``: an integer >= ``minimum``. Text that is no integer keeps argparse's own message
    (``invalid int value: 'many'``)."""
    def parse(text: str) -> int:
        value = int(text)  # ValueError -> argparse: "invalid int value: ..."
        if value < minimum:
            raise argparse.ArgumentTypeError(f'must be >= {minimum}, got {value}')
        return value

    parse.__name__ = 'int'
    return parse


def positive_float(text: str) -> float:
    """An argparse ``type``: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'must be a finite number, got {text}')
    if value <= 0:
        raise argparse.ArgumentTypeError(f'must be > 0, got {text}')
    return value
