"""`seafloor stages`: list the processing stages in order with their inputs and outputs."""

from __future__ import annotations

import argparse

NAME = "stages"
HELP = "list the processing stages of `seafloor process` in order"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    from pipeline.dive import LAYOUT
    from pipeline.stages import all_stages

    for s in all_stages():
        print(f"{s.name:16s} {', '.join(LAYOUT.get(o, o) for o in s.outputs) or '-'}")
        if s.inputs:
            print(f"{'':16s}   from {', '.join(LAYOUT.get(i.rstrip('?'), i) for i in s.inputs)}")
    return 0
