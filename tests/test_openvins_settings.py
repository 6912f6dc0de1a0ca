"""OpenVINS's settings writer: the three files, read back the way OpenVINS reads them (cv::FileStorage)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from pytest_slamsqueeze.core.trajectory import Trajectory
from pytest_slamsqueeze.datasets.base import Calibration, CameraModel, ImuModel
from pytest_slamsqueeze.systems.openvins import settings as ov


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _pose(r: np.ndarray, t: list[float]) -> list[list[float]]:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, t
    return m.tolist()


def _calibration(imu_T_BS: list[list[float]] | None = None, distortion: list[float] | None = None) -> Calibration:
    cam0 = CameraModel(752, 480, 458.0, 457.0, 376.0, 240.0, distortion or [-0.28, 0.07, 1e-4, 2e-5],
                       _pose(_rot_z(90), [0.01, -0.05, 0.0]))
    cam1 = CameraModel(752, 480, 459.0, 458.0, 377.0, 241.0, [-0.27, 0.06, 0.0, 0.0],
                       _pose(_rot_z(90), [0.01, 0.06, 0.0]))
    imu = ImuModel(200.0, 1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3, imu_T_BS or np.eye(4).tolist())
    return Calibration(rate_hz=20.0, cameras={"cam0": cam0, "cam1": cam1}, baseline_m=0.11, imu=imu)


def _read(path: Path) -> cv2.FileStorage:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened(), path
    return fs


def _matrix(node: cv2.FileNode) -> np.ndarray:
    return np.array([[node.at(i).at(j).real() for j in range(node.at(i).size())] for i in range(node.size())])


def _bool(node: cv2.FileNode) -> bool:
    """As OpenVINS's parser reads a bool: an integer 0/1 (newer OpenCV reads `true` so) or the word."""
    if node.isInt():
        return bool(int(node.real()))
    assert node.string() in ("true", "false"), node.string()
    return node.string() == "true"


def _vector(node: cv2.FileNode) -> list[float]:
    return [node.at(i).real() for i in range(node.size())]


def test_stereo_files_carry_the_calibration(tmp_path: Path) -> None:
    imu_T_BS = _pose(_rot_z(30), [0.1, 0.2, 0.3])  # the IMU is not the body: T_imu_cam must go through it
    calib = _calibration(imu_T_BS)
    config = ov.write_settings(tmp_path, calib, "stereo-inertial", dynamic=True)
    assert sorted(p.name for p in config.parent.iterdir()) == sorted([ov.CONFIG, ov.IMU_CHAIN, ov.IMUCAM_CHAIN])

    est = _read(config)
    assert est.getNode("max_cameras").real() == 2
    assert _bool(est.getNode("use_stereo")) is True
    assert _bool(est.getNode("init_dyn_use")) is True
    assert est.getNode("relative_config_imu").string() == ov.IMU_CHAIN
    assert est.getNode("relative_config_imucam").string() == ov.IMUCAM_CHAIN
    assert est.getNode("track_frequency").real() > calib.rate_hz
    assert est.getNode("gravity_mag").isReal()

    chain = _read(config.parent / ov.IMUCAM_CHAIN)
    for name in ("cam0", "cam1"):
        cam, node = calib.cameras[name], chain.getNode(name)
        want = np.linalg.inv(np.array(imu_T_BS)) @ np.array(cam.T_BS)
        np.testing.assert_allclose(_matrix(node.getNode("T_imu_cam")), want, atol=1e-12)
        assert _vector(node.getNode("intrinsics")) == [cam.fx, cam.fy, cam.cx, cam.cy]
        assert _vector(node.getNode("distortion_coeffs")) == pytest.approx(cam.distortion)
        assert _vector(node.getNode("resolution")) == [752, 480]
        assert node.getNode("distortion_model").string() == "radtan"
    assert _vector(chain.getNode("cam0").getNode("cam_overlaps")) == [1]
    # the real stays real: OpenCV would read "0" in a matrix as an integer
    assert "[0.0, 0.0, 0.0, 1.0]" in (config.parent / ov.IMUCAM_CHAIN).read_text()

    imu_fs = _read(config.parent / ov.IMU_CHAIN)  # keep the storage alive while its nodes are read
    imu = imu_fs.getNode("imu0")
    assert imu.getNode("gyroscope_noise_density").real() == pytest.approx(1.6968e-4)
    assert imu.getNode("gyroscope_random_walk").real() == pytest.approx(1.9393e-5)
    assert imu.getNode("accelerometer_noise_density").real() == pytest.approx(2.0e-3)
    assert imu.getNode("accelerometer_random_walk").real() == pytest.approx(3.0e-3)
    assert imu.getNode("update_rate").real() == 200.0
    np.testing.assert_array_equal(_matrix(imu.getNode("Tw")), np.eye(3))


