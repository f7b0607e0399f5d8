"""How a frame is sensed and how a command moves the robot: ``ideal``/``realistic``, ``lattice``/``drift``.

The paper's simulator is deterministic: the same state renders the same bytes, and the robot
lives on the lattice. That leaks the noise (a failed forward leaves a byte-identical frame, an
on-path view equals its registered image byte for byte). The two configs here remove the leak:

* :class:`SensingConfig` ``realistic``: every frame's camera is jittered around the robot's pose
  (position, height, yaw, pitch, roll) and the image gets photometric noise: an exposure gain
  (log-normal), a per-channel white balance, sensor noise (read noise plus signal-dependent
  shot noise) and 8-bit quantization. Registered images are sensed the same way and registered
  at the camera pose they were actually rendered from.
* :class:`ActuationConfig` ``drift``: the true pose is continuous; a forward moves ``step_m``
  times ``1 + N(0, forward_sigma^2)`` with lateral and heading noise, a turn is 90 degrees plus
  noise; a forward into an obstacle stops where the swept segment leaves free space.

Common random numbers: every draw is a function of the episode's noise seed, a stream (frames
or registered images or actuation), the step and the image index only (:func:`frame_noise`,
:func:`drift_draws`), so all methods see the same noise at the same step whatever they do.

Units: metres and radians inside, degrees where the field name says ``_deg``; image values
as a share of full scale (1 = 255) for the noise sigmas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .camera import CameraConfig
from .config import check_choice, check_range

SENSING_MODES = ("ideal", "realistic")
ACTUATION_MODES = ("lattice", "drift")

FRAME_STREAM = 0
"""Stream of :func:`frame_noise` for the robot's observations (index 0, the step ``t``)."""
REGISTERED_STREAM = 1
"""Stream of :func:`frame_noise` for registered images (step 0, the image's index)."""
QUERY_STREAM = 2
"""Stream of :func:`frame_noise` for query views rendered like registered images (the
localization sweep's queries; step 0, the query's index)."""
TRAIN_STREAM = 3
"""Stream of :func:`bank_jitter`: the jittered cameras of the training renders."""
_SENSING_TAG = 0x73656E73  # "sens"
_DRIFT_TAG = 0x64726674  # "drft"


@dataclass(frozen=True)
class SensingConfig:
    """How a frame is sensed (see the module docstring); ``ideal`` renders as the paper does.

    Every sigma is the standard deviation of a zero-mean normal; ranges are inclusive."""

    mode: str = "ideal"
    """``ideal`` (the deterministic render, byte for byte) or ``realistic`` (the noise below)."""
    xy_sigma_m: float = 0.02
    """Camera position jitter along each floor axis, metres (0-0.5)."""
    height_sigma_m: float = 0.01
    """Camera height jitter, metres (0-0.5)."""
    yaw_sigma_deg: float = 1.5
    """Camera heading jitter, degrees (0-30)."""
    pitch_sigma_deg: float = 1.0
    """Camera pitch jitter, degrees (0-30)."""
    roll_sigma_deg: float = 1.0
    """Camera roll jitter about the optical axis, degrees (0-30)."""
    gain_log_sigma: float = 0.1
    """Exposure gain ``exp(N(0, s^2))`` common to the channels (0-2)."""
    white_balance_sigma: float = 0.03
    """Per-channel gain ``1 + N(0, s^2)`` (0-0.5)."""
    read_noise: float = 2.0 / 255.0
    """Signal-independent sensor noise, share of full scale (0-0.5)."""
    shot_noise: float = 0.01
    """Shot noise at full scale, share of full scale (0-0.5): the pixel's noise variance is
    ``read_noise^2 + shot_noise^2 * I`` for a gained intensity ``I`` in [0, 1]."""

    def __post_init__(self) -> None:
        check_choice("SensingConfig", "mode", self.mode, SENSING_MODES)
        for name, hi in (("xy_sigma_m", 0.5), ("height_sigma_m", 0.5), ("yaw_sigma_deg", 30.0),
                         ("pitch_sigma_deg", 30.0), ("roll_sigma_deg", 30.0), ("gain_log_sigma", 2.0),
                         ("white_balance_sigma", 0.5), ("read_noise", 0.5), ("shot_noise", 0.5)):
            check_range("SensingConfig", name, getattr(self, name), 0.0, hi)

    @property
    def realistic(self) -> bool:
        return self.mode == "realistic"


