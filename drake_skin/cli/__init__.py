"""The ``drake-skin`` command line: one module per subcommand.

Each subcommand module has ``add_subparser(subparsers)`` which registers its
parser and sets ``handler``.  Without ``--debug`` an error is one line
``error: …`` on stderr and exit code 1 (the user's: a file, a setting, a bus;
anything else says so and points to ``--debug``); with ``--debug`` the
traceback shows.  A closed output pipe (``drake-skin scenarios | head``) ends
the command quietly.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from drake_skin.cli import (
    bench,
    calibrate,
    diagram,
    emulate,
    replay,
    scenarios,
    simulate,
    sweep,
)
from drake_skin.errors import DrakeSkinError, config_error_from, first_line, library_message

SUBCOMMANDS = (simulate, replay, scenarios, diagram, bench, calibrate, emulate, sweep)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drake-skin",
        description="A robot's tactile skin drives its motion (pydrake diagrams).")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.handler(args) or 0)
    except BrokenPipeError:
        # The reader went away: nothing more to say, and nowhere to say it.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except (DrakeSkinError, OSError) as exc:
        if args.debug:
            raise
        print(f"error: {first_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a library's complaint (Drake, numpy, YAML) or a bug
        if args.debug:
            raise
        if getattr(exc, "problem_mark", None) is not None:  # YAML syntax, file unknown
            print(f"error: {config_error_from(exc, where='YAML')}", file=sys.stderr)
        else:
            # (Drake's own "error: " label left out: the line says "error" once.)
            print(f"error: {type(exc).__name__}: {library_message(exc)} (--debug shows where)",
                  file=sys.stderr)
        return 1





if __name__ == "__main__":
    sys.exit(main())
