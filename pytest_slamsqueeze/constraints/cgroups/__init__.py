"""Control groups for runs and workloads: one interface over cgroup v1 and v2.

``tree`` holds the filesystem access, groups and the v1/v2 backends; ``sessions``
the per-pytest-process trees and the reaping of dead sessions' trees. Callers
import both from here.
"""

from pytest_slamsqueeze.constraints.cgroups.sessions import (
    Session,
    cleanup_main,
    proc_starttime,
    remove_stale,
    session_id_for,
    session_owner_alive,
    stale_sessions,
)
from pytest_slamsqueeze.constraints.cgroups.tree import (
    DEFAULT_ROOT,
    UNIFIED,
    V1_UNLIMITED,
    Backend,
    CgroupError,
    CgroupFS,
    CgroupUnavailable,
    Group,
    IoBytes,
    OomCounts,
    SamplingFS,
    Throttling,
    V1Backend,
    V1Group,
    V2Backend,
    V2Group,
    detect,
    kill_tree,
    parse_blkio_service_bytes,
    parse_flat_keyed,
    parse_io_stat,
)

__all__ = [
    "DEFAULT_ROOT", "UNIFIED", "V1_UNLIMITED", "Backend", "CgroupError", "CgroupFS", "CgroupUnavailable", "Group", "IoBytes", "OomCounts",
    "SamplingFS", "Session", "Throttling", "V1Backend", "V1Group", "V2Backend", "V2Group", "cleanup_main", "detect",
    "kill_tree", "parse_blkio_service_bytes", "parse_flat_keyed", "parse_io_stat", "proc_starttime",
    "remove_stale", "session_id_for", "session_owner_alive", "stale_sessions",
]
