"""Shared command-line plumbing of the robot-side tools."""
from __future__ import annotations

import argparse


class OneLineArgumentParser(argparse.ArgumentParser):
    """A bad argument -> one line ``<prog>: <reason>`` on stderr and exit status 2 (no usage dump)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f'{self.prog}: {message}\n')
