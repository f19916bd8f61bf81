"""Fast DDS shared-memory files of a run's processes, removed once their owners are dead (no rclpy).

Fast DDS 2.14 (these wheels) keeps in ``/dev/shm``, per participant, ``fastrtps_<16 hex>`` (its
segment, mapped by every participant it sends to) and ``fastrtps_<16 hex>_el`` (a lock file the
owner holds open with ``flock(LOCK_EX)`` while alive); per port, ``fastrtps_port<N>`` (mapped by
its listener and by every sender), ``fastrtps_port<N>_el`` (or ``_sl``: held by the listener) and
the named semaphore ``sem.fastrtps_port<N>_mutex``.  A killed process leaves all of them; a port
a killed process had opened stays even after its listener ends cleanly (its reference count sits
in the segment).  ``fastdds shm clean`` removes a segment or port whose lock it can take; this
does the same, but only for the files a run's processes had mapped or open (:func:`held_by`,
while they were alive), and a port only if no live process maps or opens it either: port numbers
are shared by every participant of the machine (``port7000`` and up across domains), and the next
listener of that port reuses the file.  Details: doc/run.md.
"""

from __future__ import annotations

import fcntl
import os
import re
from collections.abc import Iterable
from pathlib import Path

#: Where Fast DDS keeps its shared memory on Linux.
SHM_DIR = Path('/dev/shm')
_NAME = re.compile(r'^(?:sem\.)?(fastrtps_(?:port\d+|[0-9a-f]{16}))(?:_el|_sl|_mutex)?$')


def _names_of(pid: int, shm_dir: Path, skip_fds: frozenset[str] = frozenset()) -> set[str]:
    prefix = f'{shm_dir}/'
    paths: set[str] = set()
    try:
        with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as f:
            for line in f:
                path = line.rstrip('\n').split(maxsplit=5)[5:]
                if path and path[0].startswith(prefix):
                    paths.add(path[0].removesuffix(' (deleted)'))
        for fd in os.listdir(f'/proc/{pid}/fd'):
            if fd in skip_fds:
                continue
            try:
                paths.add(os.readlink(f'/proc/{pid}/fd/{fd}'))
            except OSError:  # closed meanwhile
                pass
    except OSError:  # gone, or another user's
        pass
    return {p[len(prefix):] for p in paths if p.startswith(prefix) and _NAME.match(p[len(prefix):])}


def held_by(pids: Iterable[int], shm_dir: Path = SHM_DIR) -> set[str]:
    """The Fast DDS files in ``shm_dir`` that the processes ``pids`` have mapped or open now."""
    out: set[str] = set()
    for pid in pids:
        out |= _names_of(pid, shm_dir)
    return out


def _in_use(shm_dir: Path, ours: Iterable[int]) -> set[str]:
    """What every live process maps or opens, but for our own lock descriptors ``ours``."""
    me, skip = os.getpid(), frozenset(map(str, ours))
    out: set[str] = set()
    for p in os.listdir('/proc'):
        if p.isdigit():
            out |= _names_of(int(p), shm_dir, skip if int(p) == me else frozenset())
    return out


def _files(base: str) -> list[str]:
    """Every file of one segment or port."""
    mutex = [f'sem.{base}_mutex'] if base.startswith('fastrtps_port') else []
    return [base, *mutex, f'{base}_el', f'{base}_sl']


def _take(path: Path) -> int | None:
    """Hold the lock ``path`` (made if missing, so that no listener takes the port meanwhile); ``None``: held."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        except OSError:
            return None
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def remove_dead(names: Iterable[str], shm_dir: Path = SHM_DIR) -> list[str]:
    """Remove the segments and ports of ``names`` whose owner is dead; the names removed.

    Dead: every lock of it can be taken (its owner's ``flock`` went with the process).  A
    participant's segment goes then (its name is never used again; a live reader keeps its
    mapping); a port only if, besides, no live process maps or opens any of its files.
    """
    bases = sorted({m.group(1) for m in map(_NAME.match, names) if m})
    held: dict[str, list[int]] = {}
    present: dict[str, list[str]] = {}
    try:
        for base in bases:
            present[base] = [f for f in _files(base) if (shm_dir / f).exists()]
            if not present[base]:
                continue
            locks = [f'{base}_el'] + ([f'{base}_sl'] if (shm_dir / f'{base}_sl').exists() else [])
            fds = [_take(shm_dir / f) for f in locks]
            held[base] = [fd for fd in fds if fd is not None]
            if None in fds:  # its owner lives
                del held[base]
        ports = any(b.startswith('fastrtps_port') for b in held)
        busy = _in_use(shm_dir, [fd for fds in held.values() for fd in fds]) if ports else set()
        removed: list[str] = []
        for base in held:
            files = _files(base)
            if base.startswith('fastrtps_port') and busy.intersection(files):
                continue
            for f in files:  # the lock files last: while they exist, no listener takes the port
                try:
                    (shm_dir / f).unlink()
                except OSError:  # gone, or another user's file in the sticky /dev/shm: not ours to remove
                    continue
                if f in present[base]:
                    removed.append(f)
        return removed
    finally:
        for fds in held.values():
            for fd in fds:
                os.close(fd)
