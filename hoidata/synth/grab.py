"""A synthetic dataset in GRAB's real on-disk layout (GRAB itself is licensed, never shipped).

:func:`write_grab_root` writes, under ``out``::

    grab/s1..sN/<obj>_<intent>_<k>.npz             one sequence each (GRAB's keys, see below)
    tools/object_meshes/contact_meshes/<obj>.ply   every object used, plus table.ply
    tools/subject_meshes/<gender>/<sbj>.ply        body template (10,475 vertices; path only)
    tools/subject_meshes/<gender>/<sbj>_rhand.ply  subject's right / left hand template
    tools/subject_meshes/<gender>/<sbj>_lhand.ply  (778 vertices, the model's faces)
    mano/MANO_RIGHT.pkl, mano/MANO_LEFT.pkl        the synthetic hand model, official pickle layout

Sequence files are written like GRAB's (``np.savez_compressed(path, **data)``: every
top-level value through ``np.asanyarray``, so the nested dicts are 0-d object arrays and the
strings 0-d unicode arrays; ``np.load(f, allow_pickle=True)[key].item()`` works on every key),
but with a fixed zip timestamp so the same seed gives byte-identical files.

Keys: ``gender``, ``sbj_id``, ``obj_name``, ``motion_intent``, ``framerate`` (120.0),
``n_frames``, ``n_comps`` (24), ``body``, ``lhand``, ``rhand`` (``{params, vtemp}``), ``object``
(``{params, object_mesh}``), ``table`` (``{params, table_mesh}``), ``contact`` (``{body (T, 10475),
object (T, V_obj)}``, int8 labels, 0 = none). All params float64.

Geometry and conventions (GRAB's):

* world z up, metres, 120 fps. Table top at a seeded height in [0.72, 0.78] m
  (``table.params.transl[:, 2]``; ``table.ply`` has its top face at local z = 0).
* object pose, row vectors: ``world = local @ R(object.params.global_orient) + transl``.
* hands: smplx MANO with ``v_template`` = the subject's hand mesh, 24 PCA components,
  ``flat_hand_mean=True``, betas 0; ``fullpose == hand_pose @ hands_components[:24]``.
  ``verts = R(global_orient) (v_rest - J0) + J0 + transl`` with J0 the wrist joint of the
  subject's rest hand.
* contact labels on object vertices: right hand 22 (palm) and 41-55 (index1..3, middle1..3,
  pinky1..3, ring1..3, thumb1..3: 40 + MANO joint id), left hand 21 and 26-40 (25 + joint id),
  from the part (skinning-weight argmax) of the nearest hand vertex within 5 mm.
  ``contact.body`` marks a fixed block of body vertex ids per label present in that frame
  (shape, dtype and ids only; the body is not simulated).

Motion of one sequence (deterministic per seed, vectorised over frames, 120 fps):

* the object rests on the table (its lowest vertex on the top, seeded yaw and place);
* one active hand (the left in every 4th sequence, else the right) starts with its nearest
  vertex >= 32 cm from the object, approaches on a min-jerk path (arcing up), opens to a
  pre-shape, moves in and closes its fingers (``grasp_pose_coefficients``);
* the grasp is searched, once per sequence, against 20k surface samples of the posed object
  (KD-trees): the hand's palm centre (or, for low objects approached from above, the point
  between thumb and fingertips) is aimed at a grasp site and moved along the approach
  direction to exact first contact, where its nearest vertex is 2 mm from the samples; the
  fingers then close until the middle/distal phalanges of two digits reach the surface
  without any vertex going > 2 mm into the object or under the table. The best of a few
  approach directions/pre-shapes is kept (feasible, wraps two digits, most vertices within
  5 mm);
* from the end of the closing (``info["grasp"][0]``) to the put-down (``info["grasp"][1]``)
  the object follows the hand rigidly: lift, intent-dependent keyframes (to the head for
  drink/eat/see/..., tilts for pour/use/..., towards the other hand for pass/offhand, free
  rotations for inspect), put down (rotation about the vertical only, so it rests again);
  then the hand opens and retreats. Smooth noise on every free motion (zero at contact);
* the other hand rests palm-down on the other side, > 20 cm from the object, except in
  bimanual sequences (intents pass/offhand and every 4th sequence from the second, when a
  clear grasp is found): there it leaves its rest, holds the object (attached rigidly,
  fingers closed on it, its contact labels set) for ``info["touch"]`` frames and goes back
  (``info["touch_window"]`` includes the transitions).

Near-object frames cover most of a sequence: with the default 480 frames, keeping every 4th
frame and dropping frames whose wrist is > 15 cm from the object (and the other hand's contact
frames) leaves runs of >= 45 frames, enough for windows of 30.
"""

from __future__ import annotations

import contextlib
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from . import objects as O
from .hand_model import build_hand_arrays, grasp_pose_coefficients
from .mano_file import write_mano_pkl

__all__ = ["write_grab_root", "write_ply", "write_npz", "INTENTS", "RIGHT_LABELS", "LEFT_LABELS",
           "N_BODY_VERTS", "FPS"]

FPS = 120.0
N_COMPS = 24
N_BODY_VERTS = 10475
RIGHT_LABELS = (22,) + tuple(range(41, 56))
LEFT_LABELS = (21,) + tuple(range(26, 41))
CONTACT_RADIUS = 0.005   # object vertex labelled when a hand vertex is this close
GRASP_CLEARANCE = 0.002  # nearest hand vertex to the object surface at the grasp
START_DISTANCE = 0.32    # active hand's nearest vertex to the object at frame 0 (>= 0.30)
N_SURFACE_SAMPLES = 20000
#: Written at the root: a folder holding it may be rewritten (stale sequences are removed).
MARKER = "hoi-synth-grab.txt"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

GENERIC_INTENTS = ("lift", "pass", "offhand", "inspect")
#: GRAB's object-specific intents (besides the generic ones).
INTENTS: dict[str, tuple[str, ...]] = {
    "mug": ("drink", "toast"), "cup": ("drink", "pour"), "wineglass": ("drink", "toast"),
    "waterbottle": ("drink", "pour", "shake"), "apple": ("eat",), "banana": ("eat", "peel"),
    "binoculars": ("see",), "camera": ("takepicture", "browse"), "toothpaste": ("squeeze", "screw"),
    "toothbrush": ("brush",), "fryingpan": ("cook",), "knife": ("chop", "peel"), "phone": ("call",),
    "hammer": ("use",), "flashlight": ("on",), "stapler": ("staple",), "teapot": ("pour",),
    "flute": ("play",), "gamecontroller": ("play",), "eyeglasses": ("wear", "clean"),
    "headphones": ("use",), "mouse": ("use",), "scissors": ("use",), "lightbulb": ("screw",),
    "stamp": ("stamp",), "alarmclock": ("see",), "watch": ("set",), "airplane": ("fly",),
    "train": ("play",), "doorknob": ("use",), "piggybank": ("use",), "elephant": ("play",),
    "hand": ("shake",),
}
_TO_HEAD = {"drink", "eat", "see", "takepicture", "call", "brush", "wear", "play", "toast", "peel"}
_POUR = {"pour", "shake", "cook", "chop", "squeeze", "use", "stamp", "staple", "screw", "on", "set",
         "fly", "browse", "clean"}
_SPLIT_PATTERN = ("train", "test", "val", "train", "test", "train")
_POOLS = {"train": O.TRAIN_OBJECTS, "test": O.TEST_OBJECTS, "val": O.VAL_OBJECTS}


# =========================================================================== file writers


