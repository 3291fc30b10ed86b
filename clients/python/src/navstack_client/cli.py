"""``python -m navstack_client echo [KEYEXPR] --connect ENDPOINT [--mission NAME] [--count N]``: a
mission's messages as they pass, decoded, one JSON object a line, as ``navstack echo`` prints them; on
stderr at the end, how many messages, and how many missed, per stream. It ends after ``--count`` lines,
on Ctrl-C or SIGTERM, when stdout is closed, or after ``--idle`` seconds without a sample."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

from .client import Subscription, key_expr, open_session
from .jsonl import Tally, dumps, line_of


def _summary(tally: Tally, dropped: int, key: str) -> str:
    text = (
        f"navstack_client echo: {tally.received} message(s) on `{key}` from {tally.streams()} stream(s)"
    )
    missed = tally.missed()
    if missed > 0:
        text += (
            f"; {missed} missed (gaps in the origins' sequence numbers; the bus drops what a slow "
            "subscriber cannot take rather than slow the mission)"
        )
        for k, sender, n in tally.gaps()[:8]:
            text += f"\n  {n} missed on {k} from {sender}"
    if tally.duplicates > 0:
        text += f"; {tally.duplicates} sent again"
    if dropped > 0:
        text += f"; {dropped} dropped by the echo itself (stdout could not keep up)"
    return text


def _echo(args: argparse.Namespace) -> int:
    try:
        key = key_expr(args.key, args.mission)
    except ValueError as e:
        print(f"navstack_client echo: {e}", file=sys.stderr)
        return 2
    if args.count == 0:
        return 0
    stop = {"requested": False}

    def on_signal(_signum, _frame):
        stop["requested"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        session = open_session(args.connect, zenoh_config_file=args.zenoh_config)
    except Exception as e:  # zenoh.ZError, a bad config file
        print(f"navstack_client echo: reaching the bus at {args.connect}: {e}", file=sys.stderr)
        return 1
    sub = Subscription(session, key)
    tally = sub.tally
    out = sys.stdout
    printed = 0
    pipe_closed = False
    last = time.monotonic()
    try:
        while not stop["requested"]:
            item = sub.get_raw(timeout=0.1)
            if item is None:
                if args.idle is not None and time.monotonic() - last > args.idle:
                    break
                continue
            last = time.monotonic()
            # Write what is queued, then flush: one write per burst, nothing held back when quiet.
            done = False
            while item is not None:
                line = line_of(item[0], item[1], item[2], tally)
                try:
                    out.write(dumps(line) + "\n")
                except BrokenPipeError:
                    pipe_closed = True
                    done = True
                    break
                printed += 1
                if args.count is not None and printed >= args.count:
                    done = True
                    break
                item = sub.get_raw(timeout=0) if sub.pending() else None
            if not pipe_closed:
                try:
                    out.flush()
                except BrokenPipeError:
                    pipe_closed = True
                    done = True
            if done:
                break
    finally:
        dropped = sub.dropped
        sub.close()
        print(_summary(tally, dropped, key), file=sys.stderr, flush=True)
        try:
            session.close()
        except Exception:  # pragma: no cover
            pass
        if pipe_closed:
            # Keep Python from complaining again about stdout at exit.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m navstack_client", description="navstack's bus from Python"
    )
    commands = parser.add_subparsers(dest="command", required=True)
    echo = commands.add_parser(
        "echo",
        help="print a mission's messages as they pass, decoded, one JSON object a line",
        description=__doc__,
    )
    echo.add_argument(
        "key",
        nargs="?",
        metavar="KEYEXPR",
        help="relative to navstack/<mission>/ (auv/*/estimate) or absolute (navstack/...); "
        "default: everything of the mission",
    )
    echo.add_argument(
        "--connect",
        "-e",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="the bus: a run's --listen endpoint, a router, a vehicle's router (repeatable)",
    )
    echo.add_argument("--mission", default="default", help="the mission's name (default: default)")
    echo.add_argument("--count", type=int, metavar="N", help="stop after N lines")
    echo.add_argument(
        "--idle", type=float, metavar="SECONDS", help="stop after this long without a sample"
    )
    echo.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=os.environ.get("ZENOH_CONFIG"),
        help="a Zenoh JSON5 configuration file; the flags above override it (env ZENOH_CONFIG)",
    )
    args = parser.parse_args(argv)
    if args.command == "echo":
        if args.count is not None and args.count < 0:
            parser.error("--count must be 0 or more")
        return _echo(args)
    return 2  # pragma: no cover


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
