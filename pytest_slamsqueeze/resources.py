"""Where the plugin's non-Python parts are, in a checkout and in an installed wheel alike.

The C++ runner contract (``native/``), the Containerfiles (``containers/``)
and the paper's suites (``suites/``) sit at the top of a checkout, beside
the package; the wheel carries them inside it (``pytest_slamsqueeze/native``
...), since an installed package has no checkout beside it. Code that needs
one asks here instead of counting parent folders, so a ``pip install .``
finds the same files an editable install does.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE = Path(__file__).resolve().parent


def _data(name: str) -> Path:
    inside = PACKAGE / name  # the wheel's layout
    return inside if inside.is_dir() else PACKAGE.parent / name  # a checkout's


def checkout() -> Path | None:
    """The source checkout this package runs from (an editable install), or None when installed from a wheel."""
    top = PACKAGE.parent
    return top if (top / "pyproject.toml").is_file() and (top / "native").is_dir() else None


NATIVE = _data("native")
CONTAINERS = _data("containers")
SUITES = _data("suites")


def systems_dir() -> Path:
    """The bundled systems' package folder (``systems/`` in a checkout, mapped to ``pytest_slamsqueeze.systems``)."""
    import pytest_slamsqueeze.systems as systems

    return Path(systems.__file__).resolve().parent


def label(path: Path) -> str:
    """A file's name independent of where the package is installed, for cache keys.

    ``native/slamsqueeze_runner.hpp`` or ``systems/openvins/runner/...``, the
    same in a checkout and in site-packages, so one cache serves both.
    """
    path = path.resolve()
    for root, name in ((NATIVE, "native"), (systems_dir(), "systems"), (CONTAINERS, "containers")):
        if path.is_relative_to(root):
            return f"{name}/{path.relative_to(root).as_posix()}"
    return str(path)
