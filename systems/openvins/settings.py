"""OpenVINS settings written from a sequence's own calibration.

OpenVINS reads three OpenCV-YAML files from one folder: ``estimator_config.yaml``
(the estimator's options) names ``kalibr_imu_chain.yaml`` (IMU noise densities
and intrinsics) and ``kalibr_imucam_chain.yaml`` (each camera's intrinsics,
distortion and ``T_imu_cam``). Writing them from the dataset's calibration,
rather than shipping one folder per dataset, lets a rendered synthetic
sequence or a user's own EuRoC-layout recording run without hand-editing.

Values that are not calibration are OpenVINS's own EuRoC example
(``config/euroc_mav``), with two changes that follow from the sequence:
``track_frequency`` is set just above the camera rate (only OpenVINS's ROS
front-ends read it, dropping frames that come faster; our runner feeds every
delivered frame), and the initialisation is chosen by :func:`starts_at_rest`. OpenVINS's static
initialiser needs the platform at rest and then a jerk of the accelerometer;
its dynamic one needs motion from the start, so a sequence that starts moving
only initialises dynamically, and one that starts at rest only statically.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from pytest_slamsqueeze.core.trajectory import Trajectory
from pytest_slamsqueeze.datasets.base import Calibration, CameraModel

SENSORS = ("stereo-inertial", "mono-inertial")
INIT_MODES = ("auto", "static", "dynamic")
CONFIG = "estimator_config.yaml"
IMU_CHAIN = "kalibr_imu_chain.yaml"
IMUCAM_CHAIN = "kalibr_imucam_chain.yaml"

#: OpenVINS's own still-platform velocity threshold (``zupt_max_velocity``), m/s
REST_SPEED_MPS = 0.1
#: without ground truth: a resting IMU turns less than this (rad/s, mean norm) ...
REST_GYRO_RADPS = 0.05
#: ... and its specific force varies less than this (m/s^2, std of the norm)
REST_ACC_STD = 0.1

# OpenVINS's EuRoC example (config/euroc_mav/estimator_config.yaml), less the
# calibration-dependent values that estimator_values() fills in.
ESTIMATOR_DEFAULTS: dict[str, Any] = {
    "verbosity": "INFO",  # the initialiser says why it failed at INFO
    "use_fej": True,
    "integration": "rk4",
    "calib_cam_extrinsics": True,
    "calib_cam_intrinsics": True,
    "calib_cam_timeoffset": True,
    "calib_imu_intrinsics": False,
    "calib_imu_g_sensitivity": False,
    "max_clones": 11,
    "max_slam": 50,
    "max_slam_in_update": 25,
    "max_msckf_in_update": 40,
    "dt_slam_delay": 1,
    "gravity_mag": 9.81,
    "feat_rep_msckf": "GLOBAL_3D",
    "feat_rep_slam": "ANCHORED_MSCKF_INVERSE_DEPTH",
    "feat_rep_aruco": "ANCHORED_MSCKF_INVERSE_DEPTH",
    "try_zupt": False,
    "zupt_chi2_multipler": 0,
    "zupt_max_velocity": REST_SPEED_MPS,
    "zupt_noise_multiplier": 10,
    "zupt_max_disparity": 0.5,
    "zupt_only_at_beginning": False,
    "init_window_time": 2.0,
    "init_imu_thresh": 1.5,
    "init_max_disparity": 10.0,
    "init_max_features": 50,
    "init_dyn_use": False,
    "init_dyn_mle_opt_calib": False,
    "init_dyn_mle_max_iter": 50,
    "init_dyn_mle_max_time": 0.05,
    "init_dyn_mle_max_threads": 6,
    "init_dyn_num_pose": 6,
    "init_dyn_min_deg": 10.0,
    "init_dyn_inflation_ori": 10,
    "init_dyn_inflation_vel": 100,
    "init_dyn_inflation_bg": 10,
    "init_dyn_inflation_ba": 100,
    "init_dyn_min_rec_cond": 1e-12,
    "init_dyn_bias_g": [0.0, 0.0, 0.0],
    "init_dyn_bias_a": [0.0, 0.0, 0.0],
    "record_timing_information": False,
    "record_timing_filepath": "/tmp/traj_timing.txt",
    "save_total_state": False,
    "filepath_est": "/tmp/ov_estimate.txt",
    "filepath_std": "/tmp/ov_estimate_std.txt",
    "filepath_gt": "/tmp/ov_groundtruth.txt",
    "use_klt": True,
    "num_pts": 200,
    "fast_threshold": 20,
    "grid_x": 5,
    "grid_y": 5,
    "min_px_dist": 10,
    "knn_ratio": 0.70,
    "downsample_cameras": False,
    "num_opencv_threads": 4,
    "histogram_method": "HISTOGRAM",
    "use_aruco": False,
    "num_aruco": 1024,
    "downsize_aruco": True,
    "up_msckf_sigma_px": 1,
    "up_msckf_chi2_multipler": 1,
    "up_slam_sigma_px": 1,
    "up_slam_chi2_multipler": 1,
    "up_aruco_sigma_px": 1,
    "up_aruco_chi2_multipler": 1,
    "use_mask": False,
}


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    text = f"{float(value):.12g}"
    return text if any(c in text for c in ".einf") else text + ".0"  # a real stays a real in OpenCV's YAML


def _value(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    return _scalar(value)


def _matrix(name: str, m: Any, indent: str = "  ") -> str:
    rows = np.asarray(m, dtype=float)
    return f"{indent}{name}:\n" + "".join(f"{indent}  - {_value(list(r))}\n" for r in rows)


def _yaml(values: dict[str, Any]) -> str:
    return "%YAML:1.0\n\n" + "".join(f"{k}: {_value(v)}\n" for k, v in values.items())


# -- initialisation --------------------------------------------------------------
def starts_at_rest(t0: float, imu: np.ndarray, groundtruth: Trajectory | None = None, window_s: float = 2.0) -> bool:
    """Whether the platform is at rest during the first ``window_s`` seconds from ``t0``.

    From the ground truth when it covers the window (the body's speed stays
    below OpenVINS's own still threshold, 0.1 m/s); else from the IMU (mean
    angular rate below 0.05 rad/s and the specific force's norm steady to
    0.1 m/s^2), which a vibrating platform can fail while at rest.
    """
    if groundtruth is not None and len(groundtruth) >= 2:
        stamps = np.asarray(groundtruth.stamps)
        inside = (stamps >= t0 - 0.05) & (stamps <= t0 + window_s)
        if inside.sum() >= 2 and stamps[inside][-1] - stamps[inside][0] >= 0.5 * window_s:
            xyz = np.asarray(groundtruth.xyz)[inside]
            speed = np.linalg.norm(np.diff(xyz, axis=0), axis=1) / np.maximum(np.diff(stamps[inside]), 1e-9)
            return bool(speed.max() < REST_SPEED_MPS)
    imu = np.asarray(imu, dtype=float).reshape(-1, 7)
    inside = (imu[:, 0] >= t0) & (imu[:, 0] <= t0 + window_s)
    if inside.sum() < 10:
        raise ValueError(f"no IMU samples in the {window_s:g} s from t={t0:.3f}: cannot tell whether it starts at rest")
    gyro = np.linalg.norm(imu[inside, 1:4], axis=1)
    acc = np.linalg.norm(imu[inside, 4:7], axis=1)
    return bool(gyro.mean() < REST_GYRO_RADPS and acc.std() < REST_ACC_STD)


def dynamic_initialisation(mode: str, at_rest: bool | None) -> bool:
    """``auto``: dynamic unless the sequence starts at rest; ``static``/``dynamic`` force it."""
    if mode not in INIT_MODES:
        raise ValueError(f"OpenVINS initialisation must be one of {', '.join(INIT_MODES)}, got {mode!r}")
    if mode == "auto":
        if at_rest is None:
            raise ValueError("initialisation 'auto' needs to know whether the sequence starts at rest")
        return not at_rest
    return mode == "dynamic"


# -- the three files --------------------------------------------------------------
def _cameras(calib: Calibration, sensor: str) -> list[CameraModel]:
    if sensor not in SENSORS:
        raise ValueError(f"OpenVINS is visual-inertial only: sensor must be one of {', '.join(SENSORS)}, got {sensor!r}")
    names = ["cam0", "cam1"] if sensor.startswith("stereo") else ["cam0"]
    missing = [n for n in names if n not in calib.cameras]
    if missing:
        raise ValueError(f"sensor {sensor} needs cameras {', '.join(names)}; the calibration has {', '.join(calib.cameras)}")
    if calib.imu is None:
        raise ValueError(f"sensor {sensor} needs IMU calibration")
    return [calib.cameras[n] for n in names]


def estimator_values(calib: Calibration, sensor: str, dynamic: bool,
                     overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    cams = _cameras(calib, sensor)
    values = dict(ESTIMATOR_DEFAULTS)
    values["use_stereo"] = len(cams) > 1
    values["max_cameras"] = len(cams)
    values["init_dyn_use"] = bool(dynamic)
    # OpenVINS's ROS front-ends drop frames closer than 1/track_frequency; keep it above the camera's rate
    values["track_frequency"] = round(float(calib.rate_hz) * 1.05 + 1.0, 3)
    values["relative_config_imu"] = IMU_CHAIN
    values["relative_config_imucam"] = IMUCAM_CHAIN
    values.update(overrides or {})
    return values


def estimator_text(calib: Calibration, sensor: str, dynamic: bool, overrides: dict[str, Any] | None = None) -> str:
    return _yaml(estimator_values(calib, sensor, dynamic, overrides))


def imu_chain_text(calib: Calibration) -> str:
    """Noise densities as Kalibr (and EuRoC) state them: continuous time, per sqrt(Hz)."""
    imu = calib.imu
    if imu is None:
        raise ValueError("OpenVINS needs IMU calibration")
    eye = np.eye(3)
    return (
        "%YAML:1.0\n\nimu0:\n"
        + _matrix("T_i_b", np.eye(4))
        + f"  accelerometer_noise_density: {_scalar(imu.acc_noise)}\n"
        + f"  accelerometer_random_walk: {_scalar(imu.acc_walk)}\n"
        + f"  gyroscope_noise_density: {_scalar(imu.gyro_noise)}\n"
        + f"  gyroscope_random_walk: {_scalar(imu.gyro_walk)}\n"
        + '  rostopic: "/imu0"\n  time_offset: 0.0\n'
        + f"  update_rate: {_scalar(float(imu.rate_hz))}\n"
        + '  model: "kalibr"\n'
        + _matrix("Tw", eye) + _matrix("R_IMUtoGYRO", eye) + _matrix("Ta", eye) + _matrix("R_IMUtoACC", eye)
        + _matrix("Tg", np.zeros((3, 3)))
    )


def t_imu_cam(calib: Calibration, cam: CameraModel) -> np.ndarray:
    """OpenVINS's ``T_imu_cam`` (camera -> IMU) from the body-frame extrinsics of both."""
    assert calib.imu is not None
    return np.linalg.inv(np.asarray(calib.imu.T_BS, dtype=float)) @ np.asarray(cam.T_BS, dtype=float)


