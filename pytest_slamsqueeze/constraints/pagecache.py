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
from typing import Callable, Iterable

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_libc.mmap.restype = ctypes.c_void_p
_libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
_libc.munmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
_libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p]
_MAP_FAILED = ctypes.c_void_p(-1).value
_PAGE = mmap.PAGESIZE


def _resident(fd: int) -> int:
    size = os.fstat(fd).st_size
    if size == 0:
        return 0
    addr = _libc.mmap(None, size, mmap.PROT_READ, mmap.MAP_SHARED, fd, 0)
    if addr in (None, _MAP_FAILED):
        return 0
    try:
        vec = ctypes.create_string_buffer((size + _PAGE - 1) // _PAGE)
        if _libc.mincore(addr, size, vec) != 0:
            return 0
        return min(size, sum(b & 1 for b in vec.raw) * _PAGE)
    finally:
        _libc.munmap(addr, size)


def _on_file(path: str | os.PathLike[str], fn: Callable[[int], int]) -> int:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return 0
    try:
        return fn(fd)
    finally:
        os.close(fd)


def resident_bytes(path: str | os.PathLike[str]) -> int:
    """Bytes of the file now in the page cache (0 for an empty or unreadable file)."""
    return _on_file(path, _resident)


def _advise_out(fd: int) -> int:
    """Advise the kernel to drop the file's pages; returns the bytes still resident."""
    try:
        os.fdatasync(fd)  # dirty pages cannot be dropped: freshly written data would stay cached
    except OSError:
        pass
    os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    return _resident(fd)


def evict(paths: Iterable[str | os.PathLike[str]], tries: int = 5, pause_s: float = 0.05) -> int:
    """Drop the files from the page cache; returns the bytes still resident after ``tries`` rounds."""
    pending = {Path(p): 0 for p in paths}
    for attempt in range(tries):
        if attempt:
            time.sleep(pause_s * attempt)
        pending = {p: left for p in pending if (left := _on_file(p, _advise_out)) > 0}
        if not pending:
            return 0
    return sum(pending.values())
