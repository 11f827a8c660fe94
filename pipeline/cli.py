"""The `seafloor` command: parse arguments, set up logging, dispatch to a command module, map errors to exit codes.

Command modules live in `pipeline/commands/<name>.py` and define NAME, HELP, add_arguments(parser) and run(args).
They import nothing heavy at module level, so `seafloor --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from core.errors import SeafloorError
from pipeline.logs import configure_logging

logger = logging.getLogger("seafloor")

# In the order `seafloor --help` lists them.
COMMANDS = ["demo", "process", "init", "check", "simulate", "plan", "compare", "calibrate", "classify", "mosaic", "view",
            "stages"]


def _command_modules() -> list:
    return [importlib.import_module(f"pipeline.commands.{name}") for name in COMMANDS]


def build_parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("seafloor")
    except PackageNotFoundError:
        v = "unknown"
    parser = argparse.ArgumentParser(
        prog="seafloor",
        description="AUV stereo survey processing: navigation, SLAM, 3D seafloor models and maps.",
    )
    parser.add_argument("--version", action="version", version=f"seafloor {v}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug output on the console")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    configure_logging(args.verbose, args.quiet)
    try:
        rc = args._run(args)
        return int(rc or 0)
    except SeafloorError as e:
        logger.debug("error", exc_info=True)
        print(f"seafloor: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("seafloor: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the log gets the traceback, the console one line
        logger.debug("unexpected error", exc_info=True)
        has_file = any(isinstance(h, logging.FileHandler) for h in logging.getLogger().handlers)
        print(f"seafloor: internal error: {type(e).__name__}: {e}"
              + (" (traceback in the log)" if has_file else ""), file=sys.stderr)
        if not has_file or os.environ.get("SEAFLOOR_TRACEBACK"):
            import traceback

            traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
