"""What the evaluation CLIs share: argument errors and project errors as one stderr line, exit 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

from legged_firl.errors import LeggedFirlError

EXIT_BAD_INPUT = 2
"""Exit status for bad input (the convention of argparse usage errors)."""


class OneLineArgumentParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are a single stderr line (argparse adds a usage block)."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE (see --help)`` and exit with status 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def run_cli(main: Callable[[Sequence[str] | None], int], prog: str, argv: Sequence[str] | None = None) -> NoReturn:
    """Run ``main(argv)`` and exit with its status; a project error becomes one stderr line and exit 2."""
    try:
        status = main(argv)
    except LeggedFirlError as err:
        # One line even when a wrapped message (a JSON or OS error) carries a newline.
        print(f"{prog}: error: " + " ".join(str(err).splitlines()), file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    sys.exit(status)
