"""The dataset adapter's contract: frames in time order, calibration, IMU, ground truth.

A reader parses its index files once, when it is opened, and names the file
and line of anything malformed (``DatasetError``). Images are read only when a
frame is delivered (``load``), so a dropped frame costs no disk I/O, exactly as
on a robot where the driver discards it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..trajectory import Trajectory

SENSORS = ("mono", "stereo", "rgbd", "mono-inertial", "stereo-inertial", "rgbd-inertial")


class DatasetError(ValueError):
    """Malformed or missing dataset input; the message names the file (and line)."""


@dataclass
class CameraModel:
    """Pinhole camera with radial-tangential distortion [k1, k2, p1, p2(, k3)]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    T_BS: list[list[float]] = field(default_factory=lambda: np.eye(4).tolist())  # body <- sensor

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class ImuModel:
    """Continuous-time noise densities (Kalibr/EuRoC convention) and IMU extrinsics."""

    rate_hz: float
    gyro_noise: float
    gyro_walk: float
    acc_noise: float
    acc_walk: float
    T_BS: list[list[float]] = field(default_factory=lambda: np.eye(4).tolist())


@dataclass
class Calibration:
    rate_hz: float
    cameras: dict[str, CameraModel]  # "cam0"/"cam1" (stereo) or "rgb" (RGB-D)
    depth_factor: float | None = None  # raw depth units per metre
    baseline_m: float | None = None  # stereo baseline, or the virtual one for RGB-D
    imu: ImuModel | None = None


@dataclass(frozen=True)
class FrameRef:
    """One camera frame of the whole sequence (``index`` counts from 0)."""

    index: int
    stamp: float  # seconds
    paths: dict[str, Path]


class Sequence:
    """One recorded (or rendered) sequence. Subclasses fill the attributes in ``__init__``."""

    kind: str = ""
    root: Path
    name: str
    modalities: frozenset[str]  # subset of {"mono", "stereo", "rgbd", "imu"}
    frames: list[FrameRef]
    warnings: list[str]

    def calibration(self) -> Calibration:
        raise NotImplementedError

    def groundtruth(self) -> Trajectory:
        raise NotImplementedError

    def imu(self) -> np.ndarray:
        """All IMU samples (N, 7): t [s], gx gy gz [rad/s], ax ay az [m/s^2]; (0, 7) if none."""
        return np.zeros((0, 7))

    def load(self, frame: FrameRef, sensor: str) -> dict[str, np.ndarray]:
        """Images for ``sensor``: stereo -> left/right (grey uint8); rgbd -> rgb (RGB uint8)
        and depth (float32, raw units); mono -> image."""
        raise NotImplementedError

    def supports(self, sensor: str) -> str | None:
        """None if the sequence can feed ``sensor``, else the reason it cannot."""
        need = {"mono": "mono", "stereo": "stereo", "rgbd": "rgbd"}[sensor.split("-")[0]]
        if need not in self.modalities and not (need == "mono" and self.modalities & {"stereo", "rgbd"}):
            return f"{self.kind} sequence {self.root} has no {need} images"
        if sensor.endswith("-inertial") and "imu" not in self.modalities:
            return f"{self.kind} sequence {self.root} has no IMU data"
        return None

    def select(self, first: int = 0, count: int | None = None) -> list[FrameRef]:
        """Frames ``first`` .. ``first + count - 1`` (all remaining when count is None)."""
        if first < 0 or first >= len(self.frames):
            raise DatasetError(f"{self.root}: first frame {first} is outside 0..{len(self.frames) - 1}")
        stop = len(self.frames) if count is None else min(len(self.frames), first + count)
        return self.frames[first:stop]
