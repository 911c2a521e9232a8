"""What the project's command lines (octo-gcs, octo-sim) share: their errors and exit codes.

A command raises `CliError` for bad input (exit 2) and `Failed` when what it tried did not
succeed (exit 1); `run_command` reports either as one line on stderr, and Ctrl-C as
"interrupted" (exit 130, the shell's 128 + SIGINT). Argparse's own usage errors exit 2 too.
"""
from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import Any

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class CliError(Exception):
    """Bad input (options, files) or an unavailable mode: reported as one line, exit code 2."""


class Failed(Exception):
    """The operation did not succeed: reported as one line, exit code 1."""


def run_command(prog: str, command: Callable[[], int]) -> int:
    """Run a command and return its exit code; a CliError, Failed or KeyboardInterrupt becomes
    one line on stderr, prefixed with `prog`, and the exit code above."""
    try:
        return command()
    except CliError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Failed as exc:
        print(f"{prog}: failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def checked_number(kind: type, ok: Callable[[Any], bool], want: str) -> Callable[[str], Any]:
    """An argparse `type`: the text as `kind` (int or float), finite and passing `ok`, or a
    usage error naming `want` ("must be a positive number, got 'x'")."""
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        if not (math.isfinite(value) and ok(value)):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return value
    return parse
