"""EuRoC MAV / ASL folder layout: stereo images, IMU, ground truth, Kalibr-style calibration.

The layout is ``mav0/cam0|cam1/{data.csv,data/*.png,sensor.yaml}``,
``mav0/imu0/{data.csv,sensor.yaml}`` and
``mav0/state_groundtruth_estimate0/data.csv``. It is also what the synthetic
renderer writes, so a rendered sequence and a recorded one take the same path
through the product.

Copies of EuRoC in the wild are often trimmed unevenly (the shared copy's
``cam1/data.csv`` lists four rows whose images are gone). A robot's driver
would simply never deliver those pairs, so the reader keeps the frames present
in both cameras and says what it left out in ``warnings`` instead of failing.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pytest_slamsqueeze.core.trajectory import Trajectory, read_euroc_csv
from pytest_slamsqueeze.datasets.base import (
    Calibration,
    CameraModel,
    DatasetError,
    FrameRef,
    ImuModel,
    StereoSequence,
    read_groundtruth,
    index_lines,
    read_opencv_yaml,
    require,
    yaml_matrix,
    yaml_where,
)

#: stereo pairs are hardware-triggered; stamps further apart than this are not a pair
STEREO_SYNC_NS = 2_000_000
_DISTORTION_MODELS = ("radial-tangential", "radtan", "plumb_bob", "none")


@dataclass(frozen=True)
class _Row:
    stamp_ns: int
    path: Path
    line: int


@dataclass
class _CameraIndex:
    name: str
    rows: list[_Row]  # rows whose image exists
    missing: list[_Row]  # rows whose image does not


def find_mav0(path: Path) -> Path:
    """The ``mav0`` folder of a sequence given as the sequence folder or as ``mav0`` itself."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"dataset folder not found: {path}")
    for candidate in (path / "mav0", path):
        if (candidate / "cam0").is_dir():
            return candidate
    raise DatasetError(f"{path}: not an ASL/EuRoC folder (no mav0/cam0 or cam0 inside)")


def read_camera_index(folder: Path) -> _CameraIndex:
    """``data.csv`` of one camera, checked against the images present in ``data/``."""
    csv = require(folder / "data.csv")
    data = require(folder / "data", "folder")
    present = set(os.listdir(data))
    rows: list[_Row] = []
    missing: list[_Row] = []
    last: tuple[int, int] | None = None
    for lineno, text in index_lines(csv):
        parts = [p.strip() for p in text.split(",")]
        if len(parts) < 2 or not parts[1]:
            raise DatasetError(f"{csv}:{lineno}: expected 'timestamp [ns],filename', found {text[:80]!r}")
        try:
            stamp = int(parts[0])
        except ValueError:
            raise DatasetError(f"{csv}:{lineno}: timestamp {parts[0]!r} is not an integer (ns)") from None
        if last is not None and stamp <= last[0]:
            raise DatasetError(
                f"{csv}:{lineno}: timestamp {stamp} is not after the one on line {last[1]} ({last[0]})"
            )
        last = (stamp, lineno)
        row = _Row(stamp, data / parts[1], lineno)
        (rows if parts[1] in present else missing).append(row)
    return _CameraIndex(folder.name, rows, missing)


def _span(rows: list[_Row]) -> str:
    if len(rows) == 1:
        return f"line {rows[0].line}, {rows[0].stamp_ns} ns"
    return f"lines {rows[0].line}..{rows[-1].line}, {rows[0].stamp_ns}..{rows[-1].stamp_ns} ns"


def pair_stereo(left: list[_Row], right: list[_Row], tol_ns: int = STEREO_SYNC_NS) -> list[tuple[_Row, _Row]]:
    """Pairs of left/right rows whose stamps agree within ``tol_ns``, in time order.

    Both lists are sorted, so a merge walk finds the pairs in linear time; a
    right row is used at most once.
    """
    pairs: list[tuple[_Row, _Row]] = []
    j = 0
    for row in left:
        while j < len(right) and right[j].stamp_ns < row.stamp_ns - tol_ns:
            j += 1
        best = None
        k = j
        while k < len(right) and right[k].stamp_ns <= row.stamp_ns + tol_ns:
            if best is None or abs(right[k].stamp_ns - row.stamp_ns) < abs(right[best].stamp_ns - row.stamp_ns):
                best = k
            k += 1
        if best is not None:
            pairs.append((row, right[best]))
            j = best + 1
    return pairs