@dataclass(frozen=True)
class ActuationConfig:
    """How a command moves the robot (see the module docstring); ``lattice`` is the paper's."""

    mode: str = "lattice"
    """``lattice`` (exact 40 cm moves and 90-degree turns; a failed forward stays) or ``drift``
    (a continuous pose with the noise below)."""
    forward_sigma: float = 0.05
    """Relative error of a forward's length: ``step_m * (1 + N(0, s^2))`` (0-0.5)."""
    lateral_sigma_m: float = 0.02
    """Sideways error of a forward, metres (0-0.5)."""
    heading_sigma_deg: float = 2.0
    """Heading change during a forward, degrees (0-45)."""
    turn_sigma_deg: float = 3.0
    """Error of a 90-degree turn, degrees (0-45)."""

    def __post_init__(self) -> None:
        check_choice("ActuationConfig", "mode", self.mode, ACTUATION_MODES)
        for name, hi in (("forward_sigma", 0.5), ("lateral_sigma_m", 0.5), ("heading_sigma_deg", 45.0),
                         ("turn_sigma_deg", 45.0)):
            check_range("ActuationConfig", name, getattr(self, name), 0.0, hi)

    @property
    def drift(self) -> bool:
        return self.mode == "drift"


IDEAL = SensingConfig()
REALISTIC = SensingConfig(mode="realistic")
SENSING_PRESETS: dict[str, SensingConfig] = {"ideal": IDEAL, "realistic": REALISTIC}
"""The named sensing modes of ``--sensing``."""
LATTICE = ActuationConfig()
DRIFT = ActuationConfig(mode="drift")
ACTUATION_PRESETS: dict[str, ActuationConfig] = {"lattice": LATTICE, "drift": DRIFT}
"""The named actuation modes of ``--actuation``."""


@dataclass(frozen=True)
class FrameNoise:
    """The noise of one sensed frame: the camera's jitter and the photometric draws.

    ``jitter`` (6,) float64: ``dx, dy`` (world, metres), ``dz`` (height, metres), ``dyaw``,
    ``dpitch`` (down positive), ``droll`` (radians). ``gain`` (3,) float64 per-channel gain
    (exposure times white balance). ``seed`` the frame's entropy. ``offset`` where the frame's
    pixel noise starts in the shared bank of standard normals (:func:`_noise_bank`; each
    resolution reads from its own place, so a frame's noise does not depend on which other
    resolutions are rendered)."""

    jitter: np.ndarray
    gain: np.ndarray
    seed: tuple[int, ...]
    offset: int = 0


def frame_noise(cfg: SensingConfig, noise_seed: int, stream: int, step: int, index: int) -> FrameNoise | None:
    """The noise of frame (``stream``, ``step``, ``index``) of the episode with ``noise_seed``;
    ``None`` under ``ideal`` sensing. A pure function of its arguments (common random numbers)."""
    if not cfg.realistic:
        return None
    seed = (int(noise_seed), _SENSING_TAG, int(stream), int(step), int(index))
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    z = rng.standard_normal(10)
    jitter = z[:6] * jitter_sigmas(cfg)
    gain = math.exp(cfg.gain_log_sigma * z[6]) * (1.0 + cfg.white_balance_sigma * z[7:10])
    return FrameNoise(jitter=jitter, gain=gain, seed=seed, offset=int(rng.integers(NOISE_BANK_SIZE)))


