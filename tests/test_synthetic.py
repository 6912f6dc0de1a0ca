"""The synthetic renderer: read back by the EuRoC reader, IMU against the ground truth, geometry, determinism.

The last test runs real ORB-SLAM3 on a rendered sequence (skipped without
pyorbslam3): that the images, calibration and ground truth agree with each
other is best proven by a SLAM system tracking them to millimetres.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import capability
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.datasets.synthetic import Params, Renderer, ensure_rendered, frame_stamps_ns, render, synth_main
from pytest_slamsqueeze.core.trajectory import quat_wxyz_to_rotation

SMALL = dict(frames=30, width=188, height=120)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", seed=7, **SMALL)


def _truth_table(root: Path) -> np.ndarray:
    return np.loadtxt(root / "mav0" / "state_groundtruth_estimate0" / "data.csv", delimiter=",", dtype=np.float64)


def test_reads_back_with_the_euroc_reader(small):
    seq = open_dataset("synthetic", small)
    assert seq.kind == "synthetic" and seq.warnings == []
    assert len(seq.frames) == 30 and {"stereo", "imu"} <= seq.modalities
    assert np.allclose(np.diff([f.stamp for f in seq.frames]), 0.05, atol=1e-6)
    c = seq.calibration()
    cam0, cam1 = c.cameras["cam0"], c.cameras["cam1"]
    assert (cam0.width, cam0.height) == (188, 120) and cam0.fx == pytest.approx(458 * 188 / 752)
    assert cam0.distortion == [0, 0, 0, 0]
    assert c.baseline_m == pytest.approx(0.11)
    t_c0_c1 = np.linalg.inv(np.asarray(cam0.T_BS)) @ np.asarray(cam1.T_BS)
    assert np.allclose(t_c0_c1, [[1, 0, 0, 0.11], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])  # rectified
    assert c.imu.rate_hz == 200 and c.rate_hz == 20
    imu, gt = seq.imu(), seq.groundtruth()
    assert len(imu) == 291 and imu[0, 0] == pytest.approx(seq.frames[0].stamp)
    assert np.array_equal(gt.stamps, imu[:, 0])  # truth at every IMU stamp, camera stamps among them
    assert set(np.round([f.stamp for f in seq.frames], 6)) <= set(np.round(gt.stamps, 6))
    images = seq.load(seq.frames[5], "stereo")
    assert images["left"].shape == (120, 188) and images["left"].dtype == np.uint8
    assert images["left"].std() > 30  # textured, not a blank wall
    meta = (small / "synthetic.yaml").read_text()
    assert "seed: 7" in meta and (small / "README.txt").is_file()


def test_depth_stays_in_a_sensible_range(small):
    import yaml

    lo, hi = yaml.safe_load((small / "synthetic.yaml").read_text())["cam0_depth_m"]
    assert 0.7 <= lo < hi <= 5.0


def test_imu_matches_finite_differences_of_the_ground_truth(small):
    seq = open_dataset("synthetic", small)
    imu = seq.imu()
    table = _truth_table(small)
    t = (table[:, 0] - table[0, 0]) / 1e9
    p, q, v = table[:, 1:4], table[:, 4:8], table[:, 8:11]
    dt = t[1] - t[0]
    r_wb = quat_wxyz_to_rotation(q)
    # velocity and acceleration in the world frame from central differences
    assert np.abs((p[2:] - p[:-2]) / (2 * dt) - v[1:-1]).max() < 1e-3
    a_w = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt**2
    acc = np.einsum("nji,nj->ni", r_wb[1:-1], a_w - [0, 0, -9.81])
    assert np.abs(acc - imu[1:-1, 4:7]).max() < 0.03  # the second difference itself errs by ~0.015
    assert np.linalg.norm(imu[:, 4:7], axis=1).mean() == pytest.approx(9.81, abs=0.5)
    # body angular velocity from consecutive orientations: log(R_i^T R_i+1) / dt ~ mean of the two rates
    rel = np.einsum("nji,njk->nik", r_wb[:-1], r_wb[1:])
    omega = Rotation.from_matrix(rel).as_rotvec() / dt
    assert np.abs(omega - 0.5 * (imu[:-1, 1:4] + imu[1:, 1:4])).max() < 1e-4  # world-frame rates: 0.1
    assert np.abs(imu[:, 1:4]).max() > 0.1  # it does rotate
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # no sign flips between samples


def test_noise_option_adds_noise_and_records_biases(tmp_path):
    clean = render(tmp_path / "clean", frames=3, width=32, height=24)
    noisy = render(tmp_path / "noisy", frames=3, width=32, height=24, imu_noise=True)
    a, b = (open_dataset("synthetic", r).imu() for r in (clean, noisy))
    diff = b[:, 1:] - a[:, 1:]
    truth = _truth_table(noisy)
    assert 0 < np.abs(diff[:, 3:]).mean() < 0.2
    assert np.allclose(diff.mean(axis=0), truth[:, 11:17].mean(axis=0), atol=0.02)  # bias in the truth
    assert np.all(_truth_table(clean)[:, 11:17] == 0)


def test_same_seed_same_bytes_other_seed_other_images(tmp_path):
    kw = dict(frames=3, width=64, height=48)
    a, b = render(tmp_path / "a", seed=3, jobs=2, **kw), render(tmp_path / "b", seed=3, jobs=1, **kw)
    c = render(tmp_path / "c", seed=4, **kw)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 3 * 2 + 4 + 2 + 2 + 3  # images, cam csv+yaml, imu, truth, body/README/synthetic.yaml
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    png = next(p for p in files if p.suffix == ".png")
    assert (a / png).read_bytes() != (c / png).read_bytes()


def _subpixel_match(left: np.ndarray, right: np.ndarray, y: int, x: int, guess: float, half: int = 7) -> float | None:
    """Right-image x of the left patch at (y, x), searched +-6 px around ``x - guess``."""
    tpl = left[y - half : y + half + 1, x - half : x + half + 1].astype(np.float32)
    x0 = int(round(x - guess)) - 6
    if tpl.std() < 10 or x0 - half < 0 or x0 + half + 13 > right.shape[1]:
        return None
    strip = right[y - half : y + half + 1, x0 - half : x0 + half + 13].astype(np.float32)
    cost = cv2.matchTemplate(strip, tpl, cv2.TM_SQDIFF)[0]
    k = int(np.argmin(cost))
    if not 0 < k < len(cost) - 1:
        return None
    a, b, c = cost[k - 1 : k + 2]
    return x0 + k + 0.5 * (a - c) / (a - 2 * b + c)


def test_stereo_disparity_is_baseline_times_focal_over_depth():
    params = Params(frames=1, width=376, height=240, image_noise=0.0, seed=1)
    renderer = Renderer(params)
    (left, right), (depth, _) = renderer.stereo(0, int(frame_stamps_ns(params)[0]))
    f, b = params.focal(), params.baseline_m
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(300):
        y, x = int(rng.integers(10, 230)), int(rng.integers(60, 366))
        expected = f * b / depth[y, x]
        xr = _subpixel_match(left, right, y, x, expected)
        if xr is not None:
            errors.append((x - xr) - expected)
    errors = np.array(errors)
    assert len(errors) > 150
    assert abs(np.median(errors)) < 0.05 and np.median(np.abs(errors)) < 0.15


def test_images_agree_with_ground_truth_and_calibration(small):
    """A point seen in frame 0 reprojects, through the written poses and intrinsics, onto frame 8."""
    seq = open_dataset("synthetic", small)
    params = Params(seed=7, **SMALL)
    (_, _), (depth0, _) = Renderer(params).stereo(0, int(frame_stamps_ns(params)[0]))
    cam = seq.calibration().cameras["cam0"]
    k = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
    gt = seq.camera_groundtruth("cam0")
    pose = {}
    for i in (0, 8):
        j = int(np.argmin(np.abs(gt.stamps - seq.frames[i].stamp)))
        pose[i] = (quat_wxyz_to_rotation(gt.quat_wxyz[j])[0], gt.xyz[j])
    img0, img8 = (seq.load(seq.frames[i], "mono")["image"].astype(np.float32) for i in (0, 8))
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(200):
        y, x = int(rng.integers(12, 108)), int(rng.integers(12, 176))
        p_c0 = depth0[y, x] * np.linalg.solve(k, [x, y, 1.0])
        p_w = pose[0][0] @ p_c0 + pose[0][1]
        p_c8 = pose[8][0].T @ (p_w - pose[8][1])
        u, v = (k @ (p_c8 / p_c8[2]))[:2]
        if not (10 < u < 178 and 10 < v < 110):
            continue
        tpl = img0[y - 5 : y + 6, x - 5 : x + 6]
        if tpl.std() < 15:
            continue
        ui, vi = int(round(u)), int(round(v))
        win = img8[max(vi - 9, 0) : vi + 10, max(ui - 9, 0) : ui + 10]
        if win.shape != (19, 19):
            continue
        cost = cv2.matchTemplate(win, tpl, cv2.TM_SQDIFF_NORMED)
        dy, dx = np.unravel_index(np.argmin(cost), cost.shape)
        errors.append(np.hypot(ui - 4 + dx - u, vi - 4 + dy - v))
    assert len(errors) > 50
    assert np.median(errors) < 1.0  # view change of 0.4 s warps the patch; a wrong pose is off by many pixels


def test_synth_command(tmp_path, capsys):
    out = tmp_path / "cli"
    assert synth_main([str(out), "--frames", "2", "--seed", "5", "--width", "32", "--height", "24"]) == 0
    assert len(open_dataset("synthetic", out).frames) == 2
    assert "2 stereo frames" in capsys.readouterr().out
    other = tmp_path / "other"
    other.mkdir()
    (other / "precious.txt").write_text("x")
    assert synth_main([str(other), "--frames", "1"]) == 2
    assert (other / "precious.txt").is_file()
    assert synth_main([str(tmp_path / "none"), "--frames", "0"]) == 2
    with pytest.raises(ValueError, match="too small"):
        render(tmp_path / "tiny", frames=1, width=32, height=24, room=(2.0, 2.0, 2.0))


def test_ensure_rendered_reuses_a_matching_render_and_replaces_others(tmp_path):
    out = tmp_path / "cache" / "seq"
    kw = dict(frames=2, width=32, height=24)
    ensure_rendered(out, seed=1, **kw)
    meta = out / "synthetic.yaml"
    stamp = meta.stat().st_mtime_ns
    ensure_rendered(out, seed=1, **kw)
    assert meta.stat().st_mtime_ns == stamp  # same parameters: not rendered again
    ensure_rendered(out, seed=2, **kw)
    assert "seed: 2" in meta.read_text()
    assert not list(out.parent.glob(".*partial*"))  # no half-written sibling left behind


ORB_SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    import numpy as np
    import pyorbslam3
    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.systems.orbslam3.settings import write_settings
    from pytest_slamsqueeze.systems.orbslam3.adapter import training_images
    from pytest_slamsqueeze.systems.orbslam3.vocabulary import train_file

    seq, work = open_dataset("synthetic", sys.argv[1]), Path(sys.argv[2])
    images, where = training_images(seq, seq.frames, Path(sys.argv[3]))  # out of sample, as the adapter does
    vocab = train_file(images, work / "voc.txt")
    print("VOCABULARY " + where)
    settings = write_settings(work / "settings.yaml", seq.calibration(), "stereo")
    slam = pyorbslam3.Slam(str(vocab), str(settings), pyorbslam3.Sensor.STEREO)
    states, times = [], []
    for f in seq.frames:
        im = seq.load(f, "stereo")
        t = time.perf_counter()
        res = slam.track_stereo(im["left"], im["right"], f.stamp)
        times.append(time.perf_counter() - t)
        states.append(str(res.state).rsplit(".", 1)[-1])
    slam.shutdown()
    slam.save_trajectory_tum(str(work / "est.tum"))
    print("RESULT " + json.dumps({"ok": states.count("OK"), "ms": 1000 * float(np.mean(times))}))
    """
)


