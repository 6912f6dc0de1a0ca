"""Evicting files from the page cache, and checking that it worked.

A disk read cap only slows reads that reach the disk; a frame read by an earlier
run comes from memory otherwise. ``POSIX_FADV_DONTNEED`` is advice: pages still
sitting in another CPU's LRU batch, or under writeback, survive it. So eviction
is verified with ``mincore(2)`` and retried, and the caller learns how much
stayed resident instead of measuring the page cache and calling it a disk.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import mmap
import os
import time
from pathlib import Path
from typing import Iterable

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_libc.mmap.restype = ctypes.c_void_p
_libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
_libc.munmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
_libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p]
_MAP_FAILED = ctypes.c_void_p(-1).value
_PAGE = mmap.PAGESIZE


def resident_bytes(path: str | os.PathLike[str]) -> int:
    """Bytes of the file now in the page cache (0 for an empty or unreadable file)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return 0
    try:
        size = os.fstat(fd).st_size
        if size == 0:
            return 0
        addr = _libc.mmap(None, size, mmap.PROT_READ, mmap.MAP_SHARED, fd, 0)
        if addr in (None, _MAP_FAILED):
            return 0
        try:
            pages = (size + _PAGE - 1) // _PAGE
            vec = ctypes.create_string_buffer(pages)
            if _libc.mincore(addr, size, vec) != 0:
                return 0
            return min(size, sum(b & 1 for b in vec.raw) * _PAGE)
        finally:
            _libc.munmap(addr, size)
    finally:
        os.close(fd)


def _advise_out(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        try:
            os.fdatasync(fd)  # dirty pages cannot be dropped: freshly written data would stay cached
        except OSError:
            pass
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)


def evict(paths: Iterable[str | os.PathLike[str]], tries: int = 5, pause_s: float = 0.05) -> int:
    """Drop the files from the page cache; returns the bytes still resident after ``tries`` rounds."""
    pending = [Path(p) for p in paths]
    for attempt in range(tries):
        for path in pending:
            _advise_out(path)
        pending = [p for p in pending if resident_bytes(p) > 0]
        if not pending:
            return 0
        time.sleep(pause_s * (attempt + 1))
    return sum(resident_bytes(p) for p in pending)
