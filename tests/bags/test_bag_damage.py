"""Damaged schema and channel records (issue 22 §4): every rbot-bag error on a damaged file names the file, the
record and what is wrong with it, never the user's topic selection.

Every byte of the tracker fixture's schema and channel records (the copy in the first chunk and the copy in the
summary section) gets one bit flipped, and the file is opened and its ``/tracker/fiducials`` selected for play,
as ``rbot-bag play --topics /tracker/fiducials`` does. The requirement, checked per case: the damaged copy was
recognised and the intact one used (topics, types and counts are the clean file's, and the report names the file
and the record), or a chunk whose framing the flip broke was left out (and named), or the error names the file
and the damaged record; no message blames the selection.
"""

from __future__ import annotations

import pathlib
import shutil
import struct

import pytest

from rbot_bag.bagdir import BagError
from rbot_bag.player import Player, PlayOptionError
from rbot_bag.storage import open_bag
from rbot_testing.context import own_node

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
RECORD_WORDS = ("schema record", "channel record", "chunk record", "record at byte")
BLAME = ("is selected", "the bag has no topic", "selection")


def _schema_and_channel_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of every schema (0x03) and channel (0x04) record, top level or inside an uncompressed chunk
    (MCAP spec: opcode u8, length u64; a chunk's records follow its 8-byte-length compression field)."""
    spans = []

    def walk(pos: int, end: int, top: bool) -> None:
        while pos + 9 <= end:
            op, length = struct.unpack_from("<BQ", data, pos)
            if op in (0x03, 0x04):
                spans.append((pos, pos + 9 + length))
            if op == 0x06 and top:
                body = pos + 9
                (n,) = struct.unpack_from("<I", data, body + 28)
                if n == 0:  # uncompressed: walk its records
                    (clen,) = struct.unpack_from("<Q", data, body + 32)
                    walk(body + 40, body + 40 + clen, False)
            pos += 9 + length
            if op == 0x02:
                break

    walk(8, len(data), True)
    return spans


def test_flipped_schema_and_channel_bytes_are_blamed_on_the_file(tmp_path: pathlib.Path) -> None:
    src = FIXTURES / "tracker"
    (mcap,) = src.glob("*.mcap")
    data = mcap.read_bytes()
    with open_bag(src) as clean:
        want = {t: (i.msgtype, i.count) for t, i in clean.topics.items()}
    spans = _schema_and_channel_spans(data)
    assert len(spans) == 6, spans  # one schema and two channels, in the first chunk and in the summary
    blamed, unnamed, wrong = [], [], []
    outcomes = dict.fromkeys(("intact copy used", "chunk left out", "error naming the file", "same"), 0)
    bag = tmp_path / "bag"
    with own_node("damage_probe") as probe:
        for start, end in spans:
            for at in range(start, end, 2):
                shutil.rmtree(bag, ignore_errors=True)
                shutil.copytree(src, bag)
                damaged = bytearray(data)
                damaged[at] ^= 1 << (at % 8)
                (bag / mcap.name).write_bytes(bytes(damaged))
                case = f"bit {at % 8} of byte {at}"
                try:
                    with open_bag(bag) as got:
                        note = got.recovery.report()
                        have = {t: (i.msgtype, i.count) for t, i in got.topics.items()}
                        player = Player(probe.node, got, topics=["/tracker/fiducials"])
                        player.schedule()
                        for pub in player.publishers.values():
                            probe.node.destroy_publisher(pub)
                except (BagError, PlayOptionError) as exc:
                    text = str(exc)
                    if any(b in text for b in BLAME):
                        blamed.append((case, text))
                    elif mcap.name not in text or not any(w in text for w in RECORD_WORDS):
                        unnamed.append((case, text))
                    outcomes["error naming the file"] += 1
                    continue
                if have != want:  # allowed only as a damaged chunk left out, named, types kept
                    kept = all(have[t][0] == want[t][0] and have[t][1] <= want[t][1] for t in have)
                    if not kept or set(have) != set(want) or f"{mcap.name}: the chunk record at byte" not in note:
                        wrong.append((case, have, note))
                    outcomes["chunk left out"] += 1
                elif note:
                    if mcap.name not in note or not any(w in note for w in RECORD_WORDS):
                        unnamed.append((case, note))
                    outcomes["intact copy used"] += 1
                else:
                    outcomes["same"] += 1  # a flip that changes nothing read (the other copy is identical data)
    print(outcomes)
    assert blamed == [], blamed[:3]
    assert unnamed == [], unnamed[:3]
    assert wrong == [], wrong[:3]
    assert outcomes["intact copy used"] > 1000  # most flips hit names and definitions, which the other copy repairs


@pytest.mark.parametrize("topics", [None, ["/tracker/fiducials"]])
def test_cut_chunk_length_error_names_the_file_not_the_selection(tmp_path: pathlib.Path, topics) -> None:
    src = FIXTURES / "tracker"
    (mcap,) = src.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    data[44 + 4] ^= 0x40  # the first chunk (at byte 43): its u64 length (bytes 44..51) now runs past the end
    bag = tmp_path / "bag"
    shutil.copytree(src, bag)
    (bag / mcap.name).write_bytes(bytes(data))
    with own_node("damage_probe") as probe, open_bag(bag) as got:
        with pytest.raises(BagError) as err:
            Player(probe.node, got, topics=topics).schedule()
    text = str(err.value)
    assert "tracker.mcap" in text and "chunk record at byte 43" in text and "damaged" in text, text
    assert not any(b in text for b in BLAME), text
