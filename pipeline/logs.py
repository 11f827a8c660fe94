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
            return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(path, encoding="utf-8")
    fh.setLevel(logging.DEBUG)
    fh.setFormatter(logging.Formatter("%(asctime)s %(process)d %(levelname)s %(name)s: %(message)s"))
    fh._seafloor = True  # type: ignore[attr-defined]
    root.addHandler(fh)
    return path
