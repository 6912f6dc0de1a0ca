"""ORB-SLAM3 through the ``pyorbslam3`` wheel.

Tracking failure, as the paper counts it, is ORB-SLAM3 losing track without
relocalising, or resetting its map (the reset deletes every pose of the old
map from the saved trajectory). ORB-SLAM3 reports ``LOST`` only after its
relocalisation attempts ran out, and the frame after it starts a new map, so
both are read off the per-frame tracking state. The trajectory is saved with
ORB-SLAM3's EuRoC writer, which keeps the largest map only (its TUM writer
mixes frames of every map in one frame of reference). Saving with no keyframe
in any map segfaults (or hangs) inside ORB-SLAM3, so when the last frame was
not tracked the save runs in a forked child, and a crash there means "no
poses" instead of a lost run.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pytest_slamsqueeze.core import isolated
from pytest_slamsqueeze.core.files import content_file
from pytest_slamsqueeze.run.adapter import SystemAdapter, TrackOutput
from pytest_slamsqueeze.datasets.base import Calibration, FrameRef, Sequence
from pytest_slamsqueeze.core.trajectory import Trajectory, quat_wxyz_to_rotation, read_tum, rotation_to_quat_wxyz, write_tum

from . import settings as settings_mod
from . import vocabulary

if TYPE_CHECKING:
    import filelock

TRACKING = ("OK", "OK_KLT", "RECENTLY_LOST")  # states in which the active map has keyframes
SAVE_ENDS = {"signal": "died", "deadlock": "hung on a lock", "timeout": "hung", "exited": "failed"}
SENSOR_NAMES = {
    "mono": "MONOCULAR",
    "stereo": "STEREO",
    "rgbd": "RGBD",
    "mono-inertial": "IMU_MONOCULAR",
    "stereo-inertial": "IMU_STEREO",
    "rgbd-inertial": "IMU_RGBD",
}


def _state_name(state: Any) -> str:
    return str(state).rsplit(".", 1)[-1]


class OrbSlam3(SystemAdapter):
    name = "orbslam3"
    sensors = tuple(SENSOR_NAMES)
    paper_sensors = ("stereo", "stereo-inertial")  # the paper's "ORB-SLAM3" and "ORB-SLAM3-I" rows
    versions_of = ("pyorbslam3",)
    sensor_notes = {
        "mono": "does not work on the embedded synthetic sequence: uncapped, no run succeeded (issue 11); "
                "monocular initialisation there is not investigated yet -- use stereo or a recording",
        "mono-inertial": "does not work on the embedded synthetic sequence: 9 poses of 500 uncapped (issue 11); "
                         "not investigated yet -- use stereo-inertial or a recording",
    }

    @classmethod
    def missing(cls) -> str | None:
        try:
            import pyorbslam3  # noqa: F401
        except ImportError as exc:
            return f"pyorbslam3 is not installed or cannot load ({exc}); pip install pyorbslam3"
        return None

    # -- pytest process ----------------------------------------------------
    def prepare(self, sequence: Sequence, frames: list[FrameRef], sensor: str, cache_dir: Path) -> dict[str, Any]:
        vocab, source = self._vocabulary(sequence, cache_dir, frames)
        calib = sequence.calibration()
        text = settings_mod.settings_text(calib, sensor)
        settings = content_file(cache_dir / "orbslam3" / "settings", f"{sequence.kind}-{sensor}", text, ".yaml")
        cam = calib.cameras.get("cam0") or calib.cameras["rgb"]
        return {
            "vocabulary": str(vocab),
            "vocabulary_source": source,
            "settings": str(settings),
            "T_BS": cam.T_BS,
        }

    def _vocabulary(self, sequence: Sequence, cache_dir: Path,
                    frames: list[FrameRef] | None = None) -> tuple[Path, str]:
        """Which vocabulary, by ``SLAMSQUEEZE_ORB_VOCABULARY``: auto (default), download, train, or a path.

        auto: ``PYORBSLAM3_VOCAB``, else a cached ORBvoc.txt, else one trained
        from the sequence (no network). download: the published ORBvoc.txt,
        fetched once and checked against its SHA-1.
        """
        mode = os.environ.get("SLAMSQUEEZE_ORB_VOCABULARY", "auto")
        env = os.environ.get("PYORBSLAM3_VOCAB")
        cached = Path(
            os.environ.get("PYORBSLAM3_CACHE")
            or Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "pyorbslam3"
        ) / "ORBvoc.txt"
        if mode not in ("auto", "download", "train"):
            if not Path(mode).is_file():
                raise FileNotFoundError(f"SLAMSQUEEZE_ORB_VOCABULARY={mode}: no such vocabulary file")
            return Path(mode), f"SLAMSQUEEZE_ORB_VOCABULARY={mode}"
        if mode == "auto" and env and Path(env).is_file():
            return Path(env), f"PYORBSLAM3_VOCAB={env}"
        if mode in ("auto", "download") and cached.is_file():
            return cached, f"cached ORBvoc.txt ({cached})"
        if mode == "download":
            url = os.environ.get("SLAMSQUEEZE_ORB_VOCABULARY_URL", vocabulary.ORBVOC_URL)
            sha1 = os.environ.get("SLAMSQUEEZE_ORB_VOCABULARY_SHA1", vocabulary.ORBVOC_SHA1)
            with _locked(cached.with_suffix(".lock")):
                if not cached.is_file():
                    vocabulary.download_orbvoc(cached, url, sha1)
            return cached, f"downloaded ORBvoc.txt from {url} (SHA-1 {sha1})"
        images, where = training_images(sequence, frames or sequence.frames, cache_dir)
        key = vocabulary.images_key(images, 10, 4)
        out = cache_dir / "orbslam3" / "vocabulary" / f"{sequence.kind}-{key}-k10L4.txt"
        with _locked(out.with_suffix(".lock")):  # xdist workers share one training
            if not out.is_file():
                vocabulary.train_file(images, out)
        return out, f"trained k=10 L=4 from {where}"

    # -- runner process ----------------------------------------------------
    def start(self, options: dict[str, Any], sensor: str, calibration: Calibration) -> None:
        import pyorbslam3

        self._sensor = sensor
        self._inertial = sensor.endswith("inertial")
        self._options = options
        self._T_BS = np.asarray(options.get("T_BS", np.eye(4).tolist()), dtype=float)
        self._threads_before = isolated.threads()  # the interpreter's and NumPy's, not ORB-SLAM3's
        self._slam = pyorbslam3.Slam(
            options["vocabulary"], options["settings"], getattr(pyorbslam3.Sensor, SENSOR_NAMES[sensor])
        )
        self._ever_ok = False
        self._lost_streaks: list[int] = []  # first frame of each LOST streak
        self._recovered_after: int | None = None  # first OK frame after the last loss
        self._last_state = ""

    def track(self, frame: FrameRef, images: dict[str, np.ndarray], imu: np.ndarray) -> TrackOutput:
        imu_arg = imu if self._inertial else None
        base = self._sensor.split("-")[0]
        if base == "stereo":
            res = self._slam.track_stereo(images["left"], images["right"], frame.stamp, imu=imu_arg)
        elif base == "rgbd":
            res = self._slam.track_rgbd(images["rgb"], images["depth"], frame.stamp, imu=imu_arg)
        else:
            res = self._slam.track_monocular(images["image"], frame.stamp, imu=imu_arg)
        state = _state_name(res.state)
        self._observe(frame.index, state)
        if not res.pose_valid:
            return TrackOutput(False, state)
        t_wb = np.asarray(res.pose_wc, dtype=float) @ np.linalg.inv(self._T_BS)
        quat = rotation_to_quat_wxyz(t_wb[:3, :3])
        return TrackOutput(True, state, tuple(t_wb[:3, 3]), tuple(quat))

    def _observe(self, index: int, state: str) -> None:
        """ORB-SLAM3 reports LOST only once relocalisation has failed; its next frame starts a new map."""
        if state in ("OK", "OK_KLT"):
            self._ever_ok = True
            if self._lost_streaks and self._recovered_after is None:
                self._recovered_after = index
        elif state == "LOST" and self._last_state != "LOST":
            self._lost_streaks.append(index)
            self._recovered_after = None
        self._last_state = state

    def failure(self) -> str | None:
        if not self._ever_ok:
            return "never initialised"
        if not self._lost_streaks:
            return None
        frames = ", ".join(str(i) for i in self._lost_streaks[:5]) + (" ..." if len(self._lost_streaks) > 5 else "")
        if self._recovered_after is None:
            return f"tracking lost at frame {self._lost_streaks[-1]} without relocalisation"
        return (f"map reset: tracking lost at frame {frames} and ORB-SLAM3 started a new map, "
                "discarding the poses of the old one")

    def finish(self, trajectory_path: Path) -> None:
        self._slam.shutdown()
        raw = trajectory_path.with_name("trajectory_orbslam3.txt")
        if self._last_state in TRACKING:
            self._save(raw)  # the map being tracked has keyframes: the save cannot crash
        else:
            self._save_isolated(raw)
        traj = read_tum(raw) if raw.is_file() else Trajectory.empty()
        write_tum(trajectory_path, self._to_body(traj))

    def _save(self, path: Path) -> None:
        """ORB-SLAM3's EuRoC writer keeps only the largest map; its TUM writer mixes every map's frames."""
        self._slam.save_trajectory_euroc(str(path) + ".euroc")
        _euroc_to_tum(Path(str(path) + ".euroc"), path)

    def _save_isolated(self, path: Path, timeout_s: float = 30.0) -> None:
        """Save in a forked child when no map may have a keyframe (ORB-SLAM3 then reads garbage).

        ORB-SLAM3's Shutdown does not wait for its mapping threads, and a fork
        copies any map lock they hold, locked: so the fork waits until they
        are quiet. The child dies by itself after ``timeout_s`` and is
        killed the moment it deadlocks (see core.isolated).
        """
        left = isolated.wait_for_quiet_threads(self._threads_before, timeout_s=5.0)
        self._save_outcome = isolated.call_in_child(lambda: self._save(path), timeout_s)
        self._save_outcome_threads = len(left)
        if not self._save_outcome.ok:
            path.unlink(missing_ok=True)

    def _to_body(self, traj: Trajectory) -> Trajectory:
        """ORB-SLAM3 saves camera poses (body poses for inertial); ground truth is the body's."""
        if self._inertial or len(traj) == 0 or np.allclose(self._T_BS, np.eye(4)):
            return traj
        t_wc = np.tile(np.eye(4), (len(traj), 1, 1))
        t_wc[:, :3, :3] = quat_wxyz_to_rotation(traj.quat_wxyz)
        t_wc[:, :3, 3] = traj.xyz
        t_wb = t_wc @ np.linalg.inv(self._T_BS)
        return Trajectory(traj.stamps, t_wb[:, :3, 3], rotation_to_quat_wxyz(t_wb[:, :3, :3]))

    def info(self) -> dict[str, Any]:
        out = {
            "vocabulary": self._options.get("vocabulary"),
            "vocabulary_source": self._options.get("vocabulary_source"),
            "settings": self._options.get("settings"),
        }
        outcome = getattr(self, "_save_outcome", None)
        if outcome is not None:
            out["isolated_save"] = {"how": outcome.how, "detail": outcome.detail, "seconds": round(outcome.seconds, 3),
                                    "threads_busy_at_fork": self._save_outcome_threads}
            if not outcome.ok:
                out["save_crash"] = f"ORB-SLAM3 {SAVE_ENDS.get(outcome.how, 'failed')} saving its trajectory " + (
                    f"({outcome.detail}): no map with a keyframe")
        return out


