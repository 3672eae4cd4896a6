"""``rbot-bag``: record / play / info / reindex rosbag2 (v9, mcap) bags, with option names like ``ros2 bag``.

Examples::

    rbot-bag record -o run1 --topics /joint_states /tracker/fiducials
    rbot-bag record -o run2 --all --max-duration 10
    rbot-bag info run1
    rbot-bag play run1 --rate 0.5 --clock 100 --remap /joint_states:=/arm/joint_states
    rbot-bag play run1 --wait-for-subscribers 1 --as-fast-as-possible
    rbot-bag reindex killed_bag      # rewrite a bag whose recorder was killed, for other tools
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rbot_bag.storage import BagError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rbot-bag", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    rec = sub.add_parser("record", help="record topics into a new bag directory")
    rec.add_argument("-o", "--output", required=True, help="bag directory to create (must not exist)")
    rec.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="topics to record")
    rec.add_argument("topics_positional", nargs="*", default=[], metavar="TOPIC", help=argparse.SUPPRESS)
    rec.add_argument("-a", "--all", action="store_true", help="record every discovered topic (not /rosout, /parameter_events)")
    rec.add_argument("-d", "--max-duration", type=float, default=None, metavar="S", help="stop after S seconds")
    rec.add_argument("--flush-interval", type=float, default=0.05, metavar="S",
                     help="longest time a message waits in memory before it reaches the file (default 0.05)")
    rec.add_argument("--chunk-bytes", type=int, default=256 * 1024, help="close an mcap chunk at this size")
    rec.add_argument("--progress", action="store_true", help="print the flushed message count to stderr twice a second")

    play = sub.add_parser("play", help="publish a bag's messages on their topics")
    play.add_argument("bag")
    play.add_argument("-r", "--rate", type=float, default=1.0)
    play.add_argument("-l", "--loop", action="store_true")
    play.add_argument("--topics", nargs="+", default=None, metavar="TOPIC")
    play.add_argument("--start-offset", type=float, default=0.0, metavar="S")
    play.add_argument("-d", "--delay", type=float, default=0.0, metavar="S")
    play.add_argument("--clock", nargs="?", type=float, const=40.0, default=None, metavar="HZ",
                      help="publish /clock (rosgraph_msgs/Clock) at HZ (default 40) in bag time")
    play.add_argument("--qos-profile-overrides-path", default=None, metavar="YAML")
    play.add_argument("--remap", "-m", nargs="+", default=[], metavar="OLD:=NEW")
    play.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                      help="before the first message, wait until every topic has N subscribers")
    play.add_argument("--wait-timeout", type=float, default=30.0, metavar="S")
    play.add_argument("--as-fast-as-possible", action="store_true", help="ignore the recorded timing")
    play.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                      help="publish from a SCHED_FIFO thread of this priority (1-99, needs CAP_SYS_NICE; off by default)")

    info = sub.add_parser("info", help="topics, types, counts, duration and time range")
    info.add_argument("bag")

    reindex = sub.add_parser("reindex", help="rewrite a killed bag (no summary / metadata.yaml) as a closed one")
    reindex.add_argument("bag")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "record":
            from rbot_bag.recorder import record

            summary = record(args.output, topics=list(args.topics) + list(args.topics_positional), all_topics=args.all,
                             max_duration=args.max_duration, flush_interval=args.flush_interval,
                             chunk_bytes=args.chunk_bytes, progress=args.progress)
            print(summary.report(), flush=True)
        elif args.command == "play":
            import signal
            import threading

            from rbot_bag.player import load_qos_overrides, parse_remaps, play

            stop = threading.Event()
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, lambda *_: stop.set())
            summary = play(args.bag, rate=args.rate, loop=args.loop, topics=args.topics, start_offset=args.start_offset,
                           delay=args.delay, clock_hz=args.clock,
                           qos_overrides=load_qos_overrides(args.qos_profile_overrides_path),
                           remap=parse_remaps(args.remap), wait_for_subscribers=args.wait_for_subscribers,
                           wait_timeout=args.wait_timeout, as_fast_as_possible=args.as_fast_as_possible, stop=stop,
                           realtime_priority=args.realtime)
            print(summary.report(), flush=True)
        elif args.command == "info":
            from rbot_bag.info import bag_info, format_info

            print(format_info(bag_info(args.bag)))
        elif args.command == "reindex":
            from rbot_bag.info import bag_info, format_info
            from rbot_bag.storage import open_bag, reindex

            with open_bag(args.bag) as bag:
                note = bag.recovery.report()
            print(note or "bag was already closed cleanly; rewritten anyway")
            reindex(args.bag)
            print(format_info(bag_info(args.bag)))
    except (BagError, ValueError, TimeoutError, FileNotFoundError) as exc:
        print(f"rbot-bag {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
