"""Bad input, said the same way by every entry point (``simscatter``, ``python -m simscatter.bench``,
``python -m simscatter.bench.gpu_check``, ``python -m simscatter.learn``): one line
``simscatter: error: ...`` on stderr and exit code 2, before anything is written."""
from __future__ import annotations

import argparse
import functools
import sys

from .config import SpecError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report Ctrl-C


def one_line(exc: BaseException) -> str:
    """A SpecError's message, or an OSError's reason and file."""
    if isinstance(exc, OSError):
        return f"{exc.strerror or exc}: {exc.filename}" if exc.filename else str(exc)
    return str(exc)


def report(msg: str) -> int:
    """Say ``msg`` as bad input; returns the exit code."""
    sys.stderr.write(f"simscatter: error: {msg}\n")
    sys.stderr.flush()
    return EXIT_BAD_INPUT


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose usage errors are bad input (SpecError), not its own usage text and exit 2."""

    def error(self, message):
        raise SpecError(f"{message} (see '{self.prog} --help')")


def exit_code_of_bad_input(main):
    """``main(argv) -> int`` with SpecError and OSError turned into :func:`report`'s exit code."""
    @functools.wraps(main)
    def wrapper(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except (SpecError, OSError) as exc:
            return report(one_line(exc))
    return wrapper
