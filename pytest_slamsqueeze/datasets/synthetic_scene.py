"""The synthetic sequence's world: its parameters, the rig's analytic path, the textured room and the renderer.

``synthetic`` writes what this renders as an ASL folder; see its docstring
for why the product renders its own sequence and how.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

VERSION = 1  # of the renderer, recorded in every render's parameters (Params.version)
GRAVITY = 9.81
T0_NS = 1_600_000_000_000_000_000  # an epoch-like start: stamps look like a real recording's
#: camera optical frame (x right, y down, z forward) in the body frame (x forward, y left, z up)
R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# The ADIS16448's densities as EuRoC publishes them; the noise option draws with these.
IMU_NOISE = dict(gyro_noise=1.6968e-04, gyro_walk=1.9393e-05, acc_noise=2.0e-3, acc_walk=3.0e-3)


@dataclass
class Params:
    """Everything that determines the output bytes; recorded in ``synthetic.yaml``."""

    frames: int = 500
    seed: int = 0
    rate_hz: float = 20.0
    width: int = 752
    height: int = 480
    imu_rate_hz: float = 200.0
    imu_noise: bool = False
    image_noise: float = 1.0  # grey levels (std) of per-pixel sensor noise
    vibration_mps2: float = 1.5  # acceleration amplitude of the fast vibration term (see Motion)
    room: tuple[float, float, float] = (4.0, 4.0, 2.6)  # x, y, z extent; floor at z = 0, centred in x, y
    texel_m: float = 0.005
    baseline_m: float = 0.11
    cam_offset_m: tuple[float, float, float] = (0.05, 0.055, 0.0)  # cam0 in the body frame; cam1 mirrored in y
    version: int = VERSION

    def check(self) -> None:
        """Refuse parameters that would put the rig outside the room or too close to a wall.

        The path's reach is fixed (Motion), so a small room is what can go wrong:
        the nearest surface must stay at least 0.5 m away or stereo breaks down.
        """
        if self.frames < 1 or self.width < 16 or self.height < 16 or self.rate_hz <= 0 or self.imu_rate_hz <= 0:
            raise ValueError("need at least 1 frame, 16x16 pixels and positive rates")
        rig = math.hypot(*self.cam_offset_m) + self.baseline_m
        clearance = min(min(self.room[:2]) / 2 - 0.6, self.room[2] / 2 - 0.3) - rig
        if clearance < 0.5:
            raise ValueError(f"room {self.room} m is too small: the rig would come within {clearance:.2f} m of a wall")

    def focal(self) -> float:
        """EuRoC's focal length (458 px at 752 wide), scaled with the width: the same field of view."""
        return 458.0 * self.width / 752.0


# -- motion -------------------------------------------------------------------------


