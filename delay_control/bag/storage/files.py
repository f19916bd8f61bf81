"""Finding a bag's files and opening each the way it can be read (indexed, else streamed).

Accepted: a rosbag2 directory with ``metadata.yaml`` (its ``relative_file_paths`` name the files), one
without it (a killed recorder: its ``*.mcap`` files in split order), or a single ``.mcap`` file.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import NotABagError, UnsupportedBagError
from .chunks import MAGIC
from .indexed import IndexedMcap
from .metadata import read_metadata_file
from .streamed import StreamedMcap

if TYPE_CHECKING:
    import os

    from .mcap_file import McapFile


def open_mcap(path: str | os.PathLike[str], *, force_scan: bool = False, validate_crcs: bool = False) -> McapFile:
    """Read one MCAP file's structure (not its messages): through its summary if it has a usable one.

    Args:
        path: MCAP file.
        force_scan: Ignore the summary and walk the data section.
        validate_crcs: Check chunk CRCs when reading a complete file too (a
            streaming scan always checks them: they find where damage starts).

    Raises:
        NotABagError: Not an MCAP file.
    """
    path = Path(path)
    with path.open('rb') as f:
        magic = f.read(8)
        if magic != MAGIC:
            if not MAGIC.startswith(magic):
                msg = f'{path} is not an MCAP file (bad magic)'
                raise NotABagError(msg)
            return StreamedMcap(path, validate_crcs=validate_crcs).cut_in_magic()
        if not force_scan:
            indexed = IndexedMcap(path, validate_crcs=validate_crcs)
            if indexed.read(f):
                return indexed
        streamed = StreamedMcap(path, validate_crcs=validate_crcs)
        streamed.read(f)
        return streamed


def _split_key(path: Path) -> tuple[str, int]:
    match = re.search(r'_(\d+)\.mcap$', path.name)
    return (path.name[: match.start()] if match else path.stem, int(match.group(1)) if match else -1)


def bag_files(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """Resolve a bag path to ``(bag path, mcap files, metadata.yaml mapping or None)``.

    Raises:
        NotABagError: Nothing bag-like at ``path``.
        UnsupportedBagError: A sqlite3 bag, or rosbag2 file compression.
    """
    p = Path(path)
    if not p.exists():
        msg = f'{p} does not exist'
        raise NotABagError(msg)
    if p.is_file() and p.name == 'metadata.yaml':
        p = p.parent
    if p.is_file():
        if p.suffix == '.db3':
            msg = f'{p} is a sqlite3 bag; only mcap is supported (try `ros2 bag convert`)'
            raise UnsupportedBagError(msg)
        return p, [p], None
    meta = read_metadata_file(p)
    if meta is not None:
        files = [p / Path(str(x)).name for x in meta.get('relative_file_paths') or []]
        if missing := [f.name for f in files if not f.is_file()]:
            msg = f'bag {p}: metadata.yaml lists files that are missing: {", ".join(missing)}'
            raise NotABagError(msg)
        if files:
            return p, files, meta
    files = sorted(p.glob('*.mcap'), key=_split_key)
    if not files:
        if any(p.glob('*.db3')):
            msg = f'{p} is a sqlite3 bag; only mcap is supported (try `ros2 bag convert`)'
            raise UnsupportedBagError(msg)
        msg = f'{p} is not a bag: no metadata.yaml and no .mcap file in it'
        raise NotABagError(msg)
    return p, files, meta


def open_files(
    path: str | os.PathLike[str], *, force_scan: bool = False, validate_crcs: bool = False
) -> tuple[Path, list[McapFile], dict[str, Any] | None]:
    """:func:`bag_files`, each file opened with :func:`open_mcap`."""
    root, paths, meta = bag_files(path)
    return root, [open_mcap(p, force_scan=force_scan, validate_crcs=validate_crcs) for p in paths], meta