def write_npz(path: str | os.PathLike, data: dict[str, Any]) -> None:
    """Write ``data`` like ``np.savez_compressed(path, **data)``, reproducibly.

    Each value goes through ``np.asanyarray`` (dicts become 0-d object arrays, pickled) into a
    deflated ``<key>.npy`` member whose zip timestamp is fixed, so equal data gives equal bytes.
    Written to a temporary name and renamed.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for key, value in data.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=True)
    os.replace(tmp, path)


def write_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY (float32 x y z; ``list uchar int`` faces, or ``ushort`` indices
    when they fit), no comments or timestamps: equal meshes give equal bytes."""
    v = np.ascontiguousarray(vertices, dtype="<f4")
    f = np.asarray(faces, dtype=np.int64)
    small = len(v) < 65536
    idx = "ushort" if small else "int"
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(f)}\nproperty list uchar {idx} vertex_indices\nend_header\n")
    rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<u2" if small else "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(rec.tobytes())
    os.replace(tmp, path)


# =========================================================================== small maths


def _minjerk(tau: np.ndarray) -> np.ndarray:
    t = np.clip(tau, 0.0, 1.0)
    return t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)


def _ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """0 before t0, min-jerk up to 1 at t1 (t1 < t0 gives the falling ramp)."""
    if t1 == t0:
        return (t >= t0).astype(float)
    return _minjerk((t - t0) / (t1 - t0))


def _smooth_noise(rng: np.random.Generator, n: int, dims: int, scale: float, width: float) -> np.ndarray:
    """Smooth zero-mean noise (n, dims), std ~scale, correlated over ~width frames."""
    w = rng.standard_normal((n + 8 * int(width), dims))
    w = gaussian_filter1d(w, sigma=width, axis=0, mode="wrap")[4 * int(width):4 * int(width) + n]
    std = w.std(axis=0, keepdims=True)
    return scale * w / np.maximum(std, 1e-12)