def jittered_pose(pose, noise: FrameNoise | None) -> np.ndarray:
    """(3,) planar ``(x, y, yaw)`` of the jittered camera (``pose`` itself when ``noise`` is None)."""
    p = np.asarray(pose, np.float64).reshape(3).copy()
    if noise is not None:
        p += noise.jitter[[0, 1, 3]]
    return p


def camera_world_from_cam(pose, camera: CameraConfig, noise: FrameNoise | None) -> np.ndarray:
    """(4, 4) ``world_from_cam`` of the camera at robot pose ``(x, y, yaw)`` with ``noise``'s jitter:
    optical centre ``(x + dx, y + dy, height + dz)``, heading ``yaw + dyaw``, downward pitch
    ``tilt + dpitch``, then a roll ``droll`` about the optical axis (the frames of
    :mod:`sim.camera`)."""
    j = np.zeros(6) if noise is None else noise.jitter
    return cameras_world_from_cam(np.asarray(pose, np.float64).reshape(1, 3), camera, j[None])[0]


def cameras_world_from_cam(poses: np.ndarray, camera: CameraConfig, jitter: np.ndarray) -> np.ndarray:
    """(N, 4, 4) ``world_from_cam`` of robot poses (N, 3) with jitters (N, 6), as
    :func:`camera_world_from_cam` builds one."""
    p = np.asarray(poses, np.float64).reshape(-1, 3)
    j = np.asarray(jitter, np.float64).reshape(-1, 6)
    n = len(p)
    m = np.zeros((n, 4, 4))
    yaw, tilt = p[:, 2] + j[:, 3], math.radians(camera.tilt_deg) + j[:, 4]
    cy, sy, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
    r = np.zeros((n, 3, 3))  # columns: the camera's right, down and forward axes (sim.camera._rot_wc)
    r[:, 0, 0], r[:, 1, 0] = sy, -cy
    r[:, 0, 1], r[:, 1, 1], r[:, 2, 1] = -st * cy, -st * sy, -ct
    r[:, 0, 2], r[:, 1, 2], r[:, 2, 2] = ct * cy, ct * sy, -st
    c, s = np.cos(j[:, 5]), np.sin(j[:, 5])
    roll = np.zeros((n, 3, 3))
    roll[:, 0, 0], roll[:, 0, 1], roll[:, 1, 0], roll[:, 1, 1], roll[:, 2, 2] = c, -s, s, c, 1.0
    m[:, :3, :3] = r @ roll
    m[:, 0, 3], m[:, 1, 3], m[:, 2, 3] = p[:, 0] + j[:, 0], p[:, 1] + j[:, 1], camera.height_m + j[:, 2]
    m[:, 3, 3] = 1.0
    return m


@lru_cache(maxsize=1)
def _normal_table() -> np.ndarray:
    """(65536,) float32 standard-normal quantiles at ``(k + 0.5) / 65536``: a uniform 16-bit draw
    looked up here is a standard normal to far finer steps than the 8-bit output resolves, at a
    fraction of the cost of drawing normals (most of a 64 px frame's photometric cost)."""
    from scipy.special import ndtri

    return ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


#: Standard normals in the pixel-noise bank (float32, 16 MiB a process, drawn once).
NOISE_BANK_SIZE = 1 << 22


@lru_cache(maxsize=1)
def _noise_bank() -> np.ndarray:
    """(NOISE_BANK_SIZE,) float32 standard normals, the same in every process: a frame's pixel
    noise is a contiguous slice from its own offset (:attr:`FrameNoise.offset`), which costs a
    slice instead of a generator and 3 H W draws (most of a 64 px frame's photometric cost)."""
    rng = np.random.default_rng(np.random.SeedSequence((_SENSING_TAG, 0x6E6F697365)))
    return rng.standard_normal(NOISE_BANK_SIZE, dtype=np.float32)


