"""Argument helpers shared by the project's command-line tools (consistency, reach_certificate, regenerate,
gallery, the benchmarks): one-line argument errors, positive counts, output folders made before the work."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one ``error:`` line (no usage block), exit status 2."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


def positive(kind: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` that must be above 0 (``kind`` is ``int`` or ``float``)."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
        return value

    return parse


def output_folder(parser: argparse.ArgumentParser, path: Path, flag: str) -> Path:
    """``path`` made now, before the work whose results go there; one that cannot be made is a one-line
    parser error (found after an hour of planning, it would lose that hour)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"{flag} {str(path)!r}: cannot make this folder ({exc.strerror or type(exc).__name__})")
    return path