def _slerp_seq(Ra: np.ndarray, Rb: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Per-frame slerp between rotation matrices Ra (N,3,3) or (3,3) and Rb, weights s (N,)."""
    Ra = np.broadcast_to(Ra, (len(s), 3, 3))
    Rb = np.broadcast_to(Rb, (len(s), 3, 3))
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", Ra, Rb)).as_rotvec()
    return np.einsum("nij,njk->nik", Ra, Rotation.from_rotvec(rel * s[:, None]).as_matrix())


def _keyframes(T: int, times: list[int], rots: list[np.ndarray], offs: list[np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise min-jerk interpolation of (rotation, offset) keyframes; held outside."""
    R = np.empty((T, 3, 3))
    o = np.empty((T, 3))
    t = np.arange(T)
    R[: times[0]] = rots[0]
    o[: times[0]] = offs[0]
    for k in range(len(times) - 1):
        a, b = times[k], times[k + 1]
        if b <= a:
            continue
        s = _minjerk((t[a:b] - a) / (b - a))
        R[a:b] = _slerp_seq(rots[k], rots[k + 1], s)
        o[a:b] = offs[k] + s[:, None] * (offs[k + 1] - offs[k])
    R[times[-1]:] = rots[-1]
    o[times[-1]:] = offs[-1]
    return R, o


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _rz(a: float) -> np.ndarray:
    return Rotation.from_rotvec([0.0, 0.0, a]).as_matrix()


# =========================================================================== meshes


def body_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A closed humanoid surface of revolution with exactly 10,475 vertices (SMPL-X's count),
    y up like SMPL-X's template, pelvis near the origin."""
    z = np.array([0.0, 0.02, 0.1, 0.45, 0.8, 0.92, 1.05, 1.25, 1.40, 1.46, 1.50, 1.54, 1.60, 1.68, 1.72, 1.74])
    r = np.array([0.0, 0.13, 0.12, 0.13, 0.17, 0.18, 0.14, 0.17, 0.20, 0.13, 0.06, 0.06, 0.095, 0.09, 0.05, 0.0])
    k = 100
    zz = np.linspace(0.0, 1.74, k + 2)
    prof = np.stack([np.interp(zz, z, r), zz], axis=1)
    prof[0, 0] = prof[-1, 0] = 0.0
    n = N_BODY_VERTS - 2
    counts = np.full(k, n // k)
    counts[: n - counts.sum()] += 1
    v, f = O.revolve_exact(prof, counts)
    v = np.stack([v[:, 0], v[:, 2] - 0.92, -v[:, 1]], axis=1)  # z-up -> y-up
    return v, f


# =========================================================================== hand kits


@dataclass
class _HandFrame:
    """Per (side, subject) geometry of the hand in its local frame (MANO output, no global pose)."""

    template: np.ndarray     # (778, 3) float64 (float32 values), the subject's rest hand
    J0: np.ndarray           # (3,) wrist joint of the rest hand
    closures: np.ndarray     # (C,) grid of closures
    coeffs: np.ndarray       # (C, 24) PCA coefficients of each closure
    verts: np.ndarray        # (C, 778, 3) local vertices at each closure
    palm_centre: np.ndarray  # (3,) local
    palm_normal: np.ndarray  # (3,) local, unit, pointing out of the palm
    finger_dir: np.ndarray   # (3,) local, unit, wrist -> middle fingertip, orthogonal to palm_normal
    thumb_dir: np.ndarray    # (3,) local, unit
    radius: float            # bounding radius about palm_centre (all closures)
    fingers: np.ndarray      # ids of the vertices not on the palm
    part: np.ndarray         # (778,) MANO joint owning each vertex
    pinch: np.ndarray        # (3,) local: between thumb and index/middle tips at closure 0.6

    def index(self, closure: float) -> int:
        """Index of the grid closure nearest to ``closure``."""
        return int(np.abs(self.closures - closure).argmin())


class _HandKit:
    """A side's model (as the reader would load it), its layer and labels."""

    def __init__(self, side: str, mano_dir: Path):
        from ..mano import load_mano, ManoLayer

        self.side = side
        self.model = load_mano(mano_dir, side)
        self.layer = ManoLayer(self.model, use_pca=True, num_pca_comps=N_COMPS, flat_hand_mean=True)
        self.components = np.asarray(self.model.arrays["hands_components"], np.float64)[:N_COMPS]
        self.faces = self.model.faces
        part = np.asarray(self.model.arrays["weights"]).argmax(axis=1)  # MANO joint owning each vertex
        base = 40 if side == "right" else 25
        palm = 22 if side == "right" else 21
        self.vertex_label = np.where(part == 0, palm, base + part).astype(np.int8)
        self.part = part
        self.frames: dict[str, _HandFrame] = {}

    def template_for(self, betas: np.ndarray) -> np.ndarray:
        a = self.model.arrays
        v = np.asarray(a["v_template"], np.float64) + np.asarray(a["shapedirs"], np.float64)[:, :, :10] @ betas
        return v.astype(np.float32).astype(np.float64)

    def forward(self, global_orient, hand_pose, transl, template) -> np.ndarray:
        v, _ = self.layer(global_orient, hand_pose, transl, v_template=template)
        return v.astype(np.float64)

    def frame(self, key: str, template: np.ndarray) -> _HandFrame:
        if key in self.frames:
            return self.frames[key]
        closures = np.linspace(0.0, 1.0, 41)
        coeffs = np.stack([np.asarray(grasp_pose_coefficients(float(c), N_COMPS), np.float64) for c in closures])
        n = len(closures)
        verts, joints = self.layer(np.zeros((n, 3)), coeffs, np.zeros((n, 3)), v_template=template)
        verts = verts.astype(np.float64)
        J0 = joints[0, 0].astype(np.float64)
        tips = list((745, 317, 444, 556, 673))
        finger_tips = verts[0, tips[1:]].mean(0)
        fd = _unit(finger_tips - J0)
        curl = verts[-1, tips[1:]].mean(0) - verts[0, tips[1:]].mean(0)
        pn = _unit(curl - (curl @ fd) * fd)
        palm_ids = np.flatnonzero(self.part == 0)
        pc = verts[0, palm_ids].mean(0)
        # put the palm centre on the palm surface
        pc = pc + pn * max(0.0, float(((verts[0, palm_ids] - pc) @ pn).max()))
        thumb = _unit(verts[0, tips[0]] - J0)
        radius = float(np.linalg.norm(verts - pc, axis=2).max())
        k6 = int(np.abs(closures - 0.6).argmin())
        pinch = 0.5 * (verts[k6, tips[0]] + verts[k6, tips[1:3]].mean(0))
        hf = _HandFrame(template, J0, closures, coeffs, verts, pc, pn, fd, thumb, radius,
                        np.flatnonzero(self.part != 0), self.part, pinch)
        self.frames[key] = hf
        return hf

    def transl(self, R: np.ndarray, P: np.ndarray, J0: np.ndarray) -> np.ndarray:
        """MANO transl that puts local vertices v at ``R v + P``: transl = P + R J0 - J0."""
        return P + np.einsum("...ij,j->...i", R, J0) - J0


def _hand_rotation(hf: _HandFrame, d: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Rotation taking the palm normal to ``d`` and the finger direction to ``f`` (orthonormalised)."""
    d = _unit(d)
    f = _unit(f - (f @ d) * d)
    A = np.stack([hf.palm_normal, hf.finger_dir, np.cross(hf.palm_normal, hf.finger_dir)], axis=1)
    B = np.stack([d, f, np.cross(d, f)], axis=1)
    return B @ A.T


# =========================================================================== grasp search


@dataclass
class _Grasp:
    R: np.ndarray        # (3,3) hand rotation (column convention)
    P: np.ndarray        # (3,) hand placement: world = R v_local + P
    closure_index: int
    d: np.ndarray        # approach direction (unit)
    gap: float           # nearest hand vertex to the surface samples
    n_close: int         # hand vertices within 5 mm of the surface


class _Ray:
    """The object's surface samples seen along an approach direction ``d``: their coordinate
    along ``d`` and a 2-D KD-tree of their projection on the plane orthogonal to ``d``."""

    def __init__(self, samples: np.ndarray, d: np.ndarray):
        self.d = _unit(np.asarray(d, float))
        a = np.array([1.0, 0, 0]) if abs(self.d[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = _unit(a - (a @ self.d) * self.d)
        self.basis = np.stack([e1, np.cross(self.d, e1)], axis=1)  # (3, 2)
        self.along = samples @ self.d
        self.tree = cKDTree(samples @ self.basis)

    def first_contact(self, pts: np.ndarray, clearance: float = GRASP_CLEARANCE) -> float:
        """Largest ``lam`` at which ``pts - lam d`` comes within ``clearance`` of a sample when
        moved from far behind (lam = +inf) along ``+d``; -inf if no point ever gets that close.

        Point i and sample j are ``clearance`` apart, first, at
        ``lam = pts_i.d - s_j.d + sqrt(clearance^2 - r_ij^2)`` (r_ij: distance across ``d``).
        """
        pairs = cKDTree(pts @ self.basis).sparse_distance_matrix(self.tree, clearance, output_type="ndarray")
        if len(pairs) == 0:
            return -math.inf
        r = pairs["v"]
        lam = (pts @ self.d)[pairs["i"]] - self.along[pairs["j"]] + np.sqrt(np.maximum(clearance ** 2 - r * r, 0.0))
        return float(lam.max())


_DISTAL_PARTS = (2, 3, 5, 6, 8, 9, 11, 12, 14, 15)  # middle and distal phalanges (MANO joint ids)
_DIGIT_OF_PART = np.array([-1, 0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4])
MAX_PENETRATION = 0.002


def _sweep(hf, ks, R, P, tree, normals, centre, reach_r, distal, digit, table_z):
    """Per closure index in ``ks`` at placement (R, P): distances of all vertices to the
    samples (inf beyond 1 cm), the deepest penetration, the lowest z, the digits touching."""
    later = hf.verts[ks] @ R.T + P  # (K, 778, 3)
    K = len(later)
    flat = later.reshape(-1, 3)
    dist = np.full(len(flat), np.inf)
    sd = np.full(len(flat), np.inf)
    cand = np.flatnonzero(np.einsum("ij,ij->i", flat - centre, flat - centre) < reach_r * reach_r)
    if len(cand):
        dc, idx = tree.query(flat[cand], k=1, distance_upper_bound=0.01, workers=-1)
        near = np.isfinite(dc)
        dist[cand] = dc
        j = idx[near]
        sd[cand[near]] = np.einsum("ij,ij->i", flat[cand[near]] - tree.data[j], normals[j])
    dist = dist.reshape(K, -1)
    sd = sd.reshape(K, -1)
    pen = np.where(np.isfinite(sd), -sd, -np.inf).max(axis=1)
    zmin = later[:, :, 2].min(axis=1)
    touching = (dist <= GRASP_CLEARANCE) & distal[None, :]
    n_digits = np.array([len(np.unique(digit[row])) for row in touching])
    bad = (pen > MAX_PENETRATION) | (zmin < table_z + 0.001)
    return dist, n_digits, bad, zmin


def _pick(stat):
    """First step where two digits touch, else the last step before a penetration/table stop."""
    dist, n_digits, bad, zmin = stat
    bad = bad.copy()
    bad[0] = False
    stop = np.flatnonzero(bad)
    last_ok = (int(stop[0]) - 1) if len(stop) else len(bad) - 1
    done = np.flatnonzero(n_digits[1:last_ok + 1] >= 2)
    k = int(done[0]) + 1 if len(done) else last_ok
    return k, int(n_digits[k]), float(zmin[k]), float(zmin[0]), dist[k]


def _find_grasp(hf: _HandFrame, tree: cKDTree, normals: np.ndarray, ray: _Ray, site: np.ndarray,
                R: np.ndarray, table_z: float, preshapes=(0.0, 0.3), anchors=("palm",),
                lift_for_table: bool = False, obstacles: cKDTree | None = None) -> _Grasp | None:
    """A grasp for the hand with rotation R moving along ``ray.d`` with an anchor point of the
    hand (``"palm"``: palm centre, power grasp; ``"pinch"``: between thumb and fingertips) on
    the line through ``site``.

    For each anchor and pre-shape closure: stop the hand at first contact (nearest vertex
    ``GRASP_CLEARANCE`` from the surface samples of ``tree``, outward ``normals``), then close
    the fingers until the middle/distal phalanges of two digits reach the surface, or until
    closing further would push a vertex deeper than ``MAX_PENETRATION`` into the object or
    under the table. The best grasp is feasible (above the table, clear of ``obstacles``),
    then wraps two digits, then has the most vertices within 5 mm of the surface. With
    ``lift_for_table`` a placement that would go under the table is moved up and searched again.
    """
    d = ray.d
    up = np.array([0.0, 0.0, 1.0])
    best = None
    digit = _DIGIT_OF_PART[hf.part]
    distal = np.isin(hf.part, _DISTAL_PARTS)
    centre = tree.data.mean(0)
    reach_r = float(np.linalg.norm(tree.data - centre, axis=1).max()) + 0.01
    for anchor in anchors:
        a_local = hf.palm_centre if anchor == "palm" else hf.pinch
        for c0 in preshapes:
            i0 = hf.index(c0)
            site_k = np.asarray(site, float)
            lam = -math.inf
            for _ in range(4):
                P0 = site_k - R @ a_local
                pts = hf.verts[i0] @ R.T + P0
                lam = ray.first_contact(pts)
                if not np.isfinite(lam):
                    break
                P = P0 - lam * d
                zmin0 = float((pts - lam * d)[:, 2].min())
                if lift_for_table and zmin0 < table_z + 0.001 and site_k[2] < table_z + 0.3:
                    site_k = site_k + up * (table_z + 0.003 - zmin0)
                    continue
                break
            if not np.isfinite(lam):
                continue
            # close the fingers from the pre-shape: coarse steps, then the last bracket finely
            k_all = np.arange(i0, len(hf.closures))
            coarse = k_all[::2]
            stat = _sweep(hf, coarse, R, P, tree, normals, centre, reach_r, distal, digit, table_z)
            k, n_dig, zk, z0, dk = _pick(stat)
            if 0 < k < len(coarse) and coarse[k] - coarse[k - 1] > 1:
                fine = np.arange(coarse[k - 1], min(coarse[k] + 1, len(hf.closures)))
                st2 = _sweep(hf, fine, R, P, tree, normals, centre, reach_r, distal, digit, table_z)
                k2, n_dig, zk, _, dk = _pick(st2)
                ci = int(fine[k2])
            else:
                ci = int(coarse[k])
            world = hf.verts[ci] @ R.T + P
            n_close = int((dk <= CONTACT_RADIUS).sum())
            gap = float(dk.min()) if np.isfinite(dk).any() else CONTACT_RADIUS
            ok = float(min(zk, z0)) >= table_z + 0.001
            if obstacles is not None:
                od, _ = obstacles.query(world, k=1, distance_upper_bound=0.003)
                ok = ok and not np.isfinite(od).any()
            score = (ok, bool(n_dig >= 2), n_close)
            if best is None or score > best[0]:
                g = _Grasp(R, P, ci, d, gap, n_close)
                g.ok = ok  # type: ignore[attr-defined]
                g.preshape = i0  # type: ignore[attr-defined]
                g.score = score  # type: ignore[attr-defined]
                best = (score, g)
    return None if best is None else best[1]


# =========================================================================== sequences


@dataclass
class _Spec:
    subject: int          # 1-based
    gender: str
    obj: str
    intent: str
    k: int
    hand: str             # active hand
    bimanual: bool
    frames: int
    index: int            # global sequence index

    @property
    def sbj(self) -> str:
        return f"s{self.subject}"

    @property
    def name(self) -> str:
        return f"{self.obj}_{self.intent}_{self.k}"


def _schedule(subjects: int, per_subject: int, frames: int, seed: int, full_size: bool) -> list[_Spec]:
    rng = np.random.default_rng([int(seed), 101])
    specs: list[_Spec] = []
    g = 0
    for s in range(1, subjects + 1):
        counts: dict[tuple[str, str], int] = {}
        for _ in range(per_subject):
            split = _SPLIT_PATTERN[g % len(_SPLIT_PATTERN)]
            pool = _POOLS[split]
            obj = pool[int(rng.integers(len(pool)))]
            intents = INTENTS.get(obj, ()) + GENERIC_INTENTS
            intent = intents[int(rng.integers(len(intents)))]
            k = counts[(obj, intent)] = counts.get((obj, intent), 0) + 1
            hand = "left" if g % 4 == 3 else "right"
            bimanual = intent in ("pass", "offhand") or g % 4 == 1
            n = int(rng.integers(491, 4461)) if full_size else int(frames)
            specs.append(_Spec(s, _gender(s), obj, intent, k, hand, bimanual, n, g))
            g += 1
    return specs


def _gender(subject: int) -> str:
    """Odd subjects male, even female (so both subject_meshes folders exist)."""
    return "male" if subject % 2 == 1 else "female"


def _durations(T: int) -> dict[str, int]:
    base = {
        "idle": np.clip(0.04 * T, 8, 60), "approach": np.clip(0.16 * T, 30, 150),
        "close": np.clip(0.08 * T, 16, 60), "hold": np.clip(0.05 * T, 8, 40),
        "lift": np.clip(0.10 * T, 24, 120), "place": np.clip(0.10 * T, 24, 120),
        "release": np.clip(0.06 * T, 12, 60), "retreat": np.clip(0.10 * T, 24, 150),
    }
    total = sum(base.values())
    if total > 0.75 * T:
        base = {k: v * 0.75 * T / total for k, v in base.items()}
    out = {k: max(2, int(round(v))) for k, v in base.items()}
    out["manip"] = T - sum(out.values())
    if out["manip"] < 4:
        raise ValueError(f"a sequence needs more frames than {T}")
    return out


@dataclass
class _Sequence:
    data: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)


def _make_sequence(spec: _Spec, kits: dict[str, _HandKit], subj: dict, seed: int, mesh_cache: dict) -> _Sequence:
    """One sequence's GRAB dict (``data``) and what the generator knows about it (``info``)."""
    rng = np.random.default_rng([int(seed), 202, spec.index])
    T = spec.frames
    t = np.arange(T, dtype=np.float64)
    D = _durations(T)
    a0 = D["idle"]
    a1 = a0 + D["approach"]
    a2 = a1 + D["close"]
    a3 = a2 + D["hold"]
    a4 = a3 + D["lift"]
    a5 = a4 + D["manip"]
    a6 = a5 + D["place"]
    a7 = a6 + D["release"]
    side = spec.hand
    other = "left" if side == "right" else "right"
    sgn = 1.0 if side == "right" else -1.0  # the active hand's side of the body (+x for right)

    mverts, _, samples, normals, radius_o = mesh_cache[spec.obj]
    site_l, mode = O.grasp_hint(spec.obj)

    # ---------------------------------------------------------------- scene
    table_z = float(rng.uniform(0.72, 0.78))
    yaw = float(rng.uniform(-math.pi, math.pi))
    R0 = _rz(yaw)
    zmin_l = float((mverts @ R0.T)[:, 2].min())
    t0 = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.22, -0.12), table_z - zmin_l])
    samples_w = samples @ R0.T + t0
    normals_w = normals @ R0.T
    tree = cKDTree(samples_w)
    site_w = R0 @ site_l + t0
    up = np.array([0.0, 0.0, 1.0])

    hk = kits[side]
    hf = hk.frame(f"{spec.sbj}", subj[side])
    # approach direction and finger direction; objects marked "top" also try a side grasp
    grasp = None
    modes = (mode,) if mode == "side" else ("top", "side")
    for attempt in range(6):
        for mode_k in modes:
            if mode_k == "side":
                alpha = math.radians(rng.uniform(25, 80))
                d = _unit(np.array([-sgn * math.sin(alpha), math.cos(alpha), rng.uniform(-0.15, 0.05)]))
                f = _unit(np.cross(up, d))
                R = _hand_rotation(hf, d, f)
                if (R @ hf.thumb_dir)[2] < 0:
                    R = _hand_rotation(hf, d, -f)
                R = Rotation.from_rotvec(d * math.radians(rng.uniform(-20, 20))).as_matrix() @ R
            else:
                d = _unit(np.array([-sgn * rng.uniform(0.0, 0.25), rng.uniform(0.0, 0.3), -1.0]))
                ext = mverts.max(0) - mverts.min(0)
                long_axis = R0 @ (np.array([1.0, 0, 0]) if ext[0] >= ext[1] else np.array([0, 1.0, 0]))
                if abs(ext[0] - ext[1]) < 0.2 * max(ext[0], ext[1]):
                    a = rng.uniform(0, math.pi)
                    long_axis = np.array([math.cos(a), math.sin(a), 0.0])
                f = _unit(np.cross(up, long_axis))
                if f[1] < 0:
                    f = -f
                R = _hand_rotation(hf, d, f)
            g = _find_grasp(hf, tree, normals_w, _Ray(samples_w, d), site_w, R, table_z,
                            anchors=("palm",) if mode_k == "side" else ("palm", "pinch"),
                            lift_for_table=mode_k == "side")
            if g is not None and (grasp is None or g.score > grasp.score):  # type: ignore[attr-defined]
                grasp = g
                grasp.mode = mode_k  # type: ignore[attr-defined]
            if grasp is not None and grasp.score[:2] == (True, True):  # type: ignore[attr-defined]
                break
        if grasp is not None and grasp.ok:  # type: ignore[attr-defined]
            break
    if grasp is None:  # pragma: no cover - every object has a reachable surface
        raise RuntimeError(f"no grasp found for {spec.obj}")
    mode = grasp.mode  # type: ignore[attr-defined]
    Rg, Pg, ci = grasp.R, grasp.P, grasp.closure_index
    c_grasp = hf.coeffs[ci]
    d = grasp.d

    # ---------------------------------------------------------------- object keyframes (delta)
    # delta(t): x -> Rd (x - t0) + t0 + od, applied to the object and the attached hand
    lift = np.array([sgn * rng.uniform(0.0, 0.06), -rng.uniform(0.03, 0.08), rng.uniform(0.12, 0.22)])
    times = [a3, a4]
    rots = [np.eye(3), Rotation.from_rotvec(rng.normal(0, 0.08, 3)).as_matrix()]
    offs = [np.zeros(3), lift]
    n_key = max(2, int(round(D["manip"] / 80)))
    key_t = np.linspace(a4, a5, n_key + 1)[1:].round().astype(int)
    for j, kt in enumerate(key_t):
        jitter = rng.normal(0, 0.025, 3)
        if spec.intent in _TO_HEAD and j % 2 == 0:
            off = np.array([-sgn * 0.04, -0.22, 0.38]) + jitter
            rv = np.array([-rng.uniform(0.5, 1.1), 0.0, 0.0]) + rng.normal(0, 0.1, 3)
        elif spec.intent in _POUR and j % 2 == 0:
            off = lift + np.array([-sgn * 0.05, 0.05, 0.05]) + jitter
            rv = np.array([0.0, sgn * rng.uniform(0.6, 1.3), 0.0]) + rng.normal(0, 0.1, 3)
        elif spec.intent in ("pass", "offhand"):
            off = lift + np.array([-sgn * rng.uniform(0.10, 0.18), 0.0, 0.02]) + jitter
            rv = np.array([0.0, 0.0, -sgn * rng.uniform(0.2, 0.6)]) + rng.normal(0, 0.1, 3)
        elif spec.intent == "inspect":
            off = lift + np.array([0.0, -0.08, 0.08]) + jitter
            rv = _unit(rng.normal(size=3)) * rng.uniform(0.6, 1.4)
        else:
            off = lift + jitter
            rv = rng.normal(0, 0.3, 3)
        times.append(int(kt))
        rots.append(Rotation.from_rotvec(rv).as_matrix())
        offs.append(off)
    # put down: rotation about the vertical only, so the object rests on the table again
    place_yaw = float(rng.uniform(-0.5, 0.5))
    place_off = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), 0.0])
    times.append(a6)
    rots.append(_rz(place_yaw))
    offs.append(place_off)
    Rd, od = _keyframes(T, times, rots, offs)
    # smooth manipulation noise, zero while the object rests on the table
    env = _ramp(t, a3, a3 + 0.5 * D["lift"]) * _ramp(t, a6, a6 - 0.5 * D["place"])
    noise_r = _smooth_noise(rng, T, 3, 0.03, 12) * env[:, None]
    noise_p = _smooth_noise(rng, T, 3, 0.004, 12) * env[:, None]
    Rd = np.einsum("nij,njk->nik", Rotation.from_rotvec(noise_r).as_matrix(), Rd)
    od = od + noise_p
    # object pose (column convention): R_o = Rd R0, t_o = t0 + od
    R_o = np.einsum("nij,jk->nik", Rd, R0)
    t_o = t0 + od

    # ---------------------------------------------------------------- active hand
    R_h = np.empty((T, 3, 3))
    P_h = np.empty((T, 3))
    R_h[a2:] = np.einsum("nij,jk->nik", Rd[a2:], Rg)
    P_h[a2:] = np.einsum("nij,j->ni", Rd[a2:], Pg - t0) + t0 + od[a2:]
    # start pose: back along the approach, to the side, a little higher, more relaxed rotation
    R_start = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ Rg
    back = -d.copy()
    back[2] = max(back[2], 0.0)
    back = _unit(back + np.array([sgn * 0.4, -0.4, 0.0]))
    P_start = Pg + back * 0.40 + up * rng.uniform(0.03, 0.10)
    closure0 = hf.coeffs[hf.index(0.1)]  # slightly relaxed open hand
    obj_tree = cKDTree(mverts @ R0.T + t0)
    for _ in range(4):
        v0 = hf.verts[hf.index(0.1)] @ R_start.T + P_start
        P_start[2] += max(0.0, table_z + 0.05 - float(v0[:, 2].min()))
        v0 = hf.verts[hf.index(0.1)] @ R_start.T + P_start
        gap0 = float(obj_tree.query(v0, k=1)[0].min())
        if gap0 >= START_DISTANCE:
            break
        P_start = P_start + back * (START_DISTANCE - gap0 + 0.01)
    P_pre = Pg - d * 0.06 + up * 0.015
    # idle then approach (start -> pre-grasp, arcing up), then close in (pre -> grasp)
    s_app = _minjerk((t - a0) / D["approach"])
    ia = slice(0, a1)
    P_h[ia] = (P_start + s_app[ia, None] * (P_pre - P_start)
               + up * (0.06 * np.sin(math.pi * s_app[ia]))[:, None])
    R_h[ia] = _slerp_seq(R_start, Rg, s_app[ia])
    ib = slice(a1, a2)
    s_in = _minjerk((t[ib] - a1) / (0.7 * D["close"]))
    P_h[ib] = P_pre + s_in[:, None] * (Pg - P_pre)
    R_h[ib] = Rg
    # release (open, back off along the rotated approach direction) then retreat
    d_end = Rd[a6] @ d
    P_rel = P_h[a6] - d_end * 0.05 + up * 0.01
    ic = slice(a6, a7)
    s_out = _minjerk((t[ic] - a6 - 0.3 * D["release"]) / (0.7 * D["release"]))
    P_h[ic] = P_h[a6] + s_out[:, None] * (P_rel - P_h[a6])
    R_h[ic] = R_h[a6]
    R_end = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ R_h[a6]
    P_end = P_start + rng.normal(0, 0.03, 3)
    v_end = hf.verts[getattr(grasp, 'preshape', 0)] @ R_end.T + P_end
    P_end[2] += max(0.0, table_z + 0.05 - float(v_end[:, 2].min()))
    idd = slice(a7, T)
    s_ret = _minjerk((t[idd] - a7) / D["retreat"])
    P_h[idd] = P_rel + s_ret[:, None] * (P_end - P_rel) + up * (0.05 * np.sin(math.pi * s_ret))[:, None]
    R_h[idd] = _slerp_seq(R_h[a6], R_end, s_ret)
    # free-motion noise (zero near the object)
    env_h = np.clip(_ramp(t, a1 - 0.3 * D["approach"], a1 - 0.6 * D["approach"])
                    + _ramp(t, a7, a7 + 0.5 * D["retreat"]), 0, 1) * _ramp(t, 0, a0)
    P_h += _smooth_noise(rng, T, 3, 0.006, 15) * env_h[:, None]
    R_h = np.einsum("nij,njk->nik", Rotation.from_rotvec(_smooth_noise(rng, T, 3, 0.03, 15) * env_h[:, None]).as_matrix(), R_h)
    # fingers: relaxed -> open pre-shape -> grasp -> open
    c_open = hf.coeffs[getattr(grasp, 'preshape', 0)]
    pose = np.empty((T, N_COMPS))
    s_pre = _minjerk((t - a0) / D["approach"])
    pose[:] = closure0 + s_pre[:, None] * (c_open - closure0)
    s_close = _minjerk((t - a1 - 0.3 * D["close"]) / (0.7 * D["close"]))
    pose = pose + s_close[:, None] * (c_grasp - pose)
    c_rel = hf.coeffs[getattr(grasp, 'preshape', 0)]
    s_open = _minjerk((t - a6) / (0.6 * D["release"]))
    pose = pose + s_open[:, None] * (c_rel - pose)
    finger_env = np.clip(_ramp(t, a1 - 0.2 * D["approach"], a1 - 0.5 * D["approach"])
                         + _ramp(t, a7, a7 + 0.3 * D["retreat"]), 0, 1) * _ramp(t, 0, a0)
    pose[:, :8] += _smooth_noise(rng, T, 8, 0.04, 10) * finger_env[:, None] * np.linspace(1, 0.3, 8)
    hands = {side: (R_h, P_h, pose)}

    # ---------------------------------------------------------------- the other hand
    of = kits[other].frame(f"{spec.sbj}", subj[other])
    R_idle = _hand_rotation(of, np.array([0.0, 0.0, -1.0]), np.array([sgn * 0.3, 1.0, 0.0]))
    # resting on the other side, clear of the object (its size counted) and above the table
    lateral = 0.30 + radius_o + rng.uniform(0.0, 0.08) + (0.15 if spec.intent in ("pass", "offhand") else 0.0)
    P_idle = np.array([t0[0] - sgn * lateral, rng.uniform(-0.42, -0.36), 0.0]) - R_idle @ of.palm_centre
    idle_low = float((of.verts[of.index(0.15)] @ R_idle.T)[:, 2].min())
    P_idle[2] = table_z + 0.035 - idle_low
    R2 = np.broadcast_to(R_idle, (T, 3, 3)).copy()
    P2 = P_idle + _smooth_noise(rng, T, 3, 0.004, 25)
    R2 = np.einsum("nij,njk->nik", Rotation.from_rotvec(_smooth_noise(rng, T, 3, 0.02, 25)).as_matrix(), R2)
    pose2 = np.broadcast_to(of.coeffs[of.index(0.15)], (T, N_COMPS)).copy()
    pose2[:, :6] += _smooth_noise(rng, T, 6, 0.03, 20)
    touch = None
    if spec.bimanual:
        touch = _touch(spec, rng, t, a4, a5, of, hk, hf, R_o, t_o, R_h, P_h, pose, samples, normals, table_z)
        if touch is not None:
            (tb, te, tr, Rg2, Pg2_local, ci2) = touch
            # attached pose: world = R_o (Rg2 v + Pg2_local) + t_o (Rg2, Pg2 in the object frame)
            R_att = np.einsum("nij,jk->nik", R_o, Rg2)
            P_att = np.einsum("nij,j->ni", R_o, Pg2_local) + t_o
            w = np.clip(_ramp(t, tb - tr, tb) * _ramp(t, te + tr, te), 0, 1)
            R2 = _slerp_seq_batch(R2, R_att, w)
            P2 = P2 + w[:, None] * (P_att - P2)
            pose2 = pose2 + w[:, None] * (of.coeffs[ci2] - pose2)
            # keep the transitions above the table (the attached stretch is checked in _touch)
            moving = np.flatnonzero((w > 0) & (w < 1))
            if len(moving):
                ci_t = np.rint(np.interp(w[moving], [0, 1], [of.index(0.15), ci2])).astype(int)
                low = np.einsum("nvj,nij->nvi", of.verts[ci_t], R2[moving])[:, :, 2].min(axis=1)
                for _ in range(4):
                    deficit = np.zeros(T)
                    deficit[moving] = np.maximum(0.0, table_z + 0.01 - (low + P2[moving, 2]))
                    if deficit.max() <= 0:
                        break
                    env = gaussian_filter1d(maximum_filter1d(deficit, size=21), 4.0)
                    P2[:, 2] += env * (1.0 - w)  # fades out where the hand is attached
    hands[other] = (R2, P2, pose2)

    # ---------------------------------------------------------------- contacts
    contact_obj, present = _contacts(kits, subj, spec, hands, R_o, t_o, mverts)
    contact_body = np.zeros((T, N_BODY_VERTS), np.int8)
    for lab in RIGHT_LABELS + LEFT_LABELS:
        rows = present[:, lab]
        if rows.any():
            ids = _body_block(lab)
            contact_body[np.ix_(np.flatnonzero(rows), ids)] = lab

    # ---------------------------------------------------------------- params
    data = _pack(spec, kits, subj, hands, R_o, t_o, table_z, T, contact_obj, contact_body, rng)
    info = {
        "name": f"{spec.sbj}/{spec.name}", "hand": side, "bimanual": touch is not None,
        "frames": T, "grasp": [int(a2), int(a6)], "start_gap": float(gap0),
        "touch": [int(touch[0]), int(touch[1])] if touch is not None else None,
        "touch_window": [int(touch[0] - touch[2]), int(touch[1] + touch[2])] if touch is not None else None,
        "closure": float(hf.closures[ci]), "gap": float(grasp.gap), "mode": mode,
        "table_z": table_z,
    }
    return _Sequence(data, info)