def _distortion(cam: CameraModel, name: str) -> list[float]:
    d = [float(v) for v in cam.distortion] + [0.0] * max(0, 4 - len(cam.distortion))
    if any(v != 0.0 for v in d[4:]):
        raise ValueError(f"{name}: OpenVINS's radtan model takes k1 k2 p1 p2 only; the calibration has "
                         f"more non-zero coefficients {d[4:]}")
    return d[:4]


def imucam_chain_text(calib: Calibration, sensor: str) -> str:
    cams = _cameras(calib, sensor)
    out = "%YAML:1.0\n\n"
    for i, cam in enumerate(cams):
        name = f"cam{i}"
        overlaps = [j for j in range(len(cams)) if j != i]
        out += (
            f"{name}:\n"
            + _matrix("T_imu_cam", t_imu_cam(calib, cam))
            + f"  cam_overlaps: {_value(overlaps)}\n"
            + '  camera_model: "pinhole"\n'
            + f"  distortion_coeffs: {_value(_distortion(cam, name))}\n"
            + '  distortion_model: "radtan"\n'
            + f"  intrinsics: {_value([cam.fx, cam.fy, cam.cx, cam.cy])}\n"
            + f"  resolution: {_value([int(cam.width), int(cam.height)])}\n"
            + f'  rostopic: "/{name}/image_raw"\n'
        )
    return out


