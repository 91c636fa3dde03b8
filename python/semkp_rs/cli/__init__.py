"""The ``semkp`` command line, one module per command family: known objects
(:mod:`.instances`), renders (:mod:`.rendering`), training (:mod:`.training`), classes
(:mod:`.classes`); what they share is :mod:`.common`.

Errors a user can cause (missing files, bad boxes, unknown objects, malformed K) end the command
with a one-line message on stderr and exit status 2, never a traceback. Any other exception that
escapes a command (a fault of semkp's or of a library under it) is one line too, with exit status
1; ``SEMKP_TRACEBACK=1`` in the environment shows its traceback instead.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

import semkp_rs as sk
from semkp_rs.cli import classes, instances, rendering, training
from semkp_rs.cli.classes import SHIPPED_CLASSES
from semkp_rs.cli.common import LineTracking, Parser, UsageError, sample_dataset

#: The command families, in the order ``semkp --help`` lists them.
FAMILIES = (instances, rendering, training, classes)


#: The environment variable that lets an unexpected exception's traceback through.
TRACEBACK_ENV = "SEMKP_TRACEBACK"
#: The longest message an unexpected exception prints (a library's may be pages long).
MAX_MESSAGE_CHARS = 300


def one_line(exc: BaseException) -> str:
    """An exception as ``Type: its first non-empty line``, at most :data:`MAX_MESSAGE_CHARS`."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
    return text if len(text) <= MAX_MESSAGE_CHARS else text[: MAX_MESSAGE_CHARS - 1] + "…"


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="semkp", description="6-DoF object pose from semantic keypoints.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for family in FAMILIES:
        family.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    if threading.current_thread() is threading.main_thread():
        # Python's own handler (the package may have put a quiet one in while it loaded): Ctrl-C
        # is a KeyboardInterrupt from here on, so half-written files are cleaned up.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    stderr = sys.stderr
    tracked = sys.stderr = LineTracking(stderr)
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except (sk.SemkpError, OSError) as exc:
        message = f"semkp: error: {exc}"
        return_code = 2
    except KeyboardInterrupt:
        message, return_code = "semkp: interrupted", 130
    except Exception as exc:
        if os.environ.get(TRACEBACK_ENV, "") not in ("", "0"):
            raise
        message, return_code = f"semkp: internal error: {one_line(exc)} ({TRACEBACK_ENV}=1 shows where)", 1
    finally:
        sys.stderr = stderr
    print(("" if tracked.at_line_start else "\n") + message, file=stderr)
    return return_code


__all__ = ["SHIPPED_CLASSES", "UsageError", "build_parser", "main", "sample_dataset"]


if __name__ == "__main__":
    sys.exit(main())