def _slerp_seq_batch(Ra: np.ndarray, Rb: np.ndarray, w: np.ndarray) -> np.ndarray:
    out = Ra.copy()
    m = w > 0
    if m.any():
        out[m] = _slerp_seq(Ra[m], Rb[m], w[m])
    return out


def _touch(spec, rng, t, a4, a5, of, hk, hf, R_o, t_o, R_h, P_h, pose, samples, normals, table_z):
    """The other hand's grasp for a stretch of the manipulation phase, in the object frame.

    Returns (tb, te, transition, R (object frame), P (object frame), closure index) or None.
    """
    T = len(t)
    span = a5 - a4
    tr = max(4, min(60, int(round(0.15 * span))))
    dur = max(8, min(360, int(round(0.35 * span))))
    te = a5 - tr - 2
    tb = te - dur
    if tb - tr < a4:
        return None
    tm = (tb + te) // 2
    Ro, to = R_o[tm], t_o[tm]
    # work in the object's local frame
    tree = cKDTree(samples)
    ctr = samples.mean(0)
    rad = float(np.linalg.norm(samples - ctr, axis=1).max())
    # active hand vertices in the object frame (obstacle)
    act_world = hk.forward(Rotation.from_matrix(R_h[tm]).as_rotvec()[None], pose[tm][None],
                           hk.transl(R_h[tm], P_h[tm], hf.J0)[None], hf.template)[0]
    act_local = (act_world - to) @ Ro
    obstacles = cKDTree(act_local)
    sgn_other = -1.0 if spec.hand == "right" else 1.0
    u_act = _unit(act_local.mean(0) - ctr)
    up_l = Ro.T @ np.array([0.0, 0.0, 1.0])
    found = None
    for attempt in range(16):
        if attempt < 6:
            # from the other hand's side of the body (world), then into the object frame
            az = rng.uniform(-0.6, 0.6)
            d_l = Ro.T @ _unit(np.array([-sgn_other * math.cos(az), math.sin(az), rng.uniform(-0.3, 0.1)]))
        else:
            # any direction that comes at the object from away from the active hand, not from below
            d_l = _unit(rng.normal(size=3))
            if d_l @ u_act < 0.2 or (Ro @ d_l)[2] > 0.1:
                continue
        ref = up_l if abs(up_l @ d_l) < 0.9 else Ro.T[:, 0]
        f_l = _unit(np.cross(ref, d_l))
        Rl = _hand_rotation(of, d_l, f_l)
        if (Rl @ of.thumb_dir) @ up_l < 0:
            Rl = _hand_rotation(of, d_l, -f_l)
        g = _find_grasp(of, tree, normals, _Ray(samples, d_l), ctr + rng.normal(0, 0.01, 3), Rl, -np.inf,
                        preshapes=(0.0, 0.25), anchors=("palm", "pinch"), obstacles=obstacles)
        if g is not None and g.ok and g.n_close >= 3:  # type: ignore[attr-defined]
            # attached to the object over the stretch, the hand must stay above the table
            fr = np.linspace(tb - tr, te + tr, 9).round().astype(int)
            local = of.verts[g.closure_index] @ g.R.T + g.P
            zmin = float(np.einsum("vj,nij->nvi", local, R_o[fr])[:, :, 2].min(axis=1).__add__(t_o[fr, 2]).min())
            if zmin < table_z + 0.01:
                continue
            if found is None or g.n_close > found.n_close:
                found = g
            if g.n_close >= 12:
                break
    if found is None:
        return None
    return tb, te, tr, found.R, found.P, found.closure_index


