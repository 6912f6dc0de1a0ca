"""Page-cache eviction is verified, not assumed: a read cap is only measured on disk reads."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pytest_slamsqueeze.constraints import caps, pagecache

MIB = 1 << 20


@pytest.fixture(autouse=True)
def _on_disk(tmp_path: Path) -> None:
    fstype = caps.mount_source(str(tmp_path))[1]
    if fstype in ("tmpfs", "ramfs"):
        pytest.skip(f"{tmp_path} is on {fstype}: its pages are the file and cannot be evicted")


def test_written_file_is_resident_then_evicted(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(os.urandom(8 * MIB))  # dirty: only dropped after the data reaches the disk
    path.read_bytes()
    assert pagecache.resident_bytes(path) >= 7 * MIB
    assert pagecache.evict([path]) == 0
    assert pagecache.resident_bytes(path) == 0
    path.read_bytes()
    assert pagecache.resident_bytes(path) == 8 * MIB


def test_partial_reads_are_counted_by_page(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(os.urandom(4 * MIB))
    assert pagecache.evict([path]) == 0
    with open(path, "rb", buffering=0) as f:
        os.posix_fadvise(f.fileno(), 0, 0, os.POSIX_FADV_RANDOM)  # no readahead beyond what is read
        f.read(os.sysconf("SC_PAGE_SIZE") * 3)
    assert 0 < pagecache.resident_bytes(path) < 4 * MIB


def test_missing_and_empty_files_are_not_resident(tmp_path: Path) -> None:
    (tmp_path / "empty").write_bytes(b"")
    assert pagecache.resident_bytes(tmp_path / "missing") == 0
    assert pagecache.resident_bytes(tmp_path / "empty") == 0
    assert pagecache.evict([tmp_path / "missing", tmp_path / "empty"]) == 0
