"""OKVIS2's YAML configuration from a dataset's calibration.

The template is OKVIS2's own ``config/euroc.yaml`` (commit 464180a; BSD-3,
Leutenegger et al.) with the sensor-specific parts filled in from the
dataset: each camera's ``T_SC`` (camera -> IMU, from the cameras' and the
IMU's ``T_BS``), image size, pinhole intrinsics and radial-tangential
distortion; the IMU's initial accelerometer bias ``a0`` (EuRoC's ADIS16448
value only for EuRoC, zero otherwise) and gravity (Zurich's 9.81007 for EuRoC,
the renderer's 9.81 for synthetic sequences). OKVIS2's tuned noise
densities, frontend and estimator settings stay as upstream ships them; the
debug display is off (the runner is headless, and the display thread would be
charged to the run). The checked demo configuration for the synthetic
sequence (vendor README) is exactly what this writes for it.
"""

from __future__ import annotations

import numpy as np

from pytest_slamsqueeze.datasets.base import Calibration, CameraModel

GRAVITY = {"euroc": 9.81007, "synthetic": 9.81}
EUROC_A0 = (-0.05, 0.09, 0.01)

TEMPLATE = """%YAML:1.0
# written by pytest-slamsqueeze from the {kind} calibration, starting from OKVIS2's config/euroc.yaml
cameras:
{cameras}

# additional camera parameters
camera_parameters:
    timestamp_tolerance: 0.005 # [s] stereo frame out-of-sync tolerance
    sync_cameras: [{sync}] # the cameras that will be synchronised
    image_delay: 0.00 # [s] timestamp_camera_correct = timestamp_camera - image_delay
    online_calibration: # some parameters to set the online
        do_extrinsics: false # Do we online-calibrate extrinsics?
        do_extrinsics_final_ba: false # Do we calibrate extrinsics in final BA?
        sigma_r: 0.01 # T_SCi position prior stdev [m]
        sigma_alpha: 0.05 # T_SCi orientation prior stdev [rad]

imu_parameters:
    use: true
    a_max: 176.0 # acceleration saturation [m/s^2]
    g_max: 7.8 # gyro saturation [rad/s]
    sigma_g_c: 20.0e-4 # gyro noise density [rad/s/sqrt(Hz)]
    sigma_a_c: 20.0e-3 # accelerometer noise density [m/s^2/sqrt(Hz)]
    sigma_bg: 0.01 # gyro bias prior [rad/s]
    sigma_ba: 0.1 # accelerometer bias prior [m/s^2]
    sigma_gw_c: 20.0e-5 # gyro drift noise density [rad/s^s/sqrt(Hz)]
    sigma_aw_c: 20.0e-3 # accelerometer drift noise density [m/s^2/sqrt(Hz)]
    g: {g} # Earth's acceleration due to gravity [m/s^2]
    g0: [ 0.0, 0.0, 0.0 ] # initial gyro bias [rad/s]
    a0: [ {a0} ] # initial accelerometer bias [m/s^2]
    # transform Body-Sensor (IMU): identity; the runner turns T_WS into body poses itself
    T_BS:
        [1.0000, 0.0000, 0.0000, 0.0000,
         0.0000, 1.0000, 0.0000, 0.0000,
         0.0000, 0.0000, 1.0000, 0.0000,
         0.0000, 0.0000, 0.0000, 1.0000]

# frontend: detection etc.
frontend_parameters:
    detection_threshold: 38.0 #42.0 # detection threshold. By default the uniformity radius in pixels
    absolute_threshold: 150.0 # absolute Harris corner threshold (noise floor)
    matching_threshold: 60.0 # BRISK descriptor matching threshold
    octaves: 0 # number of octaves for detection. 0 means single-scale at highest resolution
    max_num_keypoints: 700 # restrict to a maximum of this many keypoints per image (strongest ones)
    keyframe_overlap: 0.60 # minimum field-of-view overlap
    use_cnn: false # use the CNN (if available) to filter out dynamic content / sky
    parallelise_detection: true # Run parallel detect & describe.
    num_matching_threads: 4 # Parallelise matching with this number of threads.

# estimator parameters
estimator_parameters:
    num_keyframes: 5 # number of keyframes in optimisation window
    num_loop_closure_frames: 3 # number of loop closure frames in optimisation window
    num_imu_frames: 3 # number of frames linked by most recent nonlinear IMU error terms
    do_loop_closures: true # whether to do VI-SLAM or VIO
    do_final_ba: false # Whether to run a full final BA
    enforce_realtime: false # whether to limit the time budget for optimisation
    realtime_min_iterations: 3 # minimum number of iterations always performed
    realtime_max_iterations: 10 # never do more than these, even if not converged
    realtime_time_limit: 0.035 # time budget for realtime optimisation [s]
    realtime_num_threads: 3 # number of threads for the realtime optimisation
    full_graph_iterations: 15 # don't do more than these for the full (background) optimisation
    full_graph_num_threads: 3 # number of threads for the full (background) optimisation

# some options for how and what to output
output_parameters:
    display_matches: false  # displays debug video and matches. May be slow.
    display_overhead: false # debug overhead image. Is slow.
"""

CAMERA = """     - {{T_SC:
        [ {t_sc} ],
        image_dimension: [{width}, {height}],
        distortion_coefficients: [{distortion}],
        distortion_type: radialtangential,
        focal_length: [{fx}, {fy}],
        principal_point: [{cx}, {cy}],
        camera_type: gray, #gray, rgb, gray+depth, rgb+depth
        slam_use: okvis}} #none, okvis, okvis-depth, okvis-virtual
"""


def _num(v: float) -> str:
    return repr(float(v))


def t_sc(cam: CameraModel, t_bs_imu: np.ndarray) -> np.ndarray:
    """Camera -> IMU: OKVIS2's sensor frame S is the IMU; the calibration gives both in the body frame."""
    return np.linalg.inv(t_bs_imu) @ np.asarray(cam.T_BS, dtype=float)


def settings_text(calib: Calibration, kind: str) -> str:
    """OKVIS2's YAML for a stereo-inertial run on a sequence with this calibration."""
    if calib.imu is None:
        raise ValueError("OKVIS2 needs an IMU calibration (imu0/sensor.yaml)")
    cams = [calib.cameras[name] for name in ("cam0", "cam1") if name in calib.cameras]
    if len(cams) != 2:
        raise ValueError(f"OKVIS2 stereo-inertial needs cam0 and cam1, the calibration has {', '.join(calib.cameras)}")
    t_bs_imu = np.asarray(calib.imu.T_BS, dtype=float)
    blocks = []
    for cam in cams:
        dist = list(cam.distortion)
        if len(dist) == 5 and dist[4] != 0.0:
            raise ValueError(f"OKVIS2's radial-tangential model has 4 coefficients; k3 = {dist[4]} is not zero")
        blocks.append(CAMERA.format(
            t_sc=", ".join(_num(v) for v in t_sc(cam, t_bs_imu).ravel()), width=cam.width, height=cam.height,
            distortion=", ".join(_num(v) for v in dist[:4]), fx=_num(cam.fx), fy=_num(cam.fy), cx=_num(cam.cx),
            cy=_num(cam.cy)))
    a0 = EUROC_A0 if kind == "euroc" else (0.0, 0.0, 0.0)
    return TEMPLATE.format(kind=kind, cameras="\n".join(blocks), sync="0, 1", g=_num(GRAVITY.get(kind, 9.81)),
                           a0=", ".join(_num(v) for v in a0))