def _body_block(label: int) -> np.ndarray:
    """Fixed body-vertex ids standing for SMPL-X part ``label`` (right hand near 7,400, left 4,600)."""
    if label in RIGHT_LABELS:
        base, k = 7400, RIGHT_LABELS.index(label)
    else:
        base, k = 4600, LEFT_LABELS.index(label)
    return base + 20 * k + np.arange(12)


def _contacts(kits, subj, spec, hands, R_o, t_o, mverts):
    """Object contact labels (T, V_obj) int8 and the labels present per frame (T, 56) bool.

    Each hand's vertices are expressed in the object frame; frames with the same relative
    configuration (the whole hold) are computed once. An object vertex takes the label of the
    nearest hand vertex within 5 mm; where both hands reach a vertex the active hand (first
    in ``hands``) keeps it.
    """
    T = len(R_o)
    V = len(mverts)
    labels = np.zeros((T, V), np.int8)
    present = np.zeros((T, 56), bool)
    tree = cKDTree(mverts)
    centre = (mverts.max(0) + mverts.min(0)) / 2
    r_obj = float(np.linalg.norm(mverts - centre, axis=1).max())
    for side, (R_h, P_h, pose) in hands.items():
        kit = kits[side]
        hf = kit.frame(spec.sbj, subj[side])
        R_loc = np.einsum("nji,njk->nik", R_o, R_h)
        P_loc = np.einsum("nji,nj->ni", R_o, P_h - t_o)
        pc = np.einsum("nij,j->ni", R_loc, hf.palm_centre) + P_loc
        cand = np.flatnonzero(np.linalg.norm(pc - centre, axis=1) < r_obj + hf.radius + CONTACT_RADIUS)
        if len(cand) == 0:
            continue
        key = np.round(np.concatenate([R_loc[cand].reshape(len(cand), 9), P_loc[cand], pose[cand]], axis=1), 9)
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.ravel()
        uc = cand[first]
        go = Rotation.from_matrix(R_loc[uc]).as_rotvec()
        verts = kit.forward(go, pose[uc], kit.transl(R_loc[uc], P_loc[uc], hf.J0), hf.template)
        flat = verts.reshape(-1, 3)
        dist, _ = tree.query(flat, k=1, distance_upper_bound=CONTACT_RADIUS)
        near = np.flatnonzero(np.isfinite(dist))
        if len(near) == 0:
            continue
        pairs = tree.sparse_distance_matrix(cKDTree(flat[near]), CONTACT_RADIUS, output_type="ndarray")
        oi = pairs["i"].astype(np.int64)
        hj = near[pairs["j"]]
        u = hj // 778
        hv = hj % 778
        order = np.lexsort((hv, pairs["v"], oi, u))  # per (u, object vertex): nearest hand vertex first
        u, oi, hv = u[order], oi[order], hv[order]
        keep = np.ones(len(u), bool)
        keep[1:] = (u[1:] != u[:-1]) | (oi[1:] != oi[:-1])
        u, oi, lab = u[keep], oi[keep], kit.vertex_label[hv[keep]]
        # group the (u, vertex, label) triples by configuration and write each to its frames
        bounds = np.flatnonzero(np.r_[True, u[1:] != u[:-1], True])
        frames_of = np.argsort(inv, kind="stable")
        fb = np.searchsorted(inv[frames_of], np.arange(len(uc) + 1))
        for b0, b1 in zip(bounds[:-1], bounds[1:]):
            uu = u[b0]
            rows = cand[frames_of[fb[uu]:fb[uu + 1]]]
            cols = oi[b0:b1]
            block = labels[np.ix_(rows, cols)]
            labels[np.ix_(rows, cols)] = np.where(block == 0, lab[b0:b1][None, :], block)
            present[np.ix_(rows, np.unique(lab[b0:b1]))] = True
    return labels, present