def _bank_normals(noise: FrameNoise, shape: tuple[int, ...]) -> np.ndarray:
    """Frame ``noise``'s standard normals of ``shape`` (H, W, 3) from the bank: the slice at its
    offset moved by a multiplicative hash of the size (one place per resolution), wrapped."""
    n = int(np.prod(shape))
    bank = _noise_bank()
    if n > NOISE_BANK_SIZE // 4:  # larger than any robot view: drawn from the frame's own seed
        rng = np.random.default_rng(np.random.SeedSequence((*noise.seed, *map(int, shape))))
        return rng.standard_normal(shape, dtype=np.float32)
    start = (int(noise.offset) + 0x9E3779B1 * (int(shape[0]) * 8191 + int(shape[1]))) % NOISE_BANK_SIZE
    if start + n <= NOISE_BANK_SIZE:
        return bank[start:start + n].reshape(shape)
    return np.concatenate([bank[start:], bank[: start + n - NOISE_BANK_SIZE]]).reshape(shape)


def _normals(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normals of ``shape`` (float32) through :func:`_normal_table`."""
    return np.take(_normal_table(), rng.integers(0, 65536, size=shape, dtype=np.uint16))


_RAMP = np.arange(256, dtype=np.float64)[:, None]


def apply_photometric(img: np.ndarray, cfg: SensingConfig, noise: FrameNoise | None) -> np.ndarray:
    """``img`` (H, W, 3) uint8 as the sensor gives it: gained per channel, read and shot noise
    added, clipped and quantized to 8 bits (``img`` itself when ``noise`` is None). The pixel
    noise is the frame's slice of the shared bank (:func:`_bank_normals`)."""
    if noise is None:
        return img
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"apply_photometric: img must be (H, W, 3) uint8, got {a.dtype} {a.shape}")
    # per channel and input value: the gained, saturated intensity and its noise sigma (x 255)
    import cv2

    v = np.minimum(_RAMP * (noise.gain[None, :] / 255.0), 1.0)  # (256, 3)
    mean = (255.0 * v).astype(np.float32)[None]
    sd = (255.0 * np.sqrt(cfg.read_noise**2 + cfg.shot_noise**2 * v)).astype(np.float32)[None]
    src = np.ascontiguousarray(a)
    out = cv2.LUT(src, sd)  # (H, W, 3) float32: each pixel's sigma, by channel and value
    out *= _bank_normals(noise, a.shape)
    out += cv2.LUT(src, mean)
    np.rint(out, out=out)
    np.clip(out, 0.0, 255.0, out=out)
    return out.astype(np.uint8)


def jitter_sigmas(cfg: SensingConfig) -> np.ndarray:
    """(6,) standard deviations of a jitter ``dx, dy, dz, dyaw, dpitch, droll`` (metres, radians)."""
    deg = math.pi / 180.0
    return np.array([cfg.xy_sigma_m, cfg.xy_sigma_m, cfg.height_sigma_m, cfg.yaw_sigma_deg * deg,
                     cfg.pitch_sigma_deg * deg, cfg.roll_sigma_deg * deg])


def bank_jitter(cfg: SensingConfig, seed: int, variant: int, n: int) -> np.ndarray:
    """(n, 6) camera jitters of training render bank ``variant`` of building ``seed`` (one per
    valid state, in ``valid_states()`` order), as :func:`frame_noise` draws them for one frame.
    Training renders every state once per variant with these cameras and adds the photometric
    noise live (:func:`photometric_batch`); evaluation draws every frame anew."""
    rng = np.random.default_rng(np.random.SeedSequence((int(seed), _SENSING_TAG, TRAIN_STREAM, int(variant))))
    return rng.standard_normal((int(n), 6)) * jitter_sigmas(cfg)