MIN_TRAINING_FRAMES = 50
TRAINING_SEED_OFFSET = 1000  # the vocabulary of synthetic seed s is trained on seed s + 1000
TRAINING_FRAMES = 200


def training_images(sequence: Sequence, selection: list[FrameRef], cache_dir: Path) -> tuple[list[Path], str]:
    """Images to train the vocabulary on, none of them evaluated, and where they came from.

    A synthetic sequence: another seed's render (same camera, another room and
    path). A recording: its frames outside the evaluated selection, when at
    least MIN_TRAINING_FRAMES lie outside it; otherwise the whole recording,
    marked in-sample.
    """
    root = Path(sequence.root)
    meta = root / "synthetic.yaml"
    if sequence.kind == "synthetic" and meta.is_file():
        key = (str(meta), meta.stat().st_mtime_ns, str(cache_dir))
        known = _SYNTHETIC_TRAINING.get(key)
        if known is None or not (known[0] and known[0][-1].is_file()):  # once per session: ~0.2 s per cell
            _SYNTHETIC_TRAINING[key] = _synthetic_training(meta, cache_dir)
        images, where = _SYNTHETIC_TRAINING[key]
        return list(images), where
    chosen = {f.index for f in selection}
    outside = [f for f in sequence.frames if f.index not in chosen]
    span = f"{min(chosen)}..{max(chosen)}" if chosen else "none"
    if len(outside) >= MIN_TRAINING_FRAMES:
        return first_image(outside), (f"{len(outside)} frames of {root} outside the evaluated selection "
                                      f"(frames {span}; out of sample)")
    return first_image(list(sequence.frames)), (f"{len(sequence.frames)} frames of {root}, IN SAMPLE: the "
                                                f"evaluated frames {span} are among them (only {len(outside)} "
                                                f"frames lie outside the selection; select fewer for an "
                                                f"out-of-sample vocabulary)")


