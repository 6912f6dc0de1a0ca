"""What every cap is: apply, change, remove and read back one cgroup setting, each write verified."""

from __future__ import annotations

import errno
from abc import ABC, abstractmethod
from typing import Any, Generic, TypeVar

from pytest_slamsqueeze.constraints.cgroups import CgroupUnavailable, Group

PERIOD_US = 100_000
MIN_QUOTA_US = 1_000  # the kernel refuses smaller cfs quotas
MIB = 1024 * 1024

T = TypeVar("T")


class CapNotApplied(RuntimeError):
    """The cgroup file does not hold the cap we wrote; the run would be invalid."""


class CapUnavailable(CgroupUnavailable):
    """This host cannot enforce the cap; the message says what is missing."""


class Cap(ABC, Generic[T]):
    """One cgroup cap; subclasses say which files hold it in v1 and v2."""

    name: str
    unit: str
    controller: str  # the controller it needs (v1 hierarchy or v2 controller name)

    def apply(self, group: Group, value: T) -> None:
        value = self.validate(value)
        self._require(group)
        self._guard(group, lambda: self._write(group, value), value)
        self._verify(group, value)

    def change(self, group: Group, value: T) -> None:
        """Change the cap of a running group in place; processes keep running."""
        self.apply(group, value)

    def remove(self, group: Group) -> None:
        self._require(group)
        self._guard(group, lambda: self._write(group, None), None)
        self._verify(group, None)

    @abstractmethod
    def read_back(self, group: Group) -> T | None: ...

    @abstractmethod
    def validate(self, value: Any) -> T: ...

    @abstractmethod
    def _write(self, group: Group, value: T | None) -> None:
        """Write ``value`` (None: unlimited) to the version's files."""

    @abstractmethod
    def _matches(self, group: Group, wanted: T | None, got: T | None) -> bool: ...

    @abstractmethod
    def _raw(self, group: Group) -> str:
        """The files' contents, for error messages."""

    def describe(self, value: T | None) -> str:
        return "unlimited" if value is None else f"{value:g} {self.unit}"

    def _require(self, group: Group) -> None:
        try:
            group.dir(self.controller)
        except CgroupUnavailable as e:
            raise CapUnavailable(f"{self.name} cap unavailable: {e}") from e

    def _guard(self, group: Group, action: Any, value: T | None) -> None:
        try:
            action()
        except OSError as e:
            if e.errno in (errno.EACCES, errno.EPERM):
                raise CapUnavailable(f"{self.name} cap unavailable: permission denied writing "
                                     f"{e.filename or 'cgroup files'} (needs root)") from e
            if e.errno == errno.EROFS:
                raise CapUnavailable(f"{self.name} cap unavailable: cgroupfs is read-only") from e
            if e.errno == errno.ENOENT:
                raise CapUnavailable(f"{self.name} cap unavailable: the kernel has no "
                                     f"{e.filename or 'such file'}") from e
            raise CapNotApplied(f"{self.name} cap {self.describe(value)} not applied: the kernel refused "
                                f"it ({e.strerror or e}); {self._raw(group)}") from e

    def _verify(self, group: Group, wanted: T | None) -> None:
        got = self.read_back(group)
        if not self._matches(group, wanted, got):
            raise CapNotApplied(f"{self.name} cap {self.describe(wanted)} not applied: "
                                f"{self._raw(group)} (reads as {self.describe(got)})")


def read_opt(group: Group, controller: str, name: str) -> str | None:
    return group.read(controller, name).strip() if group.exists(controller, name) else None
