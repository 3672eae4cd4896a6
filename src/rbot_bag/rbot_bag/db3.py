"""Reading one rosbag2 ``.db3`` (sqlite3) file through rosbags' storage reader, into the index of :mod:`mcap_scan`.

``.db3`` was the default storage before Iron. rosbags reads the topics table (with each type's definition
and hash where the file has them) and the messages; the payloads are copied into one buffer, so the rest of
rbot-bag sees the same ``(log_time, channel_key, publish_time, source, offset, length, sequence)`` entries
as for mcap. sqlite3 bags have no publish time or sequence number: the publish time is the log time and
the sequence is the message's position on its topic (1, 2, ...).
"""

from __future__ import annotations

import pathlib
from typing import Any

from rbot_bag.mcap_scan import Scan


def scan_db3(path: pathlib.Path, layout: Any, sources: list, file_key: int) -> Scan:
    """Index a ``.db3`` file; a file rosbags cannot open gives an empty scan with ``stop_reason`` set."""
    from rosbags.rosbag2.metadata import dump_qos_v9
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    scan = Scan(sources, file_key)
    reader = Sqlite3Reader(path)
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags/apsw raise several types for a bad database
        scan.stop_reason = f"rosbags cannot open {path.name} ({type(exc).__name__}: {exc})"
        return scan
    payload = bytearray()
    src = len(sources)
    sources.append(payload)
    try:
        sequences: dict[int, int] = {}
        for conn in reader.connections:
            sid = len(scan.schemas) + 1
            msgdef = conn.msgdef.data if conn.msgdef is not None else ""
            scan.schemas[sid] = (conn.msgtype, "ros2msg", msgdef.encode())
            qos = dump_qos_v9(conn.ext.offered_qos_profiles) if conn.ext.offered_qos_profiles else []
            import yaml

            meta = {"offered_qos_profiles": yaml.safe_dump(qos) if qos else "", "topic_type_hash": conn.digest or ""}
            scan.channels[conn.id] = (conn.topic, sid, conn.ext.serialization_format, meta)
            scan.counts[conn.id] = 0
        for conn, timestamp, data in reader.messages(reader.connections):
            seq = sequences[conn.id] = sequences.get(conn.id, 0) + 1
            scan.counts[conn.id] += 1
            scan.entries.append((timestamp, file_key | conn.id, timestamp, src, len(payload), len(data), seq))
            payload += data
        scan.footer = True
    except Exception as exc:  # noqa: BLE001 - a damaged database fails part-way: keep what was read
        scan.stop_reason = f"rosbags stopped reading {path.name} ({type(exc).__name__}: {exc})"
    finally:
        sources[src] = bytes(payload)
        reader.close()
    scan.used = path.stat().st_size
    return scan
