"""The `nafc-monitor` command line."""

import argparse
import os
import sys
from typing import Optional, Sequence

from . import __version__
from .monitor import PRIORITIES, MonitorError, attach, sessions


#: The environment variable naming the domain when no --domain does
#: (shared_types::config::DOMAIN_ENV); empty is none.
DOMAIN_ENV = "NAFC_DOMAIN"


def _domain_default() -> Optional[str]:
    return os.environ.get(DOMAIN_ENV) or None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nafc-monitor",
        description="Read-only live view of a nafc-stack session over iceoryx2 shared memory.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    a = sub.add_parser(
        "attach",
        help="follow a running session: q, qd, Ia per joint and the commands' v, F^, saturated",
        description="Opens the session's existing state and command services (never creates "
        "any), subscribes to both and shows the latest values per joint. Stops after --seconds, "
        "when the session ends, or on Ctrl-C/SIGTERM, releasing every port.",
    )
    a.add_argument("session", metavar="SESSION_ID", help="the session id (`nafc-monitor sessions`)")
    a.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="stop after S seconds attached (default: until the session ends)")
    a.add_argument("--csv", default=None, metavar="FILE",
                   help="save every received sample and voltage command to FILE")
    a.add_argument("--refresh", type=float, default=4.0, metavar="HZ",
                   help="view refresh rate (default 4)")
    a.add_argument("--poll-ms", type=float, default=1.0, metavar="MS",
                   help="sleep between drains of the queues (default 1; the state service "
                   "buffers 50 ms of samples, so keep it well below 50 ms)")
    a.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="how long to wait for the session's services to appear (default 10)")
    a.add_argument("--priority", choices=PRIORITIES, default="batch",
                   help="CPU priority: batch = SCHED_BATCH at nice 10, never preempts the "
                   "control loop on wake-up yet keeps up on a busy machine (default); idle = "
                   "SCHED_IDLE, only CPU time nobody else wants (may lose samples when the "
                   "machine is busy); normal = unchanged")
    a.add_argument("--quiet", action="store_true", help="no live view, only the final summary")
    a.add_argument("--domain", default=_domain_default(), metavar="NAME",
                   help="the iceoryx2 domain the session runs in (`supervisor run --domain`; "
                   "default: $NAFC_DOMAIN)")

    r = sub.add_parser(
        "reference",
        help="publish an external reference into a session run with --reference-service",
        description="Reads the session's samples to learn where the arm started, its rate and "
        "cycle, and publishes reference points LEAD cycles ahead of the plant: every joint "
        "moves by AMPLITUDE and back, q0 + A (1 - cos(2 pi t / T)) / 2. Stops when the session "
        "ends, after --seconds, or on Ctrl-C/SIGTERM, releasing every port.",
    )
    r.add_argument("session", metavar="SESSION_ID", help="the session id (`nafc-monitor sessions`)")
    r.add_argument("--amplitude-rad", type=float, default=0.3, metavar="A",
                   help="how far every joint moves from where it started (default 0.3 rad)")
    r.add_argument("--period-s", type=float, default=4.0, metavar="T",
                   help="period of the move there and back (default 4 s; at 2 s the NAFC of joints 2 and 3 saturates, at 40 V)")
    r.add_argument("--lead-cycles", type=int, default=20, metavar="N",
                   help="how many cycles ahead of the plant each point is sent (default 20)")
    r.add_argument("--every", type=int, default=1, metavar="N",
                   help="a point every N cycles; the plant holds each until the next (default 1)")
    r.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until the session ends)")
    r.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="how long to wait for the session's services to appear (default 10)")
    r.add_argument("--bad-points", action="store_true",
                   help="first send a point for another joint count, one with a NaN and one for "
                   "a cycle run already, which the plant refuses and counts")
    r.add_argument("--domain", default=_domain_default(), metavar="NAME",
                   help="the iceoryx2 domain the session runs in (`supervisor run --domain`; "
                   "default: $NAFC_DOMAIN)")

    t = sub.add_parser(
        "trace",
        help="write a run's trace (CSV or binary trace.zst, whole or in parts) as one CSV",
    )
    t.add_argument("run_dir", metavar="RUN_DIR", help="the run directory")
    t.add_argument("--csv", required=True, metavar="FILE", help="the CSV to write")

    s = sub.add_parser("sessions", help="list sessions whose nafc_stack/ services exist")
    s.add_argument("--domain", default=_domain_default(), metavar="NAME",
                   help="the iceoryx2 domain to list (default: $NAFC_DOMAIN, else iceoryx2's "
                   "default domain)")
    sub.add_parser("layout", help="print the wire mirrors' sizes and offsets as JSON")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "layout":
        from .layout import as_json

        print(as_json())
        return 0
    try:
        if args.command == "sessions":
            return sessions(domain=args.domain)
        if args.command == "trace":
            from .trace import TraceError, to_csv

            try:
                n = to_csv(args.run_dir, args.csv)
            except (TraceError, OSError) as e:
                print(f"nafc-monitor: {e}", file=sys.stderr)
                return 2
            print(f"{args.csv}: {n} rows")
            return 0
        if args.command == "reference":
            from .reference import check_arguments, publish

            try:
                check_arguments(args.amplitude_rad, args.period_s, args.lead_cycles, args.every)
            except MonitorError as e:
                print(f"nafc-monitor: {e}", file=sys.stderr)
                return 2
            return publish(
                args.session,
                amplitude_rad=args.amplitude_rad,
                period_s=args.period_s,
                lead_cycles=args.lead_cycles,
                every=args.every,
                seconds=args.seconds,
                wait_s=args.wait,
                bad_points=args.bad_points,
                domain=args.domain,
            )
        if args.refresh <= 0 or args.poll_ms < 0 or (args.seconds is not None and args.seconds < 0):
            print("nafc-monitor: --refresh must be > 0, --poll-ms and --seconds >= 0",
                  file=sys.stderr)
            return 2
        return attach(
            args.session,
            seconds=args.seconds,
            csv_path=args.csv,
            refresh_hz=args.refresh,
            poll_ms=args.poll_ms,
            wait_s=args.wait,
            priority=args.priority,
            quiet=args.quiet,
            domain=args.domain,
        )
    except MonitorError as e:
        print(f"nafc-monitor: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - an iceoryx2 error: say what, exit non-zero
        print(f"nafc-monitor: {type(e).__name__}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