def _ate_se3(gt, est) -> float:
    """RMSE after Umeyama SE(3) alignment, nearest-stamp association (|dt| <= 0.01 s)."""
    j = np.clip(np.searchsorted(gt.stamps, est.stamps), 1, len(gt) - 1)
    j = np.where(np.abs(gt.stamps[j - 1] - est.stamps) < np.abs(gt.stamps[j] - est.stamps), j - 1, j)
    keep = np.abs(gt.stamps[j] - est.stamps) <= 0.01
    g, e = gt.xyz[j[keep]], est.xyz[keep]
    u, _, vt = np.linalg.svd((g - g.mean(0)).T @ (e - e.mean(0)))
    s = np.diag([1, 1, np.sign(np.linalg.det(u @ vt))])
    r = u @ s @ vt
    aligned = (e - e.mean(0)) @ r.T + g.mean(0)
    return float(np.sqrt(np.mean(np.sum((aligned - g) ** 2, axis=1))))


def test_orbslam3_stereo_tracks_the_rendered_sequence(tmp_path, squeeze_cache):
    capability.importorskip("orbslam3", "pyorbslam3")
    from pytest_slamsqueeze.core.trajectory import read_tum

    # both renders (this one and the vocabulary's other seed) are kept in the tests' cache: ~50 s on 2 cores
    root = ensure_rendered(squeeze_cache / "synthetic" / "test-seed0-200", frames=200, seed=0)
    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.systems.orbslam3.adapter import training_images

    seq = open_dataset("synthetic", root)
    training_images(seq, seq.frames, squeeze_cache)  # outside the 300 s below
    # in a subprocess: ORB-SLAM3 kills its whole process on a bad vocabulary or settings file
    proc = subprocess.run([sys.executable, "-c", ORB_SCRIPT, str(root), str(tmp_path), str(squeeze_cache)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
    result = json.loads(proc.stdout.split("RESULT ")[-1])
    assert result["ok"] >= 198, result
    est = read_tum(tmp_path / "est.tum")
    assert len(est) >= 198
    ate = _ate_se3(open_dataset("synthetic", root).camera_groundtruth("cam0"), est)
    print(f"ORB-SLAM3 stereo, 200 frames: {result['ok']}/200 OK, {result['ms']:.1f} ms/frame, ATE {ate:.4f} m")
    assert ate < 0.02