def _pack(spec, kits, subj, hands, R_o, t_o, table_z, T, contact_obj, contact_body, rng) -> dict:
    gender = spec.gender
    sbj = spec.sbj
    hand_params = {}
    full = {}
    for side in ("right", "left"):
        R_h, P_h, pose = hands[side]
        kit = kits[side]
        hf = kit.frame(sbj, subj[side])
        go = Rotation.from_matrix(R_h).as_rotvec()
        tr = kit.transl(R_h, P_h, hf.J0)
        fp = pose @ kit.components
        full[side] = fp
        hand_params[side] = {
            "global_orient": go.astype(np.float64), "hand_pose": np.asarray(pose, np.float64),
            "transl": tr.astype(np.float64), "fullpose": fp.astype(np.float64),
        }
    # body: standing behind the table edge, facing +y (SMPL-X is y-up, facing +z)
    R_body = _rz(math.pi) @ Rotation.from_rotvec([math.pi / 2, 0, 0]).as_matrix()
    # (only shapes matter for the body: a constant pose per sequence keeps the files small)
    body_go = np.tile(Rotation.from_matrix(R_body).as_rotvec(), (T, 1))
    body_tr = np.array([0.0, -0.62, 0.93]) + _smooth_noise(rng, T, 3, 0.01, 30)
    body_pose = np.tile(rng.normal(0, 0.1, 63), (T, 1))
    jaw = np.zeros((T, 3))
    leye = np.zeros((T, 3))
    reye = np.zeros((T, 3))
    expression = np.tile(rng.normal(0, 0.5, 10), (T, 1))
    fullpose = np.concatenate([body_go, body_pose, jaw, leye, reye, full["left"], full["right"]], axis=1)
    root = "tools/subject_meshes"
    go_obj = Rotation.from_matrix(np.transpose(R_o, (0, 2, 1))).as_rotvec()  # GRAB: world = local @ R + t
    return {
        "gender": gender,
        "sbj_id": sbj,
        "obj_name": spec.obj,
        "motion_intent": spec.intent,
        "framerate": FPS,
        "n_frames": T,
        "n_comps": N_COMPS,
        "body": {
            "params": {
                "transl": body_tr, "global_orient": body_go, "body_pose": body_pose, "jaw_pose": jaw,
                "leye_pose": leye, "reye_pose": reye,
                "left_hand_pose": hand_params["left"]["hand_pose"].copy(),
                "right_hand_pose": hand_params["right"]["hand_pose"].copy(),
                "fullpose": fullpose, "expression": expression,
            },
            "vtemp": f"{root}/{gender}/{sbj}.ply",
        },
        "lhand": {"params": hand_params["left"], "vtemp": f"{root}/{gender}/{sbj}_lhand.ply"},
        "rhand": {"params": hand_params["right"], "vtemp": f"{root}/{gender}/{sbj}_rhand.ply"},
        "object": {
            "params": {"global_orient": go_obj.astype(np.float64), "transl": np.asarray(t_o, np.float64)},
            "object_mesh": f"tools/object_meshes/contact_meshes/{spec.obj}.ply",
        },
        "table": {
            "params": {"global_orient": np.zeros((T, 3)), "transl": np.tile([0.0, 0.0, table_z], (T, 1))},
            "table_mesh": "tools/object_meshes/contact_meshes/table.ply",
        },
        "contact": {"body": contact_body, "object": contact_obj},
    }


