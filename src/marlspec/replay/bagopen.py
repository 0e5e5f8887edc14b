"""How a path on disk becomes a :class:`~marlspec.replay.bag.Bag`: the storage, the metadata,
the scan for the mcap shapes rosbags misreads (:mod:`~marlspec.replay.mcapshape`), and the
salvage of a cut bag (:mod:`~marlspec.replay.salvage`).

A path that is not a bag at all (missing, a FIFO, another suffix, a Git LFS pointer, a lone mcap
of another profile, a directory without storage files) is a
:class:`~marlspec.replay.ReplayError`; a bag that rosbags cannot open is BAG-1 (raised as
:class:`~marlspec.errors.ContractViolation`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._deps import require_rosbags
from .bag import Bag, Storage, _one_line, bag_violation
from .errors import ReplayError, missing_path
from .mcapshape import mcap_shape
from .salvage import (
    CorruptMcap,
    SalvagedReader,
    bag_metadata,
    listed_files,
    mcap_files,
    salvage_mcap,
)
from .storage_read import FilesReader, storage_files
from .typedefs import TypeChoice

if TYPE_CHECKING:
    from rosbags.rosbag2 import Reader

__all__ = ["open_bag"]

_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


def _storage_of(path: Path) -> Storage:
    if path.is_file():
        return Storage(_SUFFIXES[path.suffix.lower()])
    for suffix, storage in _SUFFIXES.items():
        # a file-compressed bag holds NAME.mcap.zstd (or NAME.db3.zstd)
        if any(path.glob(f"*{suffix}")) or any(path.glob(f"*{suffix}.zstd")):
            return Storage(storage)
    return Storage.SQLITE3


def _listing_error(path: Path) -> str | None:
    """Why the storage files ``metadata.yaml`` lists cannot be the bag's: a file listed twice
    (rosbags would read it, and replay its messages, twice; the counts can be doubled to
    match), or one that is not a regular file (a FIFO would block the reader forever)."""
    seen: dict[Path, str] = {}
    for name in listed_files(path):
        file = path / name
        if file.exists() and not file.is_file():
            return (
                f"{file} is not a regular file (a FIFO, a device or a directory): a storage "
                "file is read by seeking in it"
            )
        key = file.resolve() if file.exists() else file
        if key in seen:
            twice = name if seen[key] == name else f"{seen[key]} and {name} (the same file)"
            return (
                f"metadata.yaml lists the storage file {twice} more than once: its messages "
                "would replay once per listing; the metadata does not describe the storage"
            )
        seen[key] = name
    return None


class _NoStorage:
    """A storage plugin that opens nothing: rosbags then checks ``metadata.yaml`` alone."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.connections: list[Any] = []

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None


def _metadata_error(path: Path) -> str | None:
    """What rosbags refuses in the ``metadata.yaml`` of the directory ``path`` itself (not in
    its storage files): a YAML error, an unknown version, a missing key, a listed file that is
    missing. ``None`` when it accepts it, or there is none."""
    if not (path / "metadata.yaml").is_file():
        return None
    from rosbags.rosbag2.reader import DirectoryReader

    reader = DirectoryReader(path)
    plugins: dict[str, Any] = dict.fromkeys(DirectoryReader.STORAGE_PLUGINS, _NoStorage)
    reader.STORAGE_PLUGINS = plugins  # on this reader only
    try:
        reader.open()
    except Exception as err:  # rosbags raises several kinds for a bad metadata.yaml
        return _one_line(err)
    reader.close()
    return None


def open_bag(
    path: str | Path, typestore: str = "ros2_jazzy", types: TypeChoice | None = None
) -> Bag:
    """Open the bag at ``path`` (a rosbag2 directory, or a single ``.mcap`` or ``.db3`` file);
    ``types`` names definitions that override the bag's (BAG-11).

    Raises:
        ReplayError: the path does not exist or is not a bag; rosbags is not installed.
        ContractViolation: BAG-1 when it is a bag that rosbags cannot open.
    """
    require_rosbags()
    from rosbags.rosbag2 import Reader

    bag_path = Path(path)
    if not bag_path.exists():
        raise missing_path(bag_path)
    if not bag_path.is_dir() and not bag_path.is_file():  # opening a FIFO would block
        raise ReplayError(
            f"{bag_path}: not a regular file or a directory (a FIFO or a device cannot be a "
            "bag: its storage is read by seeking in it)"
        )
    if bag_path.is_file() and bag_path.suffix.lower() not in _SUFFIXES:
        raise ReplayError(
            f"{bag_path}: not a rosbag2 bag (expected a bag directory, or a .mcap or .db3 file)"
        )
    if bag_path.is_file() and _lfs_pointer(bag_path):
        raise ReplayError(
            f"{bag_path}: not a rosbag2 bag but a Git LFS pointer to one (fetch it: git lfs pull)"
        )
    meta = bag_path / "metadata.yaml"
    if bag_path.is_dir() and os.path.lexists(meta) and not meta.is_file():
        # a FIFO, a directory, a dangling or looping link: metadata that cannot be read is
        # not "no metadata" (BAG-10)
        raise bag_violation(f"{meta} is not a regular file (or a link to one)")
    if bag_path.is_dir() and not meta.is_file():
        return _without_metadata(bag_path, typestore, types)
    if bag_path.is_dir() and (listing := _listing_error(bag_path)) is not None:
        raise bag_violation(f"cannot open {bag_path} as a rosbag2 bag: {listing}")
    opened: Reader | SalvagedReader | None = _scanned(bag_path)
    if opened is None:
        try:
            opened = Reader(bag_path)
            opened.open()
        except Exception as err:
            failed = f"cannot open {bag_path} as a rosbag2 bag: {_one_line(err)}"
            opened = _salvage(bag_path, failed)
    try:
        return Bag(bag_path, opened, _storage_of(bag_path), typestore, types)
    except BaseException:
        opened.close()
        raise


