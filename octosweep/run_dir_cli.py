"""The command lines of the tools that read a finished run directory
(``python -m octosweep.evaluate``, ``python -m octosweep.export``): ``KEY=VALUE`` settings,
``run_dir=DIR`` among them, and a bad one stops with one line."""

from __future__ import annotations

import argparse
import sys
from typing import Callable


def parse_settings(
    parser: argparse.ArgumentParser, argv: list[str] | None, known: Callable[[str], bool]
) -> dict[str, str]:
    """The ``KEY=VALUE`` arguments as a dict; argparse's error (exit 2) for a key that
    ``known`` refuses, or without ``run_dir``."""
    parser.add_argument("settings", nargs="*", metavar="KEY=VALUE")
    settings = dict(s.partition("=")[::2] for s in parser.parse_args(argv).settings)
    unknown = sorted(key for key in settings if not known(key))
    if unknown or "run_dir" not in settings:
        parser.error(f"unknown setting {unknown[0]!r}" if unknown else "run_dir=DIR is required")
    return settings


def run_tool(prog: str, work: Callable[[], str]) -> int:
    """``work()``, printing the line it returns (exit 0), or its ValueError or
    FileNotFoundError as ``PROG: error: ...`` on stderr (exit 2)."""
    try:
        said = work()
    except (ValueError, FileNotFoundError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    print(said)
    return 0