@dataclass
class Motion:
    """Position and ZYX Euler angles as sums of sinusoids (plus a steady yaw drift).

    Sinusoids make velocity, acceleration and angular rate analytic, so the
    IMU needs no numerical differentiation. The amplitudes keep the rig within
    0.6 m of the room's centre horizontally and 0.3 m vertically, which with a
    4 x 4 x 2.6 m room keeps every visible surface between about 1 and 4 m.

    A third, fast term (6-14 Hz, well under a millimetre) stands for a
    vehicle's vibration. It is invisible in the images but not to the
    accelerometer, and it matters: ORB-SLAM3's stereo-inertial start-up waits
    until the mean acceleration of two consecutive frame intervals differs by
    0.5 m/s^2, which a perfectly smooth path never provides.
    """

    centre: np.ndarray
    pos_amp: np.ndarray  # (3, K)
    pos_freq: np.ndarray  # (3, K) rad/s
    pos_phase: np.ndarray  # (3, K)
    ang_base: np.ndarray  # (3,) yaw, pitch, roll at t=0 offsets
    ang_rate: np.ndarray  # (3,) steady rate (yaw only)
    ang_amp: np.ndarray  # (3, K)
    ang_freq: np.ndarray
    ang_phase: np.ndarray

    @classmethod
    def seeded(cls, rng: np.random.Generator, room: tuple[float, float, float], vibration: float = 0.0) -> "Motion":
        amp = np.array([[0.45, 0.12], [0.45, 0.12], [0.18, 0.08]])
        two_pi = 2 * np.pi
        freq = np.stack([rng.uniform(two_pi / 14, two_pi / 8, 3), rng.uniform(two_pi / 5, two_pi / 3, 3)], 1)
        phase = rng.uniform(0, 2 * np.pi, (3, 2))
        # vibration: a third, fast term per axis with acceleration amplitude ``vibration``
        vib_freq = rng.uniform(two_pi * 6, two_pi * 14, 3)
        amp = np.concatenate([amp, (vibration / vib_freq**2)[:, None]], 1)
        freq = np.concatenate([freq, vib_freq[:, None]], 1)
        phase = np.concatenate([phase, rng.uniform(0, 2 * np.pi, (3, 1))], 1)
        ang_amp = np.array([[0.25, 0.06], [0.10, 0.04], [0.07, 0.03]])
        ang_freq = np.stack([rng.uniform(two_pi / 10, two_pi / 6, 3), rng.uniform(two_pi / 4, two_pi / 2.5, 3)], 1)
        ang_phase = rng.uniform(0, 2 * np.pi, (3, 2))
        yaw_rate = 0.25 * (1 if rng.uniform() < 0.5 else -1)
        base = np.array([rng.uniform(-np.pi, np.pi), 0.0, 0.0])
        centre = np.array([0.0, 0.0, room[2] / 2])
        return cls(centre, amp, freq, phase, base, np.array([yaw_rate, 0.0, 0.0]), ang_amp, ang_freq, ang_phase)

    @staticmethod
    def _series(t: np.ndarray, amp, freq, phase, order: int) -> np.ndarray:
        """Derivative ``order`` of sum_k amp sin(freq t + phase), (N, 3)."""
        arg = t[:, None, None] * freq[None] + phase[None]
        f = freq[None] ** order
        deriv = [np.sin, np.cos, lambda x: -np.sin(x), lambda x: -np.cos(x)][order]
        return (amp[None] * f * deriv(arg)).sum(axis=2)

    def position(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        out = self._series(t, self.pos_amp, self.pos_freq, self.pos_phase, order)
        return out + self.centre if order == 0 else out

    def angles(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        """(yaw, pitch, roll) or their time derivatives."""
        out = self._series(t, self.ang_amp, self.ang_freq, self.ang_phase, order)
        if order == 0:
            out = out + self.ang_base + self.ang_rate * t[:, None]
        elif order == 1:
            out = out + self.ang_rate
        return out

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """R_WB = Rz(yaw) Ry(pitch) Rx(roll), (N, 3, 3)."""
        yaw, pitch, roll = self.angles(t).T
        return _rz(yaw) @ _ry(pitch) @ _rx(roll)

    def omega_body(self, t: np.ndarray) -> np.ndarray:
        """Angular velocity in the body frame: roll' e_x + Rx^T pitch' e_y + Rx^T Ry^T yaw' e_z."""
        yaw, pitch, roll = self.angles(t).T
        dyaw, dpitch, droll = self.angles(t, 1).T
        ex = np.stack([droll, 0 * droll, 0 * droll], 1)
        ey = np.einsum("nji,nj->ni", _rx(roll), np.stack([0 * dpitch, dpitch, 0 * dpitch], 1))
        ez = np.einsum("nji,nj->ni", _ry(pitch) @ _rx(roll), np.stack([0 * dyaw, 0 * dyaw, dyaw], 1))
        return ex + ey + ez

    def imu(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free gyro (rad/s) and accelerometer (m/s^2) in the body frame, (N, 3) each."""
        acc_w = self.position(t, 2) - np.array([0.0, 0.0, -GRAVITY])
        acc_b = np.einsum("nji,nj->ni", self.rotation(t), acc_w)
        return self.omega_body(t), acc_b

    def to_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}


def _rz(a: np.ndarray) -> np.ndarray:
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _ry(a: np.ndarray) -> np.ndarray:
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rx(a: np.ndarray) -> np.ndarray:
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


# -- texture --------------------------------------------------------------------------


def make_texture(rng: np.random.Generator, height: int, width: int, texel_m: float) -> np.ndarray:
    """A grey texture rich in corners at several scales, as float32 0..255.

    Painted back to front: slow shading, then rectangles and ellipses whose
    size is log-uniform from 2 cm to 60 cm (large ones first, so small ones
    sit on top and every scale keeps its corners), then fine band-limited
    noise so that even a flat patch has some texture for stereo matching.
    """
    import cv2

    area = height * width * texel_m**2
    coarse = rng.uniform(-1, 1, (max(2, height // 60), max(2, width // 60))).astype(np.float32)
    img = 128 + 40 * cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    canvas = np.clip(img, 0, 255).astype(np.uint8)
    n = int(area * 70)
    sizes = np.sort(np.exp(rng.uniform(np.log(0.02), np.log(0.6), n)))[::-1] / texel_m
    shift = 4  # sub-texel vertex precision for cv2's drawing
    for s in sizes:
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        grey = int(rng.integers(5, 251))
        aspect = rng.uniform(0.4, 1.0)
        angle = rng.uniform(0, np.pi)
        if rng.uniform() < 0.7:
            half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [s / 2, s * aspect / 2]
            c, sn = math.cos(angle), math.sin(angle)
            pts = half @ np.array([[c, sn], [-sn, c]]) + [cx, cy]
            cv2.fillConvexPoly(canvas, np.round(pts * (1 << shift)).astype(np.int32), grey, cv2.LINE_AA, shift)
        else:
            axes = (int(s / 2 * (1 << shift)), int(s * aspect / 2 * (1 << shift)))
            centre = (int(cx * (1 << shift)), int(cy * (1 << shift)))
            cv2.ellipse(canvas, centre, axes, math.degrees(angle), 0, 360, grey, -1, cv2.LINE_AA, shift)
    fine = cv2.GaussianBlur(rng.normal(0, 14, (height, width)).astype(np.float32), (0, 0), 0.8)
    return np.clip(canvas.astype(np.float32) + fine, 0, 255)


# -- the room ---------------------------------------------------------------------------


@dataclass
class _Face:
    axis: int  # the axis the face is normal to
    side: int  # 0: the low wall, 1: the high wall
    u_axis: int  # texture columns follow this world axis
    v_axis: int  # texture rows follow this one
    origin: tuple[int, int] = (0, 0)  # tile's top-left in the level-0 atlas
    size: tuple[int, int] = (0, 0)  # texels (width, height) without padding


@dataclass
class Room:
    """A closed box with a textured atlas of mip levels; ``view`` renders one camera."""

    lo: np.ndarray
    hi: np.ndarray
    texel_m: float
    levels: list[np.ndarray]
    faces: list[_Face]
    pad: int = 32
    face_tables: dict = field(default_factory=dict)

    @classmethod
    def build(cls, params: Params, rng: np.random.Generator, n_levels: int = 5) -> "Room":
        import cv2

        sx, sy, sz = params.room
        lo, hi = np.array([-sx / 2, -sy / 2, 0.0]), np.array([sx / 2, sy / 2, sz])
        step = 1 << (n_levels - 1)
        pad = 32
        # floor, ceiling, x walls, y walls: (normal axis, side, texture column axis, texture row axis)
        faces = [_Face(2, 0, 0, 1), _Face(2, 1, 0, 1), _Face(0, 0, 1, 2), _Face(0, 1, 1, 2),
                 _Face(1, 0, 0, 2), _Face(1, 1, 0, 2)]
        tiles = []
        for f in faces:
            w = int(math.ceil((hi[f.u_axis] - lo[f.u_axis]) / params.texel_m / step)) * step
            h = int(math.ceil((hi[f.v_axis] - lo[f.v_axis]) / params.texel_m / step)) * step
            f.size = (w, h)
            tex = make_texture(rng, h, w, params.texel_m)
            tiles.append(cv2.copyMakeBorder(tex, pad, pad, pad, pad, cv2.BORDER_REFLECT_101))
        # two tiles per row: floor|ceiling, x walls, y walls
        x, y, width = 0, 0, 0
        for i, (f, tile) in enumerate(zip(faces, tiles)):
            if i % 2 == 0 and i:
                y += tiles[i - 2].shape[0]
                x = 0
            f.origin = (x, y)
            x += tile.shape[1]
            width = max(width, x)
        height = y + tiles[-1].shape[0]
        atlas = np.zeros((height, width), np.float32)
        for f, tile in zip(faces, tiles):
            atlas[f.origin[1] : f.origin[1] + tile.shape[0], f.origin[0] : f.origin[0] + tile.shape[1]] = tile
        levels = [atlas]
        for _ in range(1, n_levels):  # per-tile 2x2 box filter: sizes are multiples of 2^levels
            prev = levels[-1]
            levels.append(cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2), interpolation=cv2.INTER_AREA))
        room = cls(lo, hi, params.texel_m, levels, faces, pad)
        room._tables()
        return room

    def _tables(self) -> None:
        """Per-face offsets from world metres to level-0 atlas texels, indexed by 2*axis+side."""
        off_u, off_v = np.zeros(6, np.float32), np.zeros(6, np.float32)
        for f in self.faces:
            k = 2 * f.axis + f.side
            off_u[k] = f.origin[0] + self.pad - self.lo[f.u_axis] / self.texel_m
            off_v[k] = f.origin[1] + self.pad - self.lo[f.v_axis] / self.texel_m
        self.face_tables = dict(off_u=off_u, off_v=off_v)

    def view(self, rays: np.ndarray, fx: float, r_wc: np.ndarray, c_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grey image (float32) and z-depth (m) seen by a camera at ``c_w`` with orientation ``r_wc``.

        ``rays`` (H, W, 3) are the pixels' directions with z = 1 in the camera
        frame, so the ray parameter at the hit is the z-depth itself. Work is
        done per coordinate on flat float32 arrays: (N, 3) @ (3, 3) products
        and fancy indexing cost several times more in NumPy.
        """
        import cv2

        h, w = rays.shape[:2]
        x, y = rays[..., 0].reshape(-1), rays[..., 1].reshape(-1)
        r = r_wc.astype(np.float32)
        d = [r[k, 0] * x + r[k, 1] * y + r[k, 2] for k in range(3)]  # world ray directions
        c = c_w.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axes = [
                np.where(d[k] > 0, np.float32(self.hi[k] - c[k]), np.float32(self.lo[k] - c[k])) / d[k]
                for k in range(3)
            ]
        for tk in t_axes:  # a ray parallel to a wall (d = 0) never hits it
            tk[~(tk > 0)] = np.inf
        t = np.minimum(np.minimum(t_axes[0], t_axes[1]), t_axes[2])
        axis = np.where(t_axes[0] == t, 0, np.where(t_axes[1] == t, 1, 2)).astype(np.int8)
        d_axis = np.where(axis == 0, d[0], np.where(axis == 1, d[1], d[2]))
        face = 2 * axis + (d_axis > 0)
        p = [c[k] + t * d[k] for k in range(3)]
        # x walls are textured in (y, z), y walls in (x, z), floor and ceiling in (x, y)
        u = np.where(axis == 0, p[1], p[0])
        v = np.where(axis == 2, p[1], p[2])
        inv = np.float32(1.0 / self.texel_m)
        s_u = self.face_tables["off_u"][face] + u * inv
        s_v = self.face_tables["off_v"][face] + v * inv
        # isotropic footprint: sqrt of the pixel's area on the surface, in texels
        footprint = t * np.float32(inv / fx) / np.sqrt(np.abs(d_axis))
        lod = np.clip(np.log2(np.maximum(footprint, np.float32(1e-6))), 0, len(self.levels) - 1)
        out = np.zeros(len(t), np.float32)
        for level, tex in enumerate(self.levels):
            weight = np.maximum(np.float32(0), np.float32(1) - np.abs(lod - np.float32(level)))
            if not np.any(weight > 0):
                continue
            scale = np.float32(1.0 / (1 << level))
            map_x = (s_u * scale - np.float32(0.5)).reshape(h, w)
            map_y = (s_v * scale - np.float32(0.5)).reshape(h, w)
            sample = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            out += weight * sample.reshape(-1)
        return out.reshape(h, w), t.reshape(h, w)


# -- the rig -------------------------------------------------------------------------------


def camera_extrinsics(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """T_BS of cam0 and cam1: same orientation (rectified), cam1 ``baseline_m`` to cam0's right."""
    t0 = np.array(params.cam_offset_m, dtype=float)
    t1 = t0 + R_BODY_CAM @ np.array([params.baseline_m, 0.0, 0.0])
    out = []
    for t in (t0, t1):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = R_BODY_CAM, t
        out.append(m)
    return out[0], out[1]


def pixel_rays(params: Params) -> np.ndarray:
    f = params.focal()
    u, v = np.meshgrid(np.arange(params.width, dtype=np.float32), np.arange(params.height, dtype=np.float32))
    x = (u - params.width / 2) / f
    y = (v - params.height / 2) / f
    return np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)


def frame_stamps_ns(params: Params) -> np.ndarray:
    period = round(1e9 / params.rate_hz)
    return T0_NS + period * np.arange(params.frames, dtype=np.int64)


def imu_stamps_ns(params: Params, last_ns: int) -> np.ndarray:
    period = round(1e9 / params.imu_rate_hz)
    return T0_NS + period * np.arange((last_ns - T0_NS) // period + 1, dtype=np.int64)


def seconds(stamps_ns: np.ndarray) -> np.ndarray:
    """Time since the first frame, in seconds, exact for integer-ns stamps."""
    return (np.asarray(stamps_ns, dtype=np.int64) - T0_NS) / 1e9


class Renderer:
    """The scene, the rig and the motion of one seed: everything needed to draw any frame."""

    def __init__(self, params: Params) -> None:
        rng = np.random.default_rng(params.seed)
        self.params = params
        self.motion = Motion.seeded(rng, params.room, params.vibration_mps2)
        self.room = Room.build(params, rng)
        self.rays = pixel_rays(params)
        self.t_bs = camera_extrinsics(params)
        self.noise_seed = int(rng.integers(2**32))

    def stereo(self, index: int, stamp_ns: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """uint8 left/right images and their z-depth maps at one frame stamp."""
        t = seconds(np.array([stamp_ns]))
        r_wb, p_wb = self.motion.rotation(t)[0], self.motion.position(t)[0]
        # each frame's noise has its own stream, so any frame can be rendered alone
        noise_rng = np.random.default_rng([self.noise_seed, index])
        images, depths = [], []
        for t_bs in self.t_bs:
            r_wc = r_wb @ t_bs[:3, :3]
            c_w = p_wb + r_wb @ t_bs[:3, 3]
            grey, depth = self.room.view(self.rays, self.params.focal(), r_wc, c_w)
            if self.params.image_noise > 0:
                noise = noise_rng.standard_normal(grey.shape, dtype=np.float32)
                grey = grey + np.float32(self.params.image_noise) * noise
            images.append(np.clip(np.rint(grey), 0, 255).astype(np.uint8))
            depths.append(depth)
        return images, depths
