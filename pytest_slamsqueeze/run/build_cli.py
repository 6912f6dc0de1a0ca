"""``slamsqueeze build NAME``: the command line of :mod:`pytest_slamsqueeze.run.build`.

It sits apart from ``build`` so that the build cache (which the adapters
import) does not import the adapters back: ``run/adapter.py`` -> ``run/build.py``
is the only direction.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import time
from pathlib import Path

from pytest_slamsqueeze.run.adapter import NativeAdapter, known_systems, load_adapter
from pytest_slamsqueeze.run.build import RUNNER_APT, BuildError, SourcesMissing, default_cache


def build_main(argv: list[str]) -> int:
    """``slamsqueeze build NAME``: build a C++ system and its runner into the cache.

    Sources, first found: the pinned tarball (--tarball, $SLAMSQUEEZE_<NAME>_TARBALL, $SLAMSQUEEZE_VENDOR,
    ../shared/vendor), else the pinned upstream commits fetched with git ($SLAMSQUEEZE_GIT_MIRROR: a base
    URL serving <repo>.git), or a local checkout with --source DIR (keyed by its content: an unchanged tree
    is up to date). NAME: a registered system, module:Class (a NativeAdapter declaring its build recipe),
    or 'all'.
    """
    native = sorted(n for n, ref in known_systems().items() if _is_native(ref))
    ap = argparse.ArgumentParser(prog="slamsqueeze build", description=build_main.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name", help=f"the system ({', '.join(native) or 'none registered'}, or module:Class), "
                    "or 'all' for every registered C++ one")
    ap.add_argument("--cache", type=Path, default=None, help="squeeze cache (default: $SLAMSQUEEZE_CACHE or "
                    "~/.cache/slamsqueeze; the same as --squeeze-cache)")
    ap.add_argument("--tarball", default=None, help="the source tarball, if not in ../shared/vendor")
    ap.add_argument("--fetch", action="store_true",
                    help="fetch the pinned upstream commits with git even where a tarball is found")
    ap.add_argument("--source", default=None, metavar="DIR",
                    help="build this local checkout (its top folder, a git work tree or not) instead of the pinned "
                         "sources; runs use it through the adapter's source, $SLAMSQUEEZE_<NAME>_SOURCE or NAME@DIR")
    ap.add_argument("--jobs", "-j", type=int, default=None, help="parallel compile jobs (default: every core)")
    ap.add_argument("--skip-missing-sources", action="store_true",
                    help="a system whose sources are neither here nor fetchable is skipped (its cells skip saying "
                         "so), not an error")
    ap.add_argument("--apt-packages", action="store_true",
                    help="print the Debian packages the build needs, one line, and exit")
    args = ap.parse_args(argv)
    names = native if args.name == "all" else [args.name]
    if args.name == "all" and (args.tarball or args.source):
        print("slamsqueeze build: --tarball and --source name one system's sources; give the system's name",
              file=sys.stderr)
        return 2
    if args.source and (args.tarball or args.fetch):
        print("slamsqueeze build: --source builds a local checkout; it takes neither --tarball nor --fetch",
              file=sys.stderr)
        return 2
    classes = []
    for name in names:
        try:
            cls = load_adapter(name)
        except (ValueError, ImportError, AttributeError, TypeError) as exc:
            print(f"slamsqueeze build: {exc}", file=sys.stderr)
            return 2
        if not issubclass(cls, NativeAdapter):
            print(f"slamsqueeze build: {name} is not a C++ system (nothing to build); "
                  f"C++ systems: {', '.join(native) or 'none'}", file=sys.stderr)
            return 2
        classes.append((name, cls))
    if args.apt_packages:
        print(" ".join(dict.fromkeys(p for _, cls in classes for p in (*RUNNER_APT, *cls.apt_packages()))))
        return 0
    cache = (args.cache or default_cache()).expanduser()
    for name, cls in classes:
        started = time.monotonic()
        extra = {k: v for k, v in (("source", args.source), ("fetch", args.fetch)) if v}
        params = inspect.signature(cls.build).parameters
        takes_all = any(p.kind is p.VAR_KEYWORD for p in params.values())
        refused = [k for k in extra if k not in params and not takes_all]
        if refused:
            print(f"slamsqueeze build {name}: its build() takes no {', '.join(refused)} (declare library and "
                  "runner_project on the NativeAdapter to get them)", file=sys.stderr)
            return 2
        try:
            binary = cls.build(cache, tarball=args.tarball, jobs=args.jobs, **extra)
        except SourcesMissing as exc:
            print(f"slamsqueeze build {name}: {'skipped: ' if args.skip_missing_sources else ''}{exc}",
                  file=sys.stderr)
            if args.skip_missing_sources:
                continue
            return 1
        except BuildError as exc:
            print(f"slamsqueeze build {name}: {exc}", file=sys.stderr)
            return 1
        print(f"slamsqueeze build {name}: ready in {time.monotonic() - started:.0f} s: {binary}", flush=True)
    return 0


def _is_native(ref: str) -> bool:
    try:
        return issubclass(load_adapter(ref), NativeAdapter)
    except Exception:  # a broken third-party entry point must not break the listing
        return False