def photometric_batch(imgs: np.ndarray, cfg: SensingConfig, rng: np.random.Generator) -> np.ndarray:
    """``imgs`` (N, H, W, 3) uint8 with the photometric noise of :func:`apply_photometric`, one
    gain draw per image and the pixel noise from ``rng`` (training: no common random numbers)."""
    a = np.asarray(imgs)
    if a.ndim != 4 or a.shape[-1] != 3 or a.dtype != np.uint8:
        raise ValueError(f"photometric_batch: imgs must be (N, H, W, 3) uint8, got {a.dtype} {a.shape}")
    n = a.shape[0]
    gain = np.exp(cfg.gain_log_sigma * rng.standard_normal((n, 1))) * (
        1.0 + cfg.white_balance_sigma * rng.standard_normal((n, 3)))
    i = a.astype(np.float32)
    i *= (gain / 255.0).astype(np.float32)[:, None, None, :]
    np.clip(i, 0.0, 1.0, out=i)
    sd = i * np.float32(cfg.shot_noise**2)
    sd += np.float32(cfg.read_noise**2)
    np.sqrt(sd, out=sd)
    sd *= _normals(rng, a.shape)
    i += sd
    i *= np.float32(255.0)
    np.rint(i, out=i)
    np.clip(i, 0.0, 255.0, out=i)
    return i.astype(np.uint8)


def drift_step(lattice, pose, action: int, failed: bool, z, cfg: ActuationConfig) -> tuple[np.ndarray, bool]:
    """``(pose (3,), collided)``: the continuous pose ``(x, y, yaw)`` after ``action`` under
    ``drift`` actuation with step ``t``'s standard normals ``z`` (:func:`drift_draws`' row). A
    turn is 90 degrees plus ``turn_sigma_deg`` noise; a forward that did not fail moves
    ``step_m (1 + forward_sigma z0)`` ahead and ``lateral_sigma_m z1`` to the left, turns the
    heading by ``heading_sigma_deg z2``, and stops where its swept segment leaves free space
    (:meth:`sim.lattice.Lattice.sweep`; a collision). Stay (and a failed forward) stays."""
    x, y, yaw = (float(v) for v in np.asarray(pose, np.float64).reshape(3))
    collided = False
    if action in (1, 2):  # left, right
        yaw += (math.pi / 2 if action == 1 else -math.pi / 2) + math.radians(cfg.turn_sigma_deg) * float(z[3])
    elif action == 3 and not failed:  # forward
        d = lattice.config.step_m * (1.0 + cfg.forward_sigma * float(z[0]))
        s = cfg.lateral_sigma_m * float(z[1])
        c, sn = math.cos(yaw), math.sin(yaw)
        (x, y), collided = lattice.sweep((x, y), (x + d * c - s * sn, y + d * sn + s * c))
        yaw += math.radians(cfg.heading_sigma_deg) * float(z[2])
    return np.array([x, y, (yaw + math.pi) % (2 * math.pi) - math.pi]), bool(collided)


def drift_draws(noise_seed: int, steps: int) -> np.ndarray:
    """(steps, 4) standard normals of the ``drift`` actuation, step ``t``'s row: forward
    length, lateral offset, heading change of a forward, error of a turn. A function of the
    episode's noise seed and the step index only (common random numbers)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(noise_seed), _DRIFT_TAG]))
    return rng.standard_normal((max(int(steps), 0), 4))


__all__ = [
    "ACTUATION_MODES", "ACTUATION_PRESETS", "DRIFT", "FRAME_STREAM", "IDEAL", "LATTICE", "QUERY_STREAM",
    "REALISTIC", "TRAIN_STREAM",
    "REGISTERED_STREAM", "SENSING_MODES", "SENSING_PRESETS", "ActuationConfig", "FrameNoise",
    "SensingConfig", "apply_photometric", "bank_jitter", "camera_world_from_cam", "cameras_world_from_cam",
    "drift_draws", "drift_step", "frame_noise", "jitter_sigmas", "jittered_pose", "photometric_batch",
]