def test_mono_writes_one_camera_and_static_init(tmp_path: Path) -> None:
    config = ov.write_settings(tmp_path, _calibration(), "mono-inertial", dynamic=False)
    est = _read(config)
    assert est.getNode("max_cameras").real() == 1
    assert _bool(est.getNode("use_stereo")) is False
    assert _bool(est.getNode("init_dyn_use")) is False
    chain = _read(config.parent / ov.IMUCAM_CHAIN)
    assert not chain.getNode("cam0").empty() and chain.getNode("cam1").empty()


def test_same_content_same_folder_other_content_other_folder(tmp_path: Path) -> None:
    calib = _calibration()
    a = ov.write_settings(tmp_path, calib, "stereo-inertial", dynamic=True, prefix="x-")
    b = ov.write_settings(tmp_path, calib, "stereo-inertial", dynamic=True, prefix="x-")
    c = ov.write_settings(tmp_path, calib, "stereo-inertial", dynamic=False, prefix="x-")
    d = ov.write_settings(tmp_path, calib, "stereo-inertial", dynamic=True, prefix="x-", overrides={"num_pts": 150})
    assert a == b and len({a, c, d}) == 3
    assert a.parent.name.startswith("x-")
    assert _read(d).getNode("num_pts").real() == 150
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no half-written folder left


@pytest.mark.parametrize("sensor", ["stereo", "mono", "rgbd-inertial"])
def test_visual_only_and_rgbd_sensors_are_refused(sensor: str) -> None:
    with pytest.raises(ValueError, match="visual-inertial"):
        ov.settings_texts(_calibration(), sensor, dynamic=True)


def test_missing_imu_or_camera_is_named() -> None:
    calib = _calibration()
    calib.imu = None
    with pytest.raises(ValueError, match="IMU calibration"):
        ov.settings_texts(calib, "stereo-inertial", dynamic=True)
    calib = _calibration()
    del calib.cameras["cam1"]
    with pytest.raises(ValueError, match="cam0, cam1"):
        ov.settings_texts(calib, "stereo-inertial", dynamic=True)


def test_a_fifth_distortion_coefficient_is_refused_unless_zero() -> None:
    ov.settings_texts(_calibration(distortion=[-0.2, 0.05, 0.0, 0.0, 0.0]), "stereo-inertial", dynamic=True)
    with pytest.raises(ValueError, match="k1 k2 p1 p2"):
        ov.settings_texts(_calibration(distortion=[-0.2, 0.05, 0.0, 0.0, 0.01]), "stereo-inertial", dynamic=True)


# -- static or dynamic initialisation ------------------------------------------------
def _imu(t0: float, seconds: float, gyro: float, acc_wobble: float) -> np.ndarray:
    t = t0 + np.arange(0, seconds, 1 / 200.0)
    out = np.zeros((len(t), 7))
    out[:, 0] = t
    out[:, 3] = gyro
    out[:, 6] = 9.81 + acc_wobble * np.sin(2 * np.pi * 3 * t)
    return out


def _trajectory(t0: float, speed: float) -> Trajectory:
    t = t0 + np.arange(0, 3, 0.01)
    xyz = np.zeros((len(t), 3))
    xyz[:, 0] = speed * (t - t0)
    quat = np.tile([1.0, 0, 0, 0], (len(t), 1))
    return Trajectory(t, xyz, quat)


def test_rest_from_ground_truth_wins_over_a_vibrating_imu() -> None:
    shaky = _imu(100.0, 3, gyro=0.2, acc_wobble=0.5)  # a hovering MAV's IMU: not still
    assert ov.starts_at_rest(100.0, shaky, _trajectory(100.0, speed=0.01))
    assert not ov.starts_at_rest(100.0, shaky, _trajectory(100.0, speed=0.5))


def test_rest_from_the_imu_without_ground_truth() -> None:
    assert ov.starts_at_rest(5.0, _imu(5.0, 3, gyro=0.001, acc_wobble=0.01))
    assert not ov.starts_at_rest(5.0, _imu(5.0, 3, gyro=0.3, acc_wobble=0.01))
    assert not ov.starts_at_rest(5.0, _imu(5.0, 3, gyro=0.001, acc_wobble=1.0))
    # ground truth that does not cover the window is not used
    assert ov.starts_at_rest(5.0, _imu(5.0, 3, gyro=0.001, acc_wobble=0.01), _trajectory(50.0, speed=1.0))
    with pytest.raises(ValueError, match="no IMU samples"):
        ov.starts_at_rest(50.0, _imu(5.0, 3, gyro=0.0, acc_wobble=0.0))


def test_initialisation_mode() -> None:
    assert ov.dynamic_initialisation("auto", at_rest=False) is True
    assert ov.dynamic_initialisation("auto", at_rest=True) is False
    assert ov.dynamic_initialisation("static", at_rest=False) is False
    assert ov.dynamic_initialisation("dynamic", at_rest=True) is True
    with pytest.raises(ValueError, match="auto, static, dynamic"):
        ov.dynamic_initialisation("sometimes", at_rest=True)