# =========================================================================== entry point


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run MANO on a fixed thread count (bit-reproducible floats), restoring the setting."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def write_grab_root(out: str | os.PathLike, *, subjects: int = 2, sequences_per_subject: int = 6,
                    frames: int = 480, seed: int = 0, full_size: bool = False,
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """Write a synthetic GRAB root at `out`; return a summary dict (paths, counts, seed).

    Parameters
    ----------
    out : folder to write (created; files of the same names are replaced).
    subjects, sequences_per_subject : dataset size. With ``full_size`` and both left at their
        defaults (2, 6), 10 subjects x 5 sequences are written (>= 100k source frames).
    frames : frames per sequence (120 fps); ignored with ``full_size`` (seeded lengths of
        491-4,460 frames, GRAB's range).
    seed : everything is a function of it: the same seed gives byte-identical files.
    full_size : GRAB's real proportions (contact meshes ~30k vertices, long sequences); for
        benchmarks. One sequence is held in memory at a time.
    progress : called as ``progress(done, total)`` after each sequence.

    Returns a JSON-able dict: ``root``, ``seed``, ``full_size``, ``n_subjects``, ``n_sequences``,
    ``n_frames`` (source frames), ``bytes``, ``mano_dir``, ``sequences`` (per-sequence info:
    name, path, object, intent, split, hand, bimanual, frames, grasp/touch frame ranges...),
    ``objects``, ``splits`` (split -> sequence names) and ``subjects`` (id -> gender).
    """
    out = Path(out)
    seed = int(seed)
    full_size = bool(full_size)
    if full_size and (subjects, sequences_per_subject) == (2, 6):
        subjects, sequences_per_subject = 10, 5
    if subjects < 1 or sequences_per_subject < 1:
        raise ValueError("need at least one subject and one sequence per subject")
    if not full_size and frames < 120:
        raise ValueError(f"frames must be >= 120 (got {frames})")
    specs = _schedule(subjects, sequences_per_subject, frames, seed, full_size)
    if full_size and (subjects, sequences_per_subject) == (10, 5):
        total = sum(s.frames for s in specs)
        if total < 100_000:
            for s in specs:
                s.frames = min(4460, int(math.ceil(s.frames * 100_000 / total)) + 1)

    existing = sorted((out / "grab").glob("s*/*.npz")) if (out / "grab").is_dir() else []
    if existing and not (out / MARKER).is_file():
        raise FileExistsError(f"{out / 'grab'} already holds sequence files that this generator did not write; "
                              "choose an empty folder (a real GRAB root is never overwritten)")
    for sub in ("grab", "mano", "tools/object_meshes/contact_meshes",
                "tools/subject_meshes/male", "tools/subject_meshes/female"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by hoidata.synth.grab.write_grab_root (synthetic GRAB layout)\n")
    mano_dir = out / "mano"
    for side, fname in (("right", "MANO_RIGHT.pkl"), ("left", "MANO_LEFT.pkl")):
        write_mano_pkl(build_hand_arrays(side, seed), mano_dir / fname, seed=seed)

    # objects: meshes and dense surface samples
    objects_used = sorted({s.obj for s in specs})
    mesh_cache = {}
    mesh_dir = out / "tools/object_meshes/contact_meshes"
    for name in objects_used:
        m = O.object_mesh(name, full_size)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        write_ply(mesh_dir / f"{name}.ply", v, f)
        samples, normals = O.surface_samples(name, N_SURFACE_SAMPLES, full_size, return_normals=True)
        ctr = (v.max(0) + v.min(0)) / 2
        mesh_cache[name] = (v, f, samples, normals, float(np.linalg.norm(v - ctr, axis=1).max()))
    tm = O.table_mesh()
    write_ply(mesh_dir / "table.ply", tm.vertices, tm.faces)

    seq_infos = []
    with _torch_threads(1):
        kits = {side: _HandKit(side, mano_dir) for side in ("right", "left")}
        # subjects: hand templates (seeded shape) and a body mesh
        bv, bf = body_mesh()
        subj_templates = {}
        for s in range(1, subjects + 1):
            gender = _gender(s)
            rng = np.random.default_rng([seed, 303, s])
            betas = np.clip(rng.normal(0, 1.0, 10), -2.5, 2.5)
            folder = out / "tools/subject_meshes" / gender
            tmpl = {}
            for side, suffix in (("right", "rhand"), ("left", "lhand")):
                tmpl[side] = kits[side].template_for(betas)
                write_ply(folder / f"s{s}_{suffix}.ply", tmpl[side], kits[side].faces)
            scale = 1.0 + 0.04 * float(rng.standard_normal())
            write_ply(folder / f"s{s}.ply", bv * scale, bf)
            subj_templates[s] = tmpl
        total = len(specs)
        for i, spec in enumerate(specs):
            seq = _make_sequence(spec, kits, subj_templates[spec.subject], seed, mesh_cache)
            path = out / "grab" / spec.sbj / f"{spec.name}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_npz(path, seq.data)
            info = dict(seq.info)
            info.update(path=str(path.relative_to(out)), object=spec.obj, intent=spec.intent,
                        subject=spec.sbj, gender=spec.gender, split=O.split_of(spec.obj))
            seq_infos.append(info)
            del seq
            if progress is not None:
                progress(i + 1, total)

    # a rewritten folder keeps only this run's sequences
    written = {out / s["path"] for s in seq_infos}
    for stale in existing:
        if stale not in written:
            stale.unlink()
    for folder in (out / "grab").iterdir():
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()

    splits = {k: [s["name"] for s in seq_infos if s["split"] == k] for k in ("train", "val", "test")}
    n_bytes = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {
        "root": str(out),
        "seed": seed,
        "full_size": full_size,
        "n_subjects": subjects,
        "n_sequences": len(seq_infos),
        "n_frames": int(sum(s["frames"] for s in seq_infos)),
        "bytes": int(n_bytes),
        "mano_dir": str(mano_dir),
        "sequences": seq_infos,
        "objects": objects_used,
        "splits": splits,
        "subjects": {f"s{s}": _gender(s) for s in range(1, subjects + 1)},
    }
