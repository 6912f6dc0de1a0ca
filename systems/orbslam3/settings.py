"""ORB-SLAM3 settings files written from a sequence's own calibration.

ORB-SLAM3 reads an OpenCV-YAML file (settings format 1.0). Writing it from the
dataset's calibration, rather than shipping one file per sequence, is what
lets a rendered synthetic sequence or a user's own EuRoC-layout recording run
without hand-editing. Values that are not calibration (ORB extractor, viewer)
follow ORB-SLAM3's own example settings; the viewer block is required even
with the viewer off, or ORB-SLAM3 aborts the process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pytest_slamsqueeze.datasets.base import Calibration, CameraModel

VIEWER = {
    "Viewer.KeyFrameSize": 0.05,
    "Viewer.KeyFrameLineWidth": 1.0,
    "Viewer.GraphLineWidth": 0.9,
    "Viewer.PointSize": 2.0,
    "Viewer.CameraSize": 0.08,
    "Viewer.CameraLineWidth": 3.0,
    "Viewer.ViewpointX": 0.0,
    "Viewer.ViewpointY": -0.7,
    "Viewer.ViewpointZ": -1.8,
    "Viewer.ViewpointF": 500.0,
}


def _matrix(m: np.ndarray) -> str:
    flat = ", ".join(f"{v:.12g}" for v in np.asarray(m, dtype=float).reshape(-1))
    return f"!!opencv-matrix\n  rows: 4\n  cols: 4\n  dt: f\n  data: [{flat}]"


def _camera(prefix: str, cam: CameraModel) -> dict[str, Any]:
    d = cam.distortion + [0.0] * (4 - len(cam.distortion))
    out: dict[str, Any] = {
        f"{prefix}.fx": cam.fx,
        f"{prefix}.fy": cam.fy,
        f"{prefix}.cx": cam.cx,
        f"{prefix}.cy": cam.cy,
        f"{prefix}.k1": d[0],
        f"{prefix}.k2": d[1],
        f"{prefix}.p1": d[2],
        f"{prefix}.p2": d[3],
    }
    if len(cam.distortion) > 4:
        out[f"{prefix}.k3"] = cam.distortion[4]
    return out


def settings_values(calib: Calibration, sensor: str, n_features: int | None = None) -> dict[str, Any]:
    base = sensor.split("-")[0]
    values: dict[str, Any] = {"File.version": '"1.0"', "Camera.type": '"PinHole"'}
    if base == "rgbd":
        cam = calib.cameras["rgb"]
        values.update(_camera("Camera1", cam))
        values["Stereo.ThDepth"] = 40.0
        values["Stereo.b"] = calib.baseline_m or 0.08
        values["RGBD.DepthMapFactor"] = float(calib.depth_factor or 1.0)
    else:
        cam = calib.cameras["cam0"]
        values.update(_camera("Camera1", cam))
        if base == "stereo":
            cam1 = calib.cameras["cam1"]
            values.update(_camera("Camera2", cam1))
            values["Stereo.ThDepth"] = 60.0
            t_b_c0 = np.asarray(cam.T_BS)
            t_b_c1 = np.asarray(cam1.T_BS)
            values["Stereo.T_c1_c2"] = _matrix(np.linalg.inv(t_b_c0) @ t_b_c1)
    values["Camera.width"] = cam.width
    values["Camera.height"] = cam.height
    values["Camera.fps"] = int(round(calib.rate_hz))
    values["Camera.RGB"] = 1
    if sensor.endswith("inertial"):
        if calib.imu is None:
            raise ValueError(f"sensor {sensor} needs IMU calibration")
        imu = calib.imu
        t_c0_b = np.linalg.inv(np.asarray(cam.T_BS)) @ np.asarray(imu.T_BS)
        values["IMU.T_b_c1"] = _matrix(np.linalg.inv(t_c0_b))
        values["IMU.InsertKFsWhenLost"] = 0
        values["IMU.NoiseGyro"] = imu.gyro_noise
        values["IMU.NoiseAcc"] = imu.acc_noise
        values["IMU.GyroWalk"] = imu.gyro_walk
        values["IMU.AccWalk"] = imu.acc_walk
        values["IMU.Frequency"] = imu.rate_hz
    values["ORBextractor.nFeatures"] = n_features or (1000 if base == "rgbd" else 1200)
    values["ORBextractor.scaleFactor"] = 1.2
    values["ORBextractor.nLevels"] = 8
    values["ORBextractor.iniThFAST"] = 20
    values["ORBextractor.minThFAST"] = 7
    values.update(VIEWER)
    return values


def settings_text(calib: Calibration, sensor: str, overrides: dict[str, Any] | None = None) -> str:
    values = settings_values(calib, sensor)
    values.update(overrides or {})
    return "\n".join(["%YAML:1.0", ""] + [f"{key}: {value}" for key, value in values.items()]) + "\n"


def write_settings(path: Path, calib: Calibration, sensor: str, overrides: dict[str, Any] | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(settings_text(calib, sensor, overrides))
    return path
