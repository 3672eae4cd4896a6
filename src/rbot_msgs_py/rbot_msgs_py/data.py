"""Where the real scans are: the one lookup the tests, benchmarks, demo and simulator use.

The repository carries the scans in ``data/pcl/`` (PCL test data; see ``data/pcl/README.md`` for each file's
source, licence and SHA-256). They are found, in this order:

1. ``$RBOT_DATA_DIR``, if set: the folder that holds the scan files (e.g. a copy outside the repository);
2. else the repository's ``data/pcl``, found by walking up from this module's source file (an editable pip
   install and colcon's ``--symlink-install`` both keep that file in the repository's ``src/``).

Nothing else is guessed: a file that is not there raises :class:`DataFileNotFoundError`, which names the file,
the place looked at and ``RBOT_DATA_DIR``.

    >>> from rbot_msgs_py.data import data_file
    >>> data_file("bun0.pcd").name
    'bun0.pcd'
"""
from __future__ import annotations

import os
import pathlib
from typing import Optional

__all__ = ["ENV_VAR", "DataFileNotFoundError", "data_dir", "data_file", "repo_root", "repo_relative"]

#: The environment variable that overrides the repository's copy of the scans.
ENV_VAR = "RBOT_DATA_DIR"
#: The scans' folder inside the repository, and the file that marks it (so no other ``data/pcl`` is taken).
REPO_DATA = pathlib.Path("data") / "pcl"
_MARKER = "SHA256SUMS"


class DataFileNotFoundError(FileNotFoundError):
    """A data file (or the data folder) is in none of the places looked at; the message lists them."""

    def __init__(self, what: str, looked: list[str]) -> None:
        self.what, self.looked = what, looked
        places = "; ".join(looked) if looked else "nowhere"
        super().__init__(f"{what} not found (looked in: {places}). Set {ENV_VAR} to the folder that holds the "
                         "scans, or run from a clone of the repository, which carries them in data/pcl/.")


def repo_root() -> Optional[pathlib.Path]:
    """The repository this module's source file sits in (the first ancestor holding ``data/pcl/SHA256SUMS``),
    or None when the package is installed outside a clone."""
    here = pathlib.Path(__file__).resolve()
    for parent in here.parents:
        if (parent / REPO_DATA / _MARKER).is_file():
            return parent
    return None


def _where() -> tuple[pathlib.Path, str]:
    """The folder to read from, and how it was chosen (for the error message)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return pathlib.Path(env).expanduser(), f"${ENV_VAR}={env}"
    root = repo_root()
    if root is None:
        here = pathlib.Path(__file__).resolve().parent
        raise DataFileNotFoundError("the data folder", [f"${ENV_VAR} (not set)",
                                                        f"the repository's data/pcl (no clone above {here})"])
    return root / REPO_DATA, f"the repository's copy ({root / REPO_DATA}; ${ENV_VAR} not set)"


def data_dir() -> pathlib.Path:
    """The folder of the real scans: ``$RBOT_DATA_DIR`` if set, else the repository's ``data/pcl``.

    Raises :class:`DataFileNotFoundError` if ``$RBOT_DATA_DIR`` names no folder, or it is unset and this module
    is not inside a clone.
    """
    folder, how = _where()
    if not folder.is_dir():
        raise DataFileNotFoundError("the data folder", [how])
    return folder


def data_file(name: str) -> pathlib.Path:
    """The path of the scan ``name`` (a file name such as ``"bun0.pcd"``, or a path relative to the data folder).

    Raises :class:`DataFileNotFoundError` naming the file and the place looked at when it is not there.
    """
    folder, how = _where()
    path = folder / name
    if not path.is_file():
        raise DataFileNotFoundError(repr(str(name)), [how])
    return path


def repo_relative(path: os.PathLike | str) -> str:
    """``path`` as a string relative to the repository when it lies inside it, else just its file name.

    For records that are committed or shared (ground-truth files), so that they never name a machine's paths.
    """
    p = pathlib.Path(path).resolve()
    root = repo_root()
    if root is not None:
        try:
            return p.relative_to(root).as_posix()
        except ValueError:
            pass
    return p.name
