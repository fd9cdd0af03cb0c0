"""Synthetic perturbation of MANO parameters (TOCH / HST-Net protocol; docs/formats.md).

i.i.d. Gaussian noise per frame on the parameters of the layer that made the clean
hand: global orientation (axis-angle, rad), hand pose (GRAB: 24 PCA coefficients;
HO3D: 45 axis-angle values) and translation (m).

The noise of a frame depends only on ``(seed, split, frame index)``: a counter-based
generator (Philox) keyed by (seed, split) is advanced to the frame's own block of
random numbers, and normals come from Box-Muller on a fixed number of uniforms per
frame. So any partition of the frames into tasks, on any number of workers, draws
exactly the same noise.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

#: Random 64-bit words drawn per frame (a multiple of 4 = one Philox4x64 counter step).
WORDS_PER_FRAME = 64


@dataclass(frozen=True)
class Sigmas:
    """Standard deviations: translation (m), global orientation (rad), hand pose (per coefficient)."""

    trans: float = 0.0
    rot: float = 0.0
    pose: float = 0.0

    def __post_init__(self):
        # a NaN sigma makes every perturbed frame NaN; a negative one flips the noise's sign
        # silently; both are recorded in the view's attrs (NaN there is not valid JSON)
        from .checks import SIGMA_POSE_MAX, SIGMA_ROT_MAX, SIGMA_TRANS_MAX_M, check_number

        for name, hi in (("trans", SIGMA_TRANS_MAX_M), ("rot", SIGMA_ROT_MAX), ("pose", SIGMA_POSE_MAX)):
            object.__setattr__(self, name, check_number(getattr(self, name), f"--sigma-{name}", lo=0, hi=hi))


#: The paper's tasks: translation (GRAB-T), pose (GRAB-R), balanced (GRAB-B, TOCH's 0.05 rad).
MODES = {
    "translation": Sigmas(trans=0.01),
    "pose": Sigmas(pose=0.3),
    "balanced": Sigmas(trans=0.01, rot=0.05, pose=0.3),
}


def mode_sigmas(mode: str, trans: float | None = None, rot: float | None = None, pose: float | None = None) -> Sigmas:
    """The defaults of ``mode`` with any given sigma overriding."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
    base = MODES[mode]
    return Sigmas(trans=base.trans if trans is None else float(trans), rot=base.rot if rot is None else float(rot),
                  pose=base.pose if pose is None else float(pose))


def _key(seed: int, split: str) -> np.ndarray:
    return np.array([int(seed) % (1 << 64), zlib.crc32(split.encode())], dtype=np.uint64)


def frame_normals(seed: int, split: str, start: int, stop: int, dims: int) -> np.ndarray:
    """Standard normals ``(stop - start, dims)`` for frames ``start..stop-1`` of a split.

    Row f depends only on (seed, split, f); ``dims <= WORDS_PER_FRAME``.
    """
    if dims > WORDS_PER_FRAME:
        raise ValueError(f"at most {WORDS_PER_FRAME} normals per frame")
    n = int(stop) - int(start)
    if n <= 0:
        return np.zeros((0, dims))
    bg = np.random.Philox(key=_key(seed, split))
    bg.advance(int(start) * (WORDS_PER_FRAME // 4))
    raw = bg.random_raw(n * WORDS_PER_FRAME).reshape(n, WORDS_PER_FRAME)
    u = ((raw >> np.uint64(11)).astype(np.float64) + 1.0) * (1.0 / 9007199254740992.0)  # (0, 1]
    u1, u2 = u[:, 0::2], u[:, 1::2]
    r = np.sqrt(-2.0 * np.log(u1))
    z = np.concatenate([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)], axis=1)
    return z[:, :dims]


def perturb_params(global_orient: np.ndarray, hand_pose: np.ndarray, transl: np.ndarray, *, seed: int,
                   split: str, start: int, sigmas: Sigmas) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy copies of ``(N,3)``, ``(N,D)``, ``(N,3)`` parameters of frames ``start..start+N-1``.

    Noise columns: 0-2 orientation, 3-5 translation, 6.. pose, so changing one sigma never
    changes the noise drawn for the others.
    """
    go = np.asarray(global_orient, np.float64)
    hp = np.asarray(hand_pose, np.float64)
    tr = np.asarray(transl, np.float64)
    n, d = hp.shape
    z = frame_normals(seed, split, start, start + n, 6 + d)
    return go + sigmas.rot * z[:, 0:3], hp + sigmas.pose * z[:, 6:6 + d], tr + sigmas.trans * z[:, 3:6]
