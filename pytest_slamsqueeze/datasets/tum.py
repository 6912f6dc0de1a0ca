"""TUM RGB-D benchmark folders: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``.

The Kinect's colour and depth streams are not synchronised, so each RGB frame
is paired with a depth frame the way TUM's own ``associate.py`` does it
(greedy on the smallest time difference, strictly under 0.02 s); an RGB frame
left without a partner cannot be fed to an RGB-D system and is skipped, and
``warnings`` says how many.

The folders carry no calibration; TUM publishes one per Kinect (freiburg1, 2,
3), chosen from the folder name. A ``calibration.yaml`` in the folder overrides
any of the values, for a re-calibrated sensor or a renamed folder:
``fx fy cx cy`` (pixels), ``distortion`` ([k1, k2, p1, p2, k3]), ``width``,
``height``, ``depth_factor`` (raw units per metre), ``baseline_m``, ``rate_hz``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from pytest_slamsqueeze.core.trajectory import Trajectory, read_tum
from pytest_slamsqueeze.datasets.base import (
    Calibration,
    CameraModel,
    DatasetError,
    FrameRef,
    Sequence,
    read_groundtruth,
    index_lines,
    read_image,
    read_opencv_yaml,
    require,
    yaml_where,
)

#: associate.py's default ``--max_difference``
MAX_DIFFERENCE_S = 0.02
RATE_HZ = 30.0
DEPTH_FACTOR = 5000.0
#: ORB-SLAM3's TUM examples give ``bf = 40`` (baseline x fx): the depth up to
#: which a point counts as close (``ThDepth * b``) is then the same for every Kinect.
VIRTUAL_BF = 40.0

#: TUM's published intrinsics of each Kinect's colour camera (k1 k2 p1 p2 k3).
INTRINSICS: dict[str, dict[str, Any]] = {
    "freiburg1": dict(fx=517.306408, fy=516.469215, cx=318.643040, cy=255.313989,
                      distortion=[0.262383, -0.953104, -0.005358, 0.002628, 1.163314]),
    "freiburg2": dict(fx=520.908620, fy=521.007327, cx=325.141442, cy=249.701764,
                      distortion=[0.231222, -0.784899, -0.003257, -0.000105, 0.917205]),
    # freiburg3 images are already undistorted
    "freiburg3": dict(fx=535.4, fy=539.2, cx=320.1, cy=247.6, distortion=[0.0, 0.0, 0.0, 0.0]),
}
_OVERRIDES = {"fx", "fy", "cx", "cy", "distortion", "width", "height", "depth_factor", "baseline_m", "rate_hz"}


def read_file_list(path: Path) -> list[tuple[float, str, int]]:
    """``timestamp filename`` lines as (stamp, filename, line number), in file order."""
    out: list[tuple[float, str, int]] = []
    for lineno, text in index_lines(path):
        parts = text.split()
        if len(parts) < 2:
            raise DatasetError(f"{path}:{lineno}: expected 'timestamp filename', found {text[:80]!r}")
        try:
            stamp = float(parts[0])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: timestamp {parts[0]!r} is not a number (seconds)") from None
        if not np.isfinite(stamp):
            raise DatasetError(f"{path}:{lineno}: timestamp {parts[0]!r} is not finite")
        if out and stamp <= out[-1][0]:
            raise DatasetError(f"{path}:{lineno}: timestamp {parts[0]} is not after the one on line {out[-1][2]}")
        out.append((stamp, parts[1], lineno))
    return out


def associate(first: np.ndarray, second: np.ndarray, max_difference: float = MAX_DIFFERENCE_S) -> list[tuple[int, int]]:
    """associate.py's matching: index pairs (i, j), |first[i] - second[j]| < max_difference, sorted by i.

    Candidate pairs are taken smallest difference first, each stamp used at
    most once. Only stamps within the window are candidates, found with a
    binary search, so long sequences do not cost N x M.
    """
    first = np.asarray(first, dtype=np.float64)
    second = np.asarray(second, dtype=np.float64)
    lo = np.searchsorted(second, first - max_difference, side="left")
    hi = np.searchsorted(second, first + max_difference, side="right")
    candidates = []
    for i in range(len(first)):
        for j in range(lo[i], hi[i]):
            diff = abs(first[i] - second[j])
            if diff < max_difference:
                candidates.append((diff, first[i], second[j], i, j))
    candidates.sort()
    used_i: set[int] = set()
    used_j: set[int] = set()
    pairs = []
    for _, _, _, i, j in candidates:
        if i not in used_i and j not in used_j:
            used_i.add(i)
            used_j.add(j)
            pairs.append((i, j))
    pairs.sort()
    return pairs


def freiburg_of(name: str) -> str | None:
    m = re.search(r"freiburg([123])", name)
    return f"freiburg{m.group(1)}" if m else None


class TumSequence(Sequence):
    """A TUM RGB-D folder; frame paths are keyed ``rgb`` and ``depth``."""

    kind = "tum"

    def __init__(self, path: str | Path, max_difference: float = MAX_DIFFERENCE_S) -> None:
        self._open(path)
        rgb = read_file_list(require(self.root / "rgb.txt"))
        depth = read_file_list(require(self.root / "depth.txt"))
        pairs = associate(np.array([r[0] for r in rgb]), np.array([d[0] for d in depth]), max_difference)
        if not pairs:
            raise DatasetError(f"{self.root}: no rgb frame has a depth frame within {max_difference} s")
        lone = len(rgb) - len(pairs)
        if lone:
            paired = {i for i, _ in pairs}
            lines = [rgb[i][2] for i in range(len(rgb)) if i not in paired]
            self.warnings.append(
                f"rgb.txt lists {lone} frames without a depth frame within {max_difference} s "
                f"(lines {', '.join(map(str, lines[:10]))}{', ...' if lone > 10 else ''}): "
                f"using the {len(pairs)} associated frames"
            )
        self.frames = [
            FrameRef(k, rgb[i][0], {"rgb": self.root / rgb[i][1], "depth": self.root / depth[j][1]})
            for k, (i, j) in enumerate(pairs)
        ]
        self.modalities = frozenset({"rgbd"})
        self._calib = self._read_calibration()

    def _read_calibration(self) -> Calibration:
        kinect = freiburg_of(self.root.name)
        values: dict[str, Any] = dict(INTRINSICS[kinect]) if kinect else {}
        values.update(width=640, height=480, depth_factor=DEPTH_FACTOR, rate_hz=RATE_HZ)
        override = self.root / "calibration.yaml"
        if override.is_file():
            data = read_opencv_yaml(override)
            unknown = sorted(set(data) - _OVERRIDES)
            if unknown:
                raise DatasetError(
                    f"{yaml_where(override, unknown[0])}: unknown key {unknown[0]!r} "
                    f"(known: {', '.join(sorted(_OVERRIDES))})"
                )
            for key, value in data.items():
                values[key] = self._checked(override, key, value)
        elif kinect is None:
            raise DatasetError(
                f"{self.root}: cannot tell the Kinect (freiburg1/2/3) from the folder name and there is no "
                f"{override.name}; write one with fx, fy, cx, cy (and distortion)"
            )
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in values]
        if missing:
            raise DatasetError(f"{override}: missing {', '.join(missing)}")
        cam = CameraModel(
            int(values["width"]), int(values["height"]), values["fx"], values["fy"], values["cx"], values["cy"],
            list(values.get("distortion", [0.0, 0.0, 0.0, 0.0])),
        )
        baseline = values.get("baseline_m", VIRTUAL_BF / cam.fx)
        return Calibration(values["rate_hz"], {"rgb": cam}, depth_factor=values["depth_factor"], baseline_m=baseline)

    @staticmethod
    def _checked(path: Path, key: str, value: Any) -> Any:
        try:
            if key == "distortion":
                out = [float(v) for v in value]
                if len(out) not in (4, 5):
                    raise ValueError
                return out
            return float(value)
        except (TypeError, ValueError):
            what = "a list of 4 or 5 numbers" if key == "distortion" else "a number"
            raise DatasetError(f"{yaml_where(path, key)}: {key} must be {what}, found {value!r}") from None

    def calibration(self) -> Calibration:
        return self._calib

    def groundtruth(self) -> Trajectory:
        if self._gt is None:
            self._gt = read_groundtruth(self.root / "groundtruth.txt", read_tum)
        return self._gt

    def load(self, frame: FrameRef, sensor: str) -> dict[str, np.ndarray]:
        import cv2

        reason = self.supports(sensor)
        if reason:
            raise DatasetError(reason)
        base = sensor.split("-")[0]
        if base == "mono":
            return {"image": read_image(frame.paths["rgb"], cv2.IMREAD_GRAYSCALE)}
        if base != "rgbd":
            raise DatasetError(f"tum sequence {self.root} cannot feed sensor {sensor!r}")
        bgr = read_image(frame.paths["rgb"], cv2.IMREAD_COLOR)
        depth = read_image(frame.paths["depth"], cv2.IMREAD_UNCHANGED)
        if depth.ndim != 2:
            raise DatasetError(f"image {frame.paths['depth']} is not a single-channel depth image")
        return {"rgb": cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), "depth": depth.astype(np.float32)}
