"""``python -m traceforge.workers``: one worker process (what ``traceforge worker`` and ``serve`` run)."""

from __future__ import annotations

import argparse
import logging
import sys

from .settings import add_worker_arguments, settings_from_args
from .worker import run_worker


def main(argv: list[str] | None = None) -> int:
    from traceforge.errors import SETUP_ERRORS

    p = argparse.ArgumentParser(prog="python -m traceforge.workers", description="Run one TraceForge worker.")
    try:
        add_worker_arguments(p, standalone=True)  # flag defaults read TRACEFORGE_* variables
    except SETUP_ERRORS as e:
        print(f"traceforge worker: {e}", file=sys.stderr)
        return 2
    p.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    p.add_argument("-v", "--verbose", action="count", default=0, help="info (-v) or debug (-vv) log output")
    args = p.parse_args(argv)
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
                        format="%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s")
    try:
        return run_worker(settings_from_args(args))
    except SETUP_ERRORS as e:  # e.g. --store names a bucket that is not there
        print(f"traceforge worker: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
