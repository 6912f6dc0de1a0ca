"""KITTI odometry sequences: ``image_0/1`` (grey) or ``image_2/3`` (colour), ``times.txt``, ``calib.txt``.

Ground truth is ``poses/XX.txt`` of the odometry benchmark's root (beside
``sequences/``) or a ``poses.txt`` in the sequence folder; it gives the left
grey camera's pose (cam0) per frame, so cam0 is the body frame here and every
camera's ``T_BS`` follows from its projection matrix. The images are
rectified, so the distortion is zero and the stereo baseline is
``-P1[0,3] / P1[0,0]``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pytest_slamsqueeze.core.trajectory import Trajectory, read_kitti
from pytest_slamsqueeze.datasets.base import (Calibration, CameraModel, DatasetError, FrameRef, StereoSequence, index_lines, read_groundtruth,
                   read_image, require)

RATE_HZ = 10.0
PAIRS = (("image_0", "image_1"), ("image_2", "image_3"))


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """``P0: 12 numbers`` lines (also ``Tr:``) as 3x4 matrices by name."""
    out: dict[str, np.ndarray] = {}
    for lineno, text in index_lines(path):
        name, sep, rest = text.partition(":")
        if not sep:
            raise DatasetError(f"{path}:{lineno}: expected 'NAME: 12 numbers', found {text[:80]!r}")
        try:
            values = [float(v) for v in rest.split()]
        except ValueError as exc:
            raise DatasetError(f"{path}:{lineno}: not a number ({exc})") from None
        if len(values) != 12:
            raise DatasetError(f"{path}:{lineno}: {name.strip()} needs 12 numbers, found {len(values)}")
        out[name.strip()] = np.asarray(values).reshape(3, 4)
    return out


def read_times(path: Path) -> np.ndarray:
    stamps = []
    for lineno, text in index_lines(path):
        try:
            stamps.append(float(text.split()[0]))
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: timestamp {text[:40]!r} is not a number (seconds)") from None
        if len(stamps) > 1 and stamps[-1] <= stamps[-2]:
            raise DatasetError(f"{path}:{lineno}: timestamp {stamps[-1]} is not after the previous one")
    return np.asarray(stamps, dtype=np.float64)


def camera_from_projection(p: np.ndarray, width: int, height: int) -> CameraModel:
    """A rectified camera from its projection matrix P = K [I | t]; T_BS puts it at -t in cam0."""
    k = p[:, :3]
    t = np.linalg.solve(k, p[:, 3])
    t_bs = np.eye(4)
    t_bs[:3, 3] = -t
    return CameraModel(width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2], [0.0, 0.0, 0.0, 0.0], t_bs.tolist())


class KittiSequence(StereoSequence):
    """A KITTI odometry sequence.

    Frame paths and cameras are keyed ``cam0`` (left) and ``cam1`` (right) of
    the pair in use, as for EuRoC, so the settings writers need not know the
    dataset; with the colour pair ``cam0`` is image_2.
    """

    kind = "kitti"

    def __init__(self, path: str | Path) -> None:
        self._open(path)
        pair = next((p for p in PAIRS if (self.root / p[0]).is_dir()), None)
        if pair is None:
            raise DatasetError(f"{self.root}: no image_0/ or image_2/ folder (not a KITTI odometry sequence)")
        self.pair = pair
        self.stamps = read_times(require(self.root / "times.txt"))
        calib = read_calib(require(self.root / "calib.txt"))
        stereo = (self.root / pair[1]).is_dir()
        self.frames = self._frames(stereo)
        self.modalities = frozenset({"mono", "stereo"} if stereo else {"mono"})
        self._calib = self._calibration(calib, stereo)

    def _frames(self, stereo: bool) -> list[FrameRef]:
        folders = [self.root / self.pair[0]] + ([self.root / self.pair[1]] if stereo else [])
        present = [set(os.listdir(f)) for f in folders]
        frames = []
        lacking: list[int] = []
        for i, stamp in enumerate(self.stamps):
            name = f"{i:06d}.png"
            if all(name in p for p in present):
                paths = {"cam0": folders[0] / name}
                if stereo:
                    paths["cam1"] = folders[1] / name
                frames.append(FrameRef(len(frames), float(stamp), paths))
            else:
                lacking.append(i)
        if lacking:
            self.warnings.append(
                f"times.txt lists {len(lacking)} frames without images in "
                f"{' and '.join(f.name for f in folders)} (frames {lacking[0]}..{lacking[-1]}): "
                f"using the {len(frames)} frames present"
            )
        if not frames:
            raise DatasetError(f"{self.root}: none of the {len(self.stamps)} frames in times.txt has images")
        extra = len(present[0]) - len(self.stamps)
        if extra > 0:
            self.warnings.append(f"{folders[0].name}/ holds {extra} more images than times.txt lists: ignored")
        return frames

    def _calibration(self, calib: dict[str, np.ndarray], stereo: bool) -> Calibration:
        import cv2

        left, right = (f"P{n[-1]}" for n in self.pair)
        path = self.root / "calib.txt"
        for key in (left, right) if stereo else (left,):
            if key not in calib:
                raise DatasetError(f"{path}: missing {key} (needed for {self.pair[0 if key == left else 1]}/)")
        first = read_image(self.frames[0].paths["cam0"], cv2.IMREAD_UNCHANGED)
        height, width = first.shape[:2]
        cameras = {"cam0": camera_from_projection(calib[left], width, height)}
        baseline = None
        if stereo:
            cameras["cam1"] = camera_from_projection(calib[right], width, height)
            baseline = float(
                np.linalg.norm(np.asarray(cameras["cam1"].T_BS)[:3, 3] - np.asarray(cameras["cam0"].T_BS)[:3, 3])
            )
        return Calibration(RATE_HZ, cameras, baseline_m=baseline)

    def poses_path(self) -> Path:
        candidates = [self.root / "poses.txt", self.root.parent.parent / "poses" / f"{self.name}.txt",
                      self.root.parent / "poses" / f"{self.name}.txt"]
        for c in candidates:
            if c.is_file():
                return c
        raise DatasetError(f"ground truth not found: none of {', '.join(map(str, candidates))}")

    # -- the contract -----------------------------------------------------------
    def calibration(self) -> Calibration:
        return self._calib

    def groundtruth(self) -> Trajectory:
        """cam0's poses. With the colour pair the body is still cam0: image_2's T_BS carries the offset."""
        if self._gt is None:
            self._gt = read_groundtruth(self.poses_path(), read_kitti, self.stamps)
        return self._gt