def _without_metadata(path: Path, typestore: str, types: TypeChoice | None) -> Bag:
    """A directory of storage files without metadata.yaml (BAG-10 when replayed).

    Raises:
        ReplayError: the directory holds no storage file.
        ContractViolation: BAG-1 when one of its files cannot be opened.
    """
    files = storage_files(path)
    if not files:
        raise ReplayError(
            f"{path}: not a rosbag2 bag (the directory has no metadata.yaml and no .mcap or "
            ".db3 file)"
        )
    reader: FilesReader | SalvagedReader | None = _scanned(path)
    if reader is None:
        try:
            reader = FilesReader(path, files)
        except Exception as err:
            reader = _salvage(path, f"cannot open {path} file by file: {_one_line(err)}")
    try:
        return Bag(path, reader, _storage_of(path), typestore, types)
    except BaseException:
        reader.close()
        raise


def _scanned(path: Path) -> SalvagedReader | None:
    """The mcap bag at ``path`` read by a scan of its data section, when rosbags would misread
    one of its complete files through its summary (:mod:`~marlspec.replay.mcapshape`: no index,
    no message index, channels or schemas not repeated, a schema encoding rosbags does not
    know); ``None`` when rosbags reads every file (or the bag is not plain mcap).

    Raises:
        ReplayError: a lone mcap file whose profile is not ``ros2`` (not a rosbag2 bag).
        ContractViolation: BAG-1 for a file whose summary fails its CRC, a record that is
            wrong (a chunk's CRC, ...), or a ``metadata.yaml`` rosbags refuses.
    """
    listed = listed_files(path)
    if _compressed(path) or any(not n.lower().endswith(".mcap") for n in listed):
        return None  # rosbags decompresses a file-compressed bag itself
    files = mcap_files(path) if path.is_file() or _storage_of(path) is Storage.MCAP else []
    reasons = []
    for file in files:
        try:
            shape = mcap_shape(file)
        except OSError as err:
            raise bag_violation(f"reading {file} failed: {_one_line(err)}") from err
        if path.is_file() and shape.profile is not None and shape.profile != "ros2":
            raise ReplayError(
                f"{path}: not a rosbag2 bag (its mcap profile is {shape.profile!r}, not 'ros2')"
            )
        if shape.scan is not None:
            if shape.summary_crc_fails:
                raise bag_violation(
                    f"{file.name}: the summary section fails its CRC check (it was altered "
                    "after it was written)"
                )
            reasons.append(f"{file.name}: {shape.scan}")
    if not reasons:
        return None
    if (problem := _metadata_error(path)) is not None:
        raise bag_violation(f"cannot open {path} as a rosbag2 bag: {problem}")
    try:
        scanned = SalvagedReader(path, files, "; ".join(reasons))
    except CorruptMcap as err:
        raise bag_violation(f"reading {path} by a scan of its data failed: {err}") from err
    if scanned.damage:
        raise bag_violation(
            f"reading {path} by a scan of its data failed: "
            + "; ".join(d.describe() for d in scanned.damage)
            + " (the footer is intact, so the file is not cut: a record's length is wrong)"
        )
    return scanned


def _lfs_pointer(path: Path) -> bool:
    """Whether the file is a Git LFS pointer (a repository's bag not fetched)."""
    try:
        with path.open("rb") as file:
            return file.read(40).startswith(b"version https://git-lfs.github.com/spec/")
    except OSError:
        return False  # rosbags reports what cannot be read


def _compressed(path: Path) -> bool:
    """Whether the bag directory's metadata.yaml gives a compression mode."""
    return bool(bag_metadata(path).get("compression_mode"))


def _salvage(path: Path, failed: str) -> SalvagedReader:
    """The intact chunks of an mcap bag that rosbags cannot open because it is cut short.

    Raises:
        ContractViolation: BAG-1 (``failed``) when it is not a cut mcap bag, or nothing of it is
            intact; BAG-1 naming the corruption when a complete record of it is wrong.
    """
    try:
        salvaged = salvage_mcap(path)
    except CorruptMcap as err:
        raise bag_violation(f"{failed}; scanning its data: {err}") from err
    except Exception:  # the scan meets what the reader met: report the reader's error
        raise bag_violation(failed) from None
    if salvaged is None or not salvaged.damage:
        raise bag_violation(failed)
    if _metadata_error(path) is not None:
        # rosbags failed on metadata.yaml, not (only) on the cut file: damage must not hide
        # that, nor turn a bag that fails into a warning
        raise bag_violation(failed)
    if not any(c.msgcount for c in salvaged.connections):
        raise bag_violation(f"{failed}; no chunk of it is intact ({salvaged.loss(())})")
    return salvaged