def _number(path: Path, data: dict, key: str, default: float | None = None) -> float:
    value = data.get(key, default)
    if value is None:
        raise DatasetError(f"{path}: missing {key}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise DatasetError(f"{yaml_where(path, key)}: {key} must be a number, found {value!r}") from None
    if not np.isfinite(out):
        raise DatasetError(f"{yaml_where(path, key)}: {key} is not finite")
    return out


def _numbers(path: Path, data: dict, key: str, sizes: tuple[int, ...]) -> list[float]:
    value = data.get(key)
    if value is None:
        raise DatasetError(f"{path}: missing {key}")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise DatasetError(f"{yaml_where(path, key)}: {key} must be a list of numbers, found {value!r}") from None
    if len(out) not in sizes:
        raise DatasetError(
            f"{yaml_where(path, key)}: {key} must have {' or '.join(map(str, sizes))} entries, found {len(out)}"
        )
    return out


def read_camera_yaml(path: Path) -> tuple[CameraModel, float | None]:
    """A Kalibr/ASL camera ``sensor.yaml``: the camera and its rate (None if absent)."""
    data = read_opencv_yaml(path)
    model = str(data.get("camera_model", "pinhole")).lower()
    if model != "pinhole":
        raise DatasetError(f"{yaml_where(path, 'camera_model')}: unsupported camera_model {model!r} (only pinhole)")
    dist_model = str(data.get("distortion_model", "radial-tangential")).lower()
    if dist_model not in _DISTORTION_MODELS:
        raise DatasetError(
            f"{yaml_where(path, 'distortion_model')}: unsupported distortion_model {dist_model!r} "
            f"(expected radial-tangential)"
        )
    fx, fy, cx, cy = _numbers(path, data, "intrinsics", (4,))
    width, height = (int(v) for v in _numbers(path, data, "resolution", (2,)))
    if dist_model == "none":
        distortion = [0.0, 0.0, 0.0, 0.0]
    else:
        distortion = _numbers(path, data, "distortion_coefficients", (4, 5))
    t_bs = yaml_matrix(path, data, "T_BS", 4, 4)
    rate = _number(path, data, "rate_hz") if "rate_hz" in data else None
    cam = CameraModel(width, height, fx, fy, cx, cy, distortion, t_bs.tolist())
    return cam, rate


def read_imu_yaml(path: Path) -> ImuModel:
    data = read_opencv_yaml(path)
    return ImuModel(
        rate_hz=_number(path, data, "rate_hz"),
        gyro_noise=_number(path, data, "gyroscope_noise_density"),
        gyro_walk=_number(path, data, "gyroscope_random_walk"),
        acc_noise=_number(path, data, "accelerometer_noise_density"),
        acc_walk=_number(path, data, "accelerometer_random_walk"),
        T_BS=yaml_matrix(path, data, "T_BS", 4, 4).tolist() if "T_BS" in data else np.eye(4).tolist(),
    )


def read_imu_csv(path: Path) -> tuple[np.ndarray, list[str]]:
    """``#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z`` rows as (N, 7) [t_s, g.., a..], plus warnings."""
    fast = _imu_fast(path)
    if fast is not None:
        return fast, []
    stamps: list[int] = []
    values: list[list[float]] = []
    duplicates = 0
    for lineno, text in index_lines(path):
        parts = text.split(",")
        if len(parts) < 7:
            raise DatasetError(f"{path}:{lineno}: expected 7 comma-separated columns, found {len(parts)}")
        try:
            stamp = int(parts[0])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: timestamp {parts[0].strip()!r} is not an integer (ns)") from None
        try:
            row = [float(p) for p in parts[1:7]]
        except ValueError as exc:
            raise DatasetError(f"{path}:{lineno}: not a number ({exc})") from None
        if not all(np.isfinite(row)):
            raise DatasetError(f"{path}:{lineno}: non-finite value")
        if stamps and stamp <= stamps[-1]:
            if stamp == stamps[-1]:
                duplicates += 1
                continue
            raise DatasetError(f"{path}:{lineno}: timestamp {stamp} is before the previous sample ({stamps[-1]})")
        stamps.append(stamp)
        values.append(row)
    warnings = []
    if duplicates:
        warnings.append(f"{path.parent.name}/data.csv: dropped {duplicates} samples with repeated timestamps")
    if not stamps:
        return np.zeros((0, 7)), warnings
    out = np.empty((len(stamps), 7))
    out[:, 0] = np.asarray(stamps, dtype=np.int64) / 1e9
    out[:, 1:] = values
    return out, warnings


def _imu_fast(path: Path) -> np.ndarray | None:
    """NumPy's C parser for a well-formed file: every runner of an inertial system reads it at start-up,
    and the line parser takes 0.1 s for 25 s of IMU (0.7 s for a EuRoC recording). None for anything
    else (a short row, a bad number, a repeated or disordered stamp): the line parser names the line."""
    require(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file: "input contained no data"
            rows = np.loadtxt(path, delimiter=",", comments="#", usecols=range(7), dtype=np.float64, ndmin=2)
    except (ValueError, IndexError, UnicodeDecodeError):
        return None
    stamps = rows[:, 0]  # as float64 from the start: the same double as int64 ns / 1e9 gives
    if (not len(rows) or not np.isfinite(rows).all() or (np.diff(stamps) <= 0).any()
            or (stamps != np.floor(stamps)).any()):
        return None
    rows[:, 0] = stamps / 1e9
    return rows


class EurocSequence(StereoSequence):
    """An ASL-layout sequence; frame paths are keyed ``cam0`` (and ``cam1`` when stereo)."""

    kind = "euroc"

    def __init__(self, path: str | Path, kind: str = "euroc") -> None:
        self.kind = kind
        self.mav0 = find_mav0(Path(path))
        self.root = self.mav0.parent if self.mav0.name == "mav0" else self.mav0
        self.name = self.root.name
        self.warnings: list[str] = []
        self._imu: np.ndarray | None = None
        self._gt: Trajectory | None = None

        cam0 = read_camera_index(self.mav0 / "cam0")
        cam1 = read_camera_index(self.mav0 / "cam1") if (self.mav0 / "cam1").is_dir() else None
        self._calib = self._read_calibration(stereo=cam1 is not None)
        self.frames = self._frames(cam0, cam1)
        self.modalities = frozenset(
            {"mono"} | ({"stereo"} if cam1 is not None else set()) | ({"imu"} if self._has_imu() else set())
        )

    # -- opening ------------------------------------------------------------
    def _frames(self, cam0: _CameraIndex, cam1: _CameraIndex | None) -> list[FrameRef]:
        if cam1 is None:
            self.warnings.append(f"{self.mav0}: no cam1 folder: monocular only")
            if cam0.missing:
                self.warnings.append(
                    f"cam0/data.csv lists {len(cam0.missing)} rows without images ({_span(cam0.missing)}): "
                    f"using the {len(cam0.rows)} frames present"
                )
            if not cam0.rows:
                raise DatasetError(f"{self.mav0 / 'cam0'}: no image listed in data.csv exists")
            return [FrameRef(i, r.stamp_ns / 1e9, {"cam0": r.path}) for i, r in enumerate(cam0.rows)]

        pairs = pair_stereo(cam0.rows, cam1.rows)
        if not pairs:
            raise DatasetError(f"{self.mav0}: no frame has images in both cam0 and cam1")
        for cam in (cam0, cam1):
            if cam.missing:
                self.warnings.append(
                    f"{cam.name}/data.csv lists {len(cam.missing)} rows without images ({_span(cam.missing)}): "
                    f"using the {len(pairs)} frames present in both cameras"
                )
        paired0 = {a.stamp_ns for a, _ in pairs}
        paired1 = {b.stamp_ns for _, b in pairs}
        for cam, paired, other in ((cam0, paired0, "cam1"), (cam1, paired1, "cam0")):
            lone = [r for r in cam.rows if r.stamp_ns not in paired]
            if lone:
                self.warnings.append(
                    f"{cam.name}: {len(lone)} frames with images have no {other} frame within "
                    f"{STEREO_SYNC_NS / 1e6:g} ms ({_span(lone)}): skipped"
                )
        offsets = [abs(a.stamp_ns - b.stamp_ns) for a, b in pairs]
        if any(offsets):
            self.warnings.append(
                f"{sum(1 for o in offsets if o)} stereo pairs have cam0/cam1 stamps that differ "
                f"(up to {max(offsets) / 1e6:.3f} ms): using the cam0 stamp"
            )
        return [
            FrameRef(i, a.stamp_ns / 1e9, {"cam0": a.path, "cam1": b.path}) for i, (a, b) in enumerate(pairs)
        ]

    def _read_calibration(self, stereo: bool) -> Calibration:
        cam0, rate = read_camera_yaml(self.mav0 / "cam0" / "sensor.yaml")
        cameras = {"cam0": cam0}
        baseline = None
        if stereo:
            cam1, _ = read_camera_yaml(self.mav0 / "cam1" / "sensor.yaml")
            cameras["cam1"] = cam1
            baseline = float(np.linalg.norm(np.asarray(cam1.T_BS)[:3, 3] - np.asarray(cam0.T_BS)[:3, 3]))
        imu = None
        imu_yaml = self.mav0 / "imu0" / "sensor.yaml"
        if imu_yaml.is_file():
            imu = read_imu_yaml(imu_yaml)
        elif (self.mav0 / "imu0" / "data.csv").is_file():
            self.warnings.append(f"{imu_yaml} not found: IMU data without calibration (no inertial sensors)")
        if rate is None:
            raise DatasetError(f"{self.mav0 / 'cam0' / 'sensor.yaml'}: missing rate_hz")
        return Calibration(rate_hz=rate, cameras=cameras, baseline_m=baseline, imu=imu)

    def _has_imu(self) -> bool:
        return self._calib.imu is not None and (self.mav0 / "imu0" / "data.csv").is_file()

    # -- the contract -----------------------------------------------------------
    def calibration(self) -> Calibration:
        return self._calib

    def imu(self) -> np.ndarray:
        if not self._has_imu():
            return np.zeros((0, 7))
        if self._imu is None:
            self._imu, warnings = read_imu_csv(self.mav0 / "imu0" / "data.csv")
            self.warnings.extend(warnings)
        return self._imu

    def groundtruth(self) -> Trajectory:
        if self._gt is None:
            self._gt = read_groundtruth(self.mav0 / "state_groundtruth_estimate0" / "data.csv", read_euroc_csv)
        return self._gt
