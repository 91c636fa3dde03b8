"""The ``semkp`` command line, one module per command family: known objects
(:mod:`.instances`), renders (:mod:`.rendering`), training (:mod:`.training`), classes
(:mod:`.classes`); what they share is :mod:`.common`.

Errors a user can cause (missing files, bad boxes, unknown objects, malformed K) end the command
with a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

import semkp_rs as sk
from semkp_rs.cli import classes, instances, rendering, training
from semkp_rs.cli.classes import SHIPPED_CLASSES
from semkp_rs.cli.common import LineTracking, Parser, UsageError, sample_dataset

#: The command families, in the order ``semkp --help`` lists them.
FAMILIES = (instances, rendering, training, classes)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="semkp", description="6-DoF object pose from semantic keypoints.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for family in FAMILIES:
        family.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stderr = sys.stderr
    tracked = sys.stderr = LineTracking(stderr)
    try:
        return args.func(args)
    except (sk.SemkpError, OSError) as exc:
        message = f"semkp: error: {exc}"
        return_code = 2
    except KeyboardInterrupt:
        message, return_code = "semkp: interrupted", 130
    finally:
        sys.stderr = stderr
    print(("" if tracked.at_line_start else "\n") + message, file=stderr)
    return return_code


__all__ = ["SHIPPED_CLASSES", "UsageError", "build_parser", "main", "sample_dataset"]


if __name__ == "__main__":
    sys.exit(main())
