"""Which files make up a bag, in which order, and what its ``metadata.yaml`` says (read defensively).

A bag is a directory (rosbag2 layout: ``metadata.yaml`` plus one or more storage files) or one bare storage
file. With metadata, the files are ``relative_file_paths`` in that order; without it, every ``.mcap``,
``.mcap.zstd`` and ``.db3`` in natural name order (``bag_2`` before ``bag_10``), which is the order rosbag2
names its splits in. A file the metadata names but that is missing is reported; a storage file the metadata
does not name is read too, and reported.

Nothing here blocks or follows a hostile path: only regular files are opened (a FIFO named ``metadata.yaml``
or ``bag_0.mcap`` is reported, never opened), metadata larger than :data:`MAX_METADATA_BYTES` is refused, and
file names that leave the bag directory are ignored with a note.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import stat
from typing import Any

import yaml

MAX_METADATA_BYTES = 16 * 2**20
STORAGE_SUFFIXES = (".mcap", ".mcap.zstd", ".db3", ".db3.zstd")


class BagError(ValueError):
    """A bag directory or file that cannot be read at all (not merely truncated or damaged)."""


@dataclasses.dataclass(frozen=True)
class BagLayout:
    """The resolved bag: ``files`` in read order; ``metadata`` is ``rosbag2_bagfile_information`` or None."""

    path: pathlib.Path
    files: tuple[pathlib.Path, ...]
    metadata: dict[str, Any] | None
    metadata_problem: str
    notes: tuple[str, ...]

    @property
    def topics_metadata(self) -> dict[str, dict[str, Any]]:
        """``{topic: topics_with_message_count entry}`` from the metadata ({} without one)."""
        out = {}
        for item in (self.metadata or {}).get("topics_with_message_count") or []:
            try:
                out[str(item["topic_metadata"]["name"])] = item
            except (KeyError, TypeError):
                continue
        return out

    @property
    def message_compression(self) -> str:
        """The per-message compression format ("zstd") when ``compression_mode: message``, else ""."""
        meta = self.metadata or {}
        if str(meta.get("compression_mode") or "").lower() == "message":
            return str(meta.get("compression_format") or "zstd").lower()
        return ""


def natural_key(name: str) -> list[Any]:
    """Sort key that orders embedded numbers by value: ``bag_2`` < ``bag_10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def is_storage_name(name: str) -> bool:
    return name.endswith(STORAGE_SUFFIXES)


def _is_regular(path: pathlib.Path) -> bool:
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def read_text_safely(path: pathlib.Path, limit: int = MAX_METADATA_BYTES) -> str:
    """The text of a regular file, opened without blocking (a FIFO swapped in after a stat cannot hang us)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise BagError(f"{path} is not a regular file")
        if st.st_size > limit:
            raise BagError(f"{path} is {st.st_size} bytes, more than the {limit} a metadata file may have")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(limit + 1)
    finally:
        os.close(fd)
    return data.decode("utf-8", errors="replace")


def read_metadata(bagdir: pathlib.Path) -> tuple[dict[str, Any] | None, str]:
    """(``rosbag2_bagfile_information``, "") or (None, what is wrong with metadata.yaml)."""
    path = bagdir / "metadata.yaml"
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None, "missing (the recorder did not close the bag)"
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror})"
    if stat.S_ISLNK(mode) and not _is_regular(path) or not stat.S_ISLNK(mode) and not stat.S_ISREG(mode):
        return None, "not a regular file (a FIFO, a device or a directory), not read"
    try:
        data = yaml.safe_load(read_text_safely(path))
        info = data["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError(f"rosbag2_bagfile_information is a {type(info).__name__}")
        if not isinstance(info.get("topics_with_message_count", []), list):
            raise TypeError("topics_with_message_count is not a list")
    except Exception as exc:  # noqa: BLE001 - any defect means "unusable"; we say so and use the storage files
        text = str(exc).splitlines()[0][:200] if str(exc) else ""
        return None, f"unreadable or partial ({type(exc).__name__}: {text})"
    return info, ""


def _listed_files(bagdir: pathlib.Path, info: dict[str, Any], notes: list[str]) -> list[pathlib.Path]:
    names = info.get("relative_file_paths") or [f.get("path") for f in info.get("files") or [] if isinstance(f, dict)]
    if not isinstance(names, list):
        notes.append("metadata.yaml: relative_file_paths is not a list; ignored")
        return []
    out = []
    for name in names:
        if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
            notes.append(f"metadata.yaml: file name {name!r} is not a file in the bag directory; ignored")
            continue
        path = bagdir / name
        if _is_regular(path):
            out.append(path)
        elif os.path.lexists(path):
            notes.append(f"metadata.yaml names {name}, which is not a regular file; not read")
        else:
            notes.append(f"metadata.yaml names {name}, which is missing")
    return out


def resolve(path: pathlib.Path | str) -> BagLayout:
    """The files and metadata of the bag at ``path`` (a bag directory or one storage file)."""
    path = pathlib.Path(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise BagError(f"no bag at {path} ({exc.strerror})") from None
    if stat.S_ISREG(mode):
        if not is_storage_name(path.name):
            raise BagError(f"{path} is not a bag file (expected one of {', '.join(STORAGE_SUFFIXES)})")
        return BagLayout(path.parent, (path,), None, "", ())
    if not stat.S_ISDIR(mode):
        raise BagError(f"{path} is neither a bag directory nor a regular file")
    info, problem = read_metadata(path)
    notes: list[str] = []
    try:
        present = sorted((p for p in path.iterdir() if is_storage_name(p.name)), key=lambda p: natural_key(p.name))
    except OSError as exc:
        raise BagError(f"cannot list {path} ({exc.strerror})") from None
    for p in present:
        if not _is_regular(p):
            notes.append(f"{p.name} is not a regular file; not read")
    present = [p for p in present if _is_regular(p)]
    files = _listed_files(path, info, notes) if info is not None else []
    if info is not None:
        for extra in (p for p in present if p not in files):
            notes.append(f"{extra.name} is not listed in metadata.yaml; read it too")
            files.append(extra)
    else:
        files = present
    if not files:
        raise BagError(f"no readable .mcap or .db3 file in {path}" + (f" ({'; '.join(notes)})" if notes else ""))
    return BagLayout(path, tuple(files), info, problem, tuple(notes))
