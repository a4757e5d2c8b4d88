"""What the analysis commands share at their edge: a user's mistake is one line, not a traceback."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

from analysis.load import AnalysisError


def run_command(write: Callable[[], Path]) -> int:
    """Call ``write``; print the path it wrote and return 0, or print its AnalysisError or
    OSError as one line on stderr and return 2."""
    try:
        written = write()
    except (AnalysisError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(written)
    return 0