_SYNTHETIC_TRAINING: dict[tuple[str, int, str], tuple[list[Path], str]] = {}


def first_image(frames: list[FrameRef]) -> list[Path]:
    return [next(iter(f.paths.values())) for f in frames]


def _synthetic_training(meta: Path, cache_dir: Path) -> tuple[list[Path], str]:
    """Another seed's render of the same camera (rendered once into the cache), as training images."""
    import yaml

    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.datasets.synthetic import ensure_rendered

    params = (yaml.safe_load(meta.read_text()) or {}).get("params") or {}
    seed = int(params.get("seed", 0)) + TRAINING_SEED_OFFSET
    kw = {k: params[k] for k in ("rate_hz", "width", "height") if k in params}
    out = cache_dir / "synthetic" / f"vocabulary-seed{seed}-{TRAINING_FRAMES}"
    with _locked(out.parent / f".{out.name}.lock"):
        ensure_rendered(out, frames=TRAINING_FRAMES, seed=seed, **kw)
    train = open_dataset("synthetic", out)
    return first_image(list(train.frames)), (f"{len(train.frames)} frames of synthetic seed {seed} "
                                             f"(out of sample: the evaluated sequence is seed "
                                             f"{params.get('seed', 0)})")


def _locked(path: Path) -> filelock.FileLock:
    import filelock  # only the controller prepares vocabularies: the runner's start-up does without it

    path.parent.mkdir(parents=True, exist_ok=True)
    return filelock.FileLock(path)


def _euroc_to_tum(src: Path, dst: Path) -> None:
    """ORB-SLAM3's EuRoC save: ``t_ns tx ty tz qx qy qz qw`` with nanosecond stamps."""
    lines = []
    for line in src.read_text().splitlines():
        parts = line.split()
        if len(parts) == 8:
            lines.append(" ".join([f"{float(parts[0]) / 1e9:.9f}", *parts[1:]]))
    dst.write_text("\n".join(lines) + ("\n" if lines else ""))
