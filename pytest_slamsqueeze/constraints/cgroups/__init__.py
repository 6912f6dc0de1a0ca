"""Control groups for runs and workloads: one interface over cgroup v1 and v2.

``fs`` holds the filesystem access, the parsed readings and the processes and
directories of a tree; ``tree`` the groups (v1 and v2) and the backend they
belong to; ``backends`` finding v1 or v2 on this host; ``sessions`` the
per-pytest-process trees and the reaping of dead sessions' trees. Callers
import them all from here.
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
from pytest_slamsqueeze.constraints.cgroups.backends import (
    V1Backend,
    V2Backend,
    detect,
    stale_reader,
)
from pytest_slamsqueeze.constraints.cgroups.fs import (
    CgroupError,
    CgroupFS,
    CgroupUnavailable,
    IoBytes,
    OomCounts,
    SamplingFS,
    Throttling,
    kill_tree,
    parse_blkio_service_bytes,
    parse_flat_keyed,
    parse_io_stat,
)
from pytest_slamsqueeze.constraints.cgroups.tree import (
    Backend,
    DEFAULT_ROOT,
    Group,
    UNIFIED,
    V1Group,
    V1_UNLIMITED,
    V2Group,
)

__all__ = [
    "DEFAULT_ROOT", "UNIFIED", "V1_UNLIMITED", "Backend", "CgroupError", "CgroupFS", "CgroupUnavailable", "Group", "IoBytes", "OomCounts",
    "SamplingFS", "Session", "Throttling", "V1Backend", "V1Group", "V2Backend", "V2Group", "cleanup_main", "detect",
    "kill_tree", "parse_blkio_service_bytes", "parse_flat_keyed", "parse_io_stat", "proc_starttime",
    "remove_stale", "session_id_for", "session_owner_alive", "stale_reader", "stale_sessions",
]
