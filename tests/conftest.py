"""Fixtures the plugin's tests share: a real cgroup backend and a session that must end empty."""

from __future__ import annotations

import os
from typing import Iterator

import pytest

from pytest_slamsqueeze.constraints import cgroups as cg


@pytest.fixture(scope="session")
def backend() -> cg.Backend:
    if os.geteuid() != 0:
        pytest.skip("cgroups need root")
    try:
        return cg.detect()
    except cg.CgroupUnavailable as e:
        pytest.skip(f"no usable cgroups on this host: {e}")


@pytest.fixture
def session(backend: cg.Backend) -> Iterator[cg.Session]:
    """A cgroup session; at the end no group may still hold a process."""
    try:
        s = cg.Session(backend, register_atexit=False)
    except cg.CgroupUnavailable as e:
        pytest.skip(str(e))
    with s:
        yield s
        leftovers = {name: g.pids() for name, g in s.groups.items() if not g.removed and g.pids()}
    assert not leftovers, f"processes left in groups: {leftovers}"
