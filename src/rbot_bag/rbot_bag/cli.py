"""``rbot-bag``: record / play / info / reindex / convert rosbag2 bags, with ``ros2 bag``'s option names.

Examples::

    rbot-bag record -o run1 --topics /joint_states /tracker/fiducials
    rbot-bag record -o run2 --all --exclude-regex '/camera/.*' -b 100000000 --compression-mode file
    rbot-bag record -o run3 -e '/tracker/.*' --stop-after 10
    rbot-bag info run1
    rbot-bag play run1 --rate 0.5 --clock 100 --remap /joint_states:=/arm/joint_states
    rbot-bag play run1 --wait-for-subscribers 1 --as-fast-as-possible   # lossless into reliable readers
    rbot-bag play run1 --start-paused        # then: space, right arrow, up/down; or the ~/... services
    rbot-bag play -i arm_bag -i camera_bag --order header   # two bags merged, by header.stamp
    rbot-bag convert -i run1 -o out.yaml --start-offset 5 --end-offset 20 --topics /joint_states
    rbot-bag reindex killed_bag      # rewrite a bag whose recorder was killed, for other tools
    rbot-bag convert -i old_db3_bag -o out.yaml   # out.yaml as for ros2 bag convert
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rbot_bag.bagdir import BagError


def _selection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-e", "--regex", default="", metavar="REGEX", help="also take topics whose whole name matches")
    p.add_argument("--exclude-regex", default="", metavar="REGEX", help="leave out topics whose whole name matches")
    p.add_argument("--exclude-topics", nargs="+", default=[], metavar="TOPIC", help="leave out these topics")


def _record_parser(sub: argparse._SubParsersAction) -> None:
    rec = sub.add_parser("record", help="record topics into a new bag directory")
    rec.add_argument("-o", "--output", required=True, help="bag directory to create (must not exist)")
    rec.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="topics to record")
    rec.add_argument("topics_positional", nargs="*", default=[], metavar="TOPIC", help=argparse.SUPPRESS)
    rec.add_argument(
        "-a", "--all", action="store_true", help="record every discovered topic (not /rosout, /parameter_events)"
    )
    _selection_args(rec)
    rec.add_argument(
        "-b",
        "--max-bag-size",
        type=int,
        default=0,
        metavar="BYTES",
        help="split: start a new file before one would exceed this size (0 = never)",
    )
    rec.add_argument(
        "-d",
        "--max-bag-duration",
        type=float,
        default=0.0,
        metavar="S",
        help="split: start a new file after this many seconds of bag time (0 = never)",
    )
    rec.add_argument("--compression-mode", choices=["none", "file", "message"], default="none")
    rec.add_argument("--compression-format", choices=["zstd"], default="zstd")
    rec.add_argument(
        "--storage-preset-profile",
        choices=["none", "zstd_fast", "zstd_small"],
        default="none",
        help="zstd_fast / zstd_small: zstd-compressed mcap chunks",
    )
    rec.add_argument(
        "--qos-profile-overrides-path",
        default=None,
        metavar="YAML",
        help="QoS to subscribe with, per topic (ros2 bag's format)",
    )
    rec.add_argument(
        "--stop-after",
        type=float,
        default=None,
        metavar="S",
        help="stop recording after S seconds (rbot-bag only; was -d/--max-duration)",
    )
    rec.add_argument(
        "--flush-interval",
        type=float,
        default=0.05,
        metavar="S",
        help="longest time a message waits in memory before it reaches the file (default 0.05)",
    )
    rec.add_argument("--chunk-bytes", type=int, default=256 * 1024, help="close an mcap chunk at this size")
    rec.add_argument("--progress", action="store_true", help="print the flushed message count to stderr twice a second")
    _report_args(rec, "after the publisher stamped it")


def _report_args(p: argparse.ArgumentParser, late: str) -> None:
    p.add_argument("--json", action="store_true", help="print the summary (per-topic counts, lost, late) as JSON")
    p.add_argument(
        "--late-ms", type=float, default=50.0, metavar="MS", help=f"a message more than MS {late} counts as late"
    )


def _play_parser(sub: argparse._SubParsersAction) -> None:
    play = sub.add_parser("play", help="publish a bag's messages on their topics")
    play.add_argument("bag", nargs="?", default=None)
    play.add_argument(
        "-i", "--input", action="append", default=[], metavar="BAG", help="a bag to play (repeat: merged by time)"
    )
    play.add_argument(
        "--order",
        choices=["receive", "header"],
        default="receive",
        help="publish in receive-time order (default) or by header.stamp where the message has one",
    )
    play.add_argument("--no-progress", action="store_true", help="no progress line (shown only on a terminal)")
    _report_args(play, "behind its due time")
    play.add_argument("-r", "--rate", type=float, default=1.0)
    play.add_argument("-l", "--loop", action="store_true")
    play.add_argument("--topics", nargs="+", default=None, metavar="TOPIC")
    _selection_args(play)
    play.add_argument("--start-offset", type=float, default=0.0, metavar="S")
    play.add_argument(
        "--playback-duration",
        type=float,
        default=0.0,
        metavar="S",
        help="play only this many seconds of bag time (0 = to the end)",
    )
    play.add_argument("-p", "--start-paused", action="store_true")
    play.add_argument("-d", "--delay", type=float, default=0.0, metavar="S")
    play.add_argument(
        "--read-ahead-queue-size",
        type=int,
        default=1000,
        metavar="N",
        help="payloads copied out of the bag ahead of the one being published",
    )
    play.add_argument("--disable-keyboard-controls", action="store_true")
    play.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=40.0,
        default=None,
        metavar="HZ",
        help="publish /clock (rosgraph_msgs/Clock) at HZ (default 40) in bag time",
    )
    _play_output_args(play)


def _play_output_args(play: argparse.ArgumentParser) -> None:
    """How the messages go out: clock, QoS, remaps, waiting, speed, scheduling."""
    play.add_argument("--qos-profile-overrides-path", default=None, metavar="YAML")
    play.add_argument("--remap", "-m", nargs="+", default=[], metavar="OLD:=NEW")
    play.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="before the first message, wait until every topic has N subscribers",
    )
    play.add_argument("--wait-timeout", type=float, default=30.0, metavar="S")
    play.add_argument(
        "--as-fast-as-possible",
        action="store_true",
        help="ignore the recorded timing (still lossless into reliable subscribers)",
    )
    play.add_argument(
        "--lossy",
        action="store_true",
        help="KEEP_LAST 100 publishers instead of KEEP_ALL: faster, may drop into slow readers",
    )
    play.add_argument(
        "--realtime",
        type=int,
        default=0,
        metavar="PRIO",
        help="publish from a SCHED_FIFO thread of this priority (1-99, needs CAP_SYS_NICE; off by default)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rbot-bag", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _record_parser(sub)
    _play_parser(sub)
    info = sub.add_parser("info", help="topics, types, counts, duration and time range")
    info.add_argument("bag")
    info.add_argument("--json", action="store_true", help="print the information as JSON")
    reindex = sub.add_parser("reindex", help="rewrite a killed bag (no summary / metadata.yaml) as a closed one")
    reindex.add_argument("bag")
    conv = sub.add_parser("convert", help="rewrite bags as described by a ros2 bag convert YAML file")
    conv.add_argument("-i", "--input", action="append", required=True, metavar="BAG", help="input bag (repeatable)")
    conv.add_argument("-o", "--output-options", required=True, metavar="YAML", help="output_bags: [...] (ros2 bag's)")
    _crop_args(conv)
    return parser


def _crop_args(conv: argparse.ArgumentParser) -> None:
    window = (
        ("--start-time", _epoch_ns, "keep from this time (s since the epoch)"),
        ("--end-time", _epoch_ns, "keep up to this time (s since the epoch)"),
        ("--start-offset", float, "keep from S s after the inputs' first message"),
        ("--end-offset", float, "keep up to S s after the inputs' first message"),
    )
    for flag, kind, text in window:
        conv.add_argument(flag, type=kind, default=None, metavar="S", help=text)
    conv.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="keep only these topics")
    _selection_args(conv)


def _epoch_ns(text: str) -> int:
    """Seconds since the epoch, as typed (``1700000000.123456789``), to integer ns without float rounding."""
    import decimal

    try:
        return int(decimal.Decimal(text) * 10**9)
    except decimal.InvalidOperation:
        raise argparse.ArgumentTypeError(f"not a time in seconds: {text!r}") from None


def _record(args: argparse.Namespace) -> None:
    from rbot_bag.recorder import load_record_qos, record
    from rbot_bag.selection import TopicFilter

    select = TopicFilter.build(
        list(args.topics) + list(args.topics_positional), args.regex, args.exclude_topics, args.exclude_regex, args.all
    )
    summary = record(
        args.output,
        select=select,
        stop_after=args.stop_after,
        flush_interval=args.flush_interval,
        chunk_bytes=args.chunk_bytes,
        progress=args.progress,
        max_bag_size=args.max_bag_size,
        max_bag_duration=args.max_bag_duration,
        compression_mode=args.compression_mode,
        chunk_compression="" if args.storage_preset_profile == "none" else "zstd",
        qos_overrides=load_record_qos(args.qos_profile_overrides_path),
        late_ms=args.late_ms,
    )
    _print_summary(summary, args.json)


def _print_summary(summary: object, as_json: bool) -> None:
    if as_json:
        import json

        text = json.dumps(summary.to_json(), indent=2, sort_keys=True, default=str)  # type: ignore[attr-defined]
        print(text, flush=True)
    else:
        print(summary.report(), flush=True)  # type: ignore[attr-defined]


def _play(args: argparse.Namespace) -> None:
    import signal
    import threading

    from rbot_bag.player import load_qos_overrides, parse_remaps, play
    from rbot_bag.selection import TopicFilter

    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    select = None
    if args.regex or args.exclude_regex or args.exclude_topics:
        select = TopicFilter.build(
            args.topics or [],
            args.regex,
            args.exclude_topics,
            args.exclude_regex,
            all_topics=not (args.topics or args.regex),
        )
    if bool(args.bag) == bool(args.input):
        raise BagError("give one bag, or several with -i BAG -i BAG2 ...")
    summary = play(
        args.input or args.bag,
        rate=args.rate,
        loop=args.loop,
        topics=args.topics,
        start_offset=args.start_offset,
        delay=args.delay,
        clock_hz=args.clock,
        qos_overrides=load_qos_overrides(args.qos_profile_overrides_path),
        remap=parse_remaps(args.remap),
        wait_for_subscribers=args.wait_for_subscribers,
        wait_timeout=args.wait_timeout,
        as_fast_as_possible=args.as_fast_as_possible,
        stop=stop,
        realtime_priority=args.realtime,
        select=select,
        lossy=args.lossy,
        start_paused=args.start_paused,
        playback_duration=args.playback_duration,
        read_ahead=args.read_ahead_queue_size,
        keyboard=not args.disable_keyboard_controls and sys.stdin.isatty(),
        order=args.order,
        progress=sys.stderr if sys.stderr.isatty() and not args.no_progress else None,
        late_ms=args.late_ms,
    )
    _print_summary(summary, args.json)


def _crop(args: argparse.Namespace) -> object:
    from rbot_bag.convert import Crop
    from rbot_bag.selection import TopicFilter

    select = None
    if args.topics or args.regex or args.exclude_topics or args.exclude_regex:
        select = TopicFilter.build(
            args.topics, args.regex, args.exclude_topics, args.exclude_regex, all_topics=not (args.topics or args.regex)
        )
    return Crop(args.start_time, args.end_time, args.start_offset, args.end_offset, select)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "record":
            _record(args)
        elif args.command == "play":
            _play(args)
        elif args.command == "info":
            from rbot_bag.info import bag_info, format_info

            info = bag_info(args.bag)
            print(info.to_json_text() if args.json else format_info(info))
        elif args.command == "reindex":
            from rbot_bag.convert import reindex
            from rbot_bag.info import bag_info, format_info
            from rbot_bag.storage import open_bag

            with open_bag(args.bag) as bag:
                note = bag.recovery.report()
            print(note or "bag was already closed cleanly; rewritten anyway")
            reindex(args.bag)
            print(format_info(bag_info(args.bag)))
        elif args.command == "convert":
            from rbot_bag.convert import convert, load_output_options

            outputs = load_output_options(args.output_options)
            for out in outputs:
                if out.ignored:
                    print(f"rbot-bag convert: {out.uri}: ignored options {', '.join(out.ignored)}", file=sys.stderr)
            for uri, n in convert(args.input, outputs, _crop(args)).items():
                print(f"wrote {n} messages to {uri}")
    except (BagError, ValueError, TimeoutError, OSError) as exc:
        print(f"rbot-bag {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
