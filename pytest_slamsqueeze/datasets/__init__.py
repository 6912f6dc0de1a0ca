"""Dataset readers by kind: ``open_dataset("euroc", path)`` and friends.

A rendered synthetic sequence is an ASL folder, so it is read by the EuRoC
reader; it keeps its own kind so results say which data they came from.
``parse_dataset_arg`` is the one parser of ``KIND:PATH`` (the options use it).

Imports core only.
"""

from __future__ import annotations

from pathlib import Path

from pytest_slamsqueeze.datasets.base import Calibration, CameraModel, DatasetError, FrameRef, ImuModel, Sequence, SENSORS

KINDS = ("euroc", "tum", "kitti", "synthetic")

__all__ = [
    "KINDS", "SENSORS", "Calibration", "CameraModel", "DatasetError", "FrameRef", "ImuModel", "Sequence",
    "open_dataset", "parse_dataset_arg",
]


def open_dataset(kind: str, path: str | Path) -> Sequence:
    """Open the sequence at ``path``; raises DatasetError naming what is missing or malformed."""
    path = Path(path).expanduser()
    if kind in ("euroc", "synthetic"):
        from pytest_slamsqueeze.datasets.euroc import EurocSequence

        return EurocSequence(path, kind=kind)
    if kind == "tum":
        from pytest_slamsqueeze.datasets.tum import TumSequence

        return TumSequence(path)
    if kind == "kitti":
        from pytest_slamsqueeze.datasets.kitti import KittiSequence

        return KittiSequence(path)
    raise DatasetError(f"unknown dataset kind {kind!r} (expected one of {', '.join(KINDS)})")


def parse_dataset_arg(text: str) -> tuple[str, Path]:
    """``KIND:PATH`` (the form of ``--squeeze-dataset``) as (kind, path)."""
    kind, sep, path = text.partition(":")
    if not sep or not path or kind not in KINDS:
        raise DatasetError(f"dataset {text!r}: expected KIND:PATH with KIND one of {', '.join(KINDS)}")
    return kind, Path(path).expanduser()
