"""``python -m rbot_testing.play BAG [--expect TOPIC=N ...]``: what :class:`rbot_testing.launch.PlayBag` runs.

Waits (bounded by ``--wait-timeout``) until each played topic has its expected subscribers, then plays the bag
with ``rbot-bag play`` (lossless, see :mod:`rbot_testing.playback`) and prints its summary. Exit status 0 when
the bag was played; 2, with one line naming each topic that was short of subscribers, when the wait ran out or
the play failed; 130 when interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

from rbot_testing.graph import GraphWaitError
from rbot_testing.playback import BagPlayer, played_topics
from rbot_testing.processes import NodeProcessError


def _expect(item: str) -> tuple[str, int]:
    topic, sep, count = item.rpartition("=")
    if not sep or not topic or not count.isdigit():
        raise argparse.ArgumentTypeError(f"--expect takes TOPIC=N (N >= 0), got {item!r}")
    return topic, int(count)


def _remap(item: str) -> tuple[str, str]:
    old, sep, new = item.partition(":=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"--remap takes OLD:=NEW, got {item!r}")
    return old, new


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m rbot_testing.play", description=__doc__.split("\n\n")[1])
    p.add_argument("bag")
    p.add_argument("--expect", type=_expect, nargs="+", default=[], metavar="TOPIC=N",
                   help="subscribers to wait for on a published topic (others: --subscribers)")
    p.add_argument("--subscribers", type=int, default=1, metavar="N",
                   help="subscribers to wait for on every played topic --expect does not name (default 1)")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S")
    p.add_argument("--timeout", type=float, default=600.0, metavar="S", help="the whole run, waits included")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--remap", type=_remap, nargs="+", default=[], metavar="OLD:=NEW")
    p.add_argument("--topics", nargs="+", default=None)
    p.add_argument("--clock", type=float, default=None, metavar="HZ")
    return p


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # launch's SIGTERM after its SIGINT: stop the player child too, as on Ctrl-C


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)
    expect = dict(args.expect)
    remap = dict(args.remap)
    player = BagPlayer()
    try:
        published = played_topics(args.bag, remap=remap, topics=args.topics).values()
        counts = {**{t: args.subscribers for t in published}, **expect}  # a stray --expect name fails in play()
        summary = player.play(args.bag, expect=counts, wait_timeout=args.wait_timeout, timeout=args.timeout,
                              rate=args.rate, remap=remap, topics=args.topics, clock_hz=args.clock)
    except (GraphWaitError, NodeProcessError, TimeoutError, ValueError, OSError) as exc:
        print(f"rbot_testing.play {args.bag}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        player.close()
    print(summary, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