def settings_texts(calib: Calibration, sensor: str, dynamic: bool,
                   overrides: dict[str, Any] | None = None) -> dict[str, str]:
    """The three files by name."""
    return {
        CONFIG: estimator_text(calib, sensor, dynamic, overrides),
        IMU_CHAIN: imu_chain_text(calib),
        IMUCAM_CHAIN: imucam_chain_text(calib, sensor),
    }


def write_settings(parent: Path, calib: Calibration, sensor: str, dynamic: bool, prefix: str = "",
                   overrides: dict[str, Any] | None = None) -> Path:
    """Write the three files into ``parent/<prefix><digest>/`` (once per content); return the config's path.

    The folder is assembled beside its final place and renamed into it, so a
    runner never reads half of it, and concurrent writers of the same content
    agree on one folder.
    """
    texts = settings_texts(calib, sensor, dynamic, overrides)
    digest = hashlib.sha256("\0".join(f"{k}\0{v}" for k, v in sorted(texts.items())).encode()).hexdigest()[:12]
    folder = parent / f"{prefix}{digest}"
    if not (folder / CONFIG).is_file():
        parent.mkdir(parents=True, exist_ok=True)
        tmp = parent / f".{folder.name}.part{os.getpid()}"
        tmp.mkdir(exist_ok=True)
        for name, text in texts.items():
            (tmp / name).write_text(text)
        try:
            os.replace(tmp, folder)
        except OSError:  # another writer got there first with the same content
            for name in texts:
                (tmp / name).unlink(missing_ok=True)
            tmp.rmdir()
    return folder / CONFIG
