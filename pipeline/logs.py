"""Logging handlers of a seafloor run: the console, and the DEBUG log in the products folder (appended).

Below both the CLI (which sets up the console from -v/-q) and the runner (which adds the dive's log file), so
neither imports the other.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

NOISY = ("matplotlib", "PIL", "distributed", "rasterio", "fiona", "asyncio", "tornado", "numba")
"""Libraries whose INFO/DEBUG chatter stays out of the console and the log."""


class OncePerRun(logging.Filter):
    """Lets a message through once per process: the same text from the same logger at the same level again (the
    dead reckoning that three stages recompute, the raw log that two stages read) says nothing new, and a log or
    console that repeats it reads as if the work were done twice. Warnings and errors always pass."""

    def __init__(self, max_remembered: int = 20000) -> None:
        super().__init__()
        self.seen: set[tuple[str, int, str]] = set()
        self.max_remembered = max_remembered

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.WARNING:
            return True
        key = (record.name, record.levelno, record.getMessage())
        if key in self.seen:
            return False
        if len(self.seen) >= self.max_remembered:
            self.seen.clear()
        self.seen.add(key)
        return True


class SummarySeen(logging.Filter):
    """Notes whether a stage's logger said its own summary line ("fuse: 812 pair meshes -> ..."), so that the
    runner's line for the stage goes to the debug log only instead of saying it a second time."""

    def __init__(self, stage: str) -> None:
        super().__init__()
        self.prefix = f"{stage}:"
        self.seen = False

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.INFO and record.getMessage().startswith(self.prefix):
            self.seen = True
        return True


def configure_logging(verbose: bool = False, quiet: bool = False, log_dir: str | os.PathLike | None = None) -> None:
    """Console at INFO (DEBUG with -v, WARNING with -q); the full DEBUG log in `log_dir/seafloor.log`, appended."""
    root = logging.getLogger()
    root.setLevel(logging.DEBUG)
    for h in list(root.handlers):
        if getattr(h, "_seafloor", False):
            root.removeHandler(h)
    console = logging.StreamHandler(sys.stderr)
    console.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)
    console.setFormatter(logging.Formatter("%(message)s"))
    console.addFilter(OncePerRun())
    console._seafloor = True  # type: ignore[attr-defined]
    root.addHandler(console)
    if log_dir is not None:
        add_log_file(log_dir)
    for noisy in NOISY:
        logging.getLogger(noisy).setLevel(logging.WARNING)


def add_log_file(log_dir: str | os.PathLike) -> Path:
    """Append the DEBUG log to `log_dir/seafloor.log` (once per file however often it is asked); returns its path."""
    root = logging.getLogger()
    path = Path(log_dir) / "seafloor.log"
    for h in root.handlers:
        if isinstance(h, logging.FileHandler) and Path(h.baseFilename) == path.resolve():
            for f in h.filters:  # a new run in the same process: its lines are new
                if isinstance(f, OncePerRun):
                    f.seen.clear()
            return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(path, encoding="utf-8")
    fh.setLevel(logging.DEBUG)
    fh.setFormatter(logging.Formatter("%(asctime)s %(process)d %(levelname)s %(name)s: %(message)s"))
    fh.addFilter(OncePerRun())
    fh._seafloor = True  # type: ignore[attr-defined]
    root.addHandler(fh)
    return path
