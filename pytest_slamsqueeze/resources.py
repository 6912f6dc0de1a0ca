"""Where the plugin's non-Python parts are, in a checkout and in an installed wheel alike.

The C++ runner contract (``native/``), the Containerfiles (``containers/``)
and the paper's suites (``suites/``) sit at the top of a checkout, beside
the package; the wheel carries them inside it (``pytest_slamsqueeze/native``
...), since an installed package has no checkout beside it. Code that needs
one asks here instead of counting parent folders, so a ``pip install .``
finds the same files an editable install does.
"""

from __future__ import annotations

import argparse
import shutil
import sys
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


def native_main(argv: list[str]) -> int:
    """``slamsqueeze native``: where the C++ runner contract is, for a C++ system's build.

    ``--include-dir`` (the headers), ``--cmake-dir`` (``SlamsqueezeRunnerConfig.cmake``,
    for ``find_package(SlamsqueezeRunner)``), ``--examples-dir`` (the trivial
    system and its CMakeLists.txt); with no option, all three as ``name: path``.
    """
    ap = argparse.ArgumentParser(prog="slamsqueeze native", description=native_main.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--include-dir", action="store_const", const="include", dest="which")
    which.add_argument("--cmake-dir", action="store_const", const="cmake", dest="which")
    which.add_argument("--examples-dir", action="store_const", const="examples", dest="which")
    args = ap.parse_args(argv)
    dirs = {"include": NATIVE, "cmake": NATIVE / "cmake", "examples": NATIVE / "examples"}
    missing = [str(p) for p in dirs.values() if not p.is_dir()]
    if missing:
        print(f"slamsqueeze native: this installation lacks {', '.join(missing)} (a broken install: reinstall "
              "the wheel)", file=sys.stderr)
        return 1
    if args.which:
        print(dirs[args.which])
    else:
        for name, path in dirs.items():
            print(f"{name}: {path}")
    return 0


def suites_main(argv: list[str]) -> int:
    """``slamsqueeze suites``: the paper's suites (E1-E6) of this installation, and how to run them.

    They ship inside the package: ``pytest --pyargs pytest_slamsqueeze.suites.e1_cpu``
    runs E1 from any folder (results under that folder's ``.slamsqueeze/``).
    ``--into DIR`` copies them into a project, to edit or to pin with it.
    """
    ap = argparse.ArgumentParser(prog="slamsqueeze suites", description=suites_main.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--into", type=Path, default=None, help="copy the suites (and their scenarios) into DIR")
    args = ap.parse_args(argv)
    suites = sorted(SUITES.glob("e[0-9]_*.py"))
    if not suites:
        print(f"slamsqueeze suites: no suites in {SUITES} (a broken install: reinstall the wheel)", file=sys.stderr)
        return 1
    if args.into is None:
        for path in suites:
            print(f"pytest --pyargs pytest_slamsqueeze.suites.{path.stem}    # {path}")
        return 0
    args.into.mkdir(parents=True, exist_ok=True)
    clash = [p.name for p in suites if (args.into / p.name).exists()]
    if clash:
        print(f"slamsqueeze suites: {args.into} already has {', '.join(clash)}; not overwritten", file=sys.stderr)
        return 1
    for path in suites:
        shutil.copy2(path, args.into / path.name)
    if (SUITES / "scenarios").is_dir():
        shutil.copytree(SUITES / "scenarios", args.into / "scenarios", dirs_exist_ok=True)
    print(f"copied {len(suites)} suites into {args.into}: pytest {args.into}")
    return 0
