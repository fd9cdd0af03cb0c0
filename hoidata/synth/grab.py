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
import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from . import objects as O
from .files import write_npz, write_ply
from .grasp import (CONTACT_RADIUS, N_COMPS, Grasp, HandFrame, HandKit, Ray, find_grasp,
                    hand_rotation)
from .hand_model import build_hand_arrays
from .mano_file import write_mano_pkl
from .motion import keyframes, minjerk, ramp, rz, slerp, smooth_noise, unit

__all__ = ["write_grab_root", "write_ply", "write_npz", "INTENTS", "RIGHT_LABELS", "LEFT_LABELS",
           "N_BODY_VERTS", "FPS", "PHASES"]

FPS = 120.0
N_BODY_VERTS = 10475
RIGHT_LABELS = (22,) + tuple(range(41, 56))
LEFT_LABELS = (21,) + tuple(range(26, 41))
START_DISTANCE = 0.32    # active hand's nearest vertex to the object at frame 0 (>= 0.30)
N_SURFACE_SAMPLES = 20000
#: Written at the root: a folder holding it may be rewritten (stale sequences are removed).
MARKER = "hoi-synth-grab.txt"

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


# =========================================================================== phases

#: A sequence's phases in time order: (name, share of the frames, fewest, most frames).
#: ``manip`` (no share) takes the frames the others leave; where the others' shares add up
#: to more than 75 % of the sequence, they are scaled down to 75 %.
PHASES = (("idle", 0.04, 8, 60), ("approach", 0.16, 30, 150), ("close", 0.08, 16, 60),
          ("hold", 0.05, 8, 40), ("lift", 0.10, 24, 120), ("manip", None, 0, 0),
          ("place", 0.10, 24, 120), ("release", 0.06, 12, 60), ("retreat", 0.10, 24, 150))


def _phases(T: int) -> tuple[dict[str, int], dict[str, int]]:
    """Length (frames) and first frame of each phase of :data:`PHASES` in a T-frame sequence."""
    base = {name: np.clip(share * T, lo, hi) for name, share, lo, hi in PHASES if share is not None}
    total = sum(base.values())
    if total > 0.75 * T:
        base = {k: v * 0.75 * T / total for k, v in base.items()}
    n = {k: max(2, int(round(v))) for k, v in base.items()}
    n["manip"] = T - sum(n.values())
    if n["manip"] < 4:
        raise ValueError(f"a sequence needs more frames than {T}")
    at, a = {}, 0
    for name, *_ in PHASES:
        at[name] = a
        a += n[name]
    return n, at


# =========================================================================== one sequence


class _Track(NamedTuple):
    """A hand's motion: rotation R (T, 3, 3) and placement P (T, 3) of its local frame
    (``world = R v_local + P``), PCA pose (T, 24)."""

    R: np.ndarray
    P: np.ndarray
    pose: np.ndarray


@dataclass
class _Scene:
    """One sequence's setting: its spec and random stream, frames, phases, table and object at rest."""

    spec: _Spec
    rng: np.random.Generator
    t: np.ndarray            # (T,) frame numbers, float
    n: dict[str, int]        # phase -> length (frames)
    at: dict[str, int]       # phase -> first frame
    sgn: float               # the active hand's side of the body: +1 (right, +x) or -1
    table_z: float           # table top (m)
    R0: np.ndarray           # (3, 3) object rotation at rest (column convention)
    t0: np.ndarray           # (3,) object translation at rest
    mesh: tuple              # object frame: vertices, faces, surface samples, their normals, radius
    samples_w: np.ndarray    # (S, 3) surface samples at rest, world
    normals_w: np.ndarray    # (S, 3) their outward normals
    site_w: np.ndarray       # (3,) grasp site of :func:`objects.grasp_hint`, world
    mode: str                # its approach mode


@dataclass
class _Touch:
    """The other hand's hold in a bimanual sequence: frames [start, end) attached, ``transition``
    frames to get there and back; hand rotation / placement in the object frame, closure index."""

    start: int
    end: int
    transition: int
    R: np.ndarray
    P: np.ndarray
    closure_index: int


@dataclass
class _Sequence:
    data: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)


_UP = np.array([0.0, 0.0, 1.0])
#: GRAB's smooth noise wraps around the sequence ends.
_noise = functools.partial(smooth_noise, edges="wrap")


def _make_sequence(spec: _Spec, kits: dict[str, HandKit], subj: dict, seed: int, mesh_cache: dict) -> _Sequence:
    """One sequence's GRAB dict (``data``) and what the generator knows about it (``info``)."""
    sc = _scene(spec, seed, mesh_cache)
    side = spec.hand
    other = "left" if side == "right" else "right"
    hf = kits[side].frame(spec.sbj, subj[side])
    grasp = _search_grasp(sc, hf)
    Rd, od = _object_motion(sc)
    # object pose (column convention): R_o = Rd R0, t_o = t0 + od
    R_o = np.einsum("nij,jk->nik", Rd, sc.R0)
    t_o = sc.t0 + od
    active, gap0 = _active_hand(sc, hf, grasp, Rd, od)
    of = kits[other].frame(spec.sbj, subj[other])
    passive = _resting_hand(sc, of)
    touch = None
    if spec.bimanual:
        touch = _touch(sc, of, _Hand(kits[side], hf, active), R_o, t_o)
        if touch is not None:
            passive = _hold(sc, of, passive, touch, R_o, t_o)
    hands = {side: active, other: passive}
    contact_obj, present = _contacts(kits, subj, spec, hands, R_o, t_o, sc.mesh[0])
    data = _pack(sc, kits, subj, hands, R_o, t_o, contact_obj, present)
    info = {
        "name": f"{spec.sbj}/{spec.name}", "hand": side, "bimanual": touch is not None,
        "frames": spec.frames, "grasp": [int(sc.at["hold"]), int(sc.at["release"])], "start_gap": float(gap0),
        "touch": [int(touch.start), int(touch.end)] if touch is not None else None,
        "touch_window": ([int(touch.start - touch.transition), int(touch.end + touch.transition)]
                         if touch is not None else None),
        "closure": float(hf.closures[grasp.closure_index]), "gap": float(grasp.gap), "mode": grasp.mode,
        "table_z": sc.table_z,
    }
    return _Sequence(data, info)


def _scene(spec: _Spec, seed: int, mesh_cache: dict) -> _Scene:
    """The table height and the object's resting pose (lowest vertex on the table, seeded yaw and place)."""
    rng = np.random.default_rng([int(seed), 202, spec.index])
    T = spec.frames
    n, at = _phases(T)
    mverts, _, samples, normals, _ = mesh = mesh_cache[spec.obj]
    site_l, mode = O.grasp_hint(spec.obj)
    table_z = float(rng.uniform(0.72, 0.78))
    R0 = rz(float(rng.uniform(-math.pi, math.pi)))
    zmin_l = float((mverts @ R0.T)[:, 2].min())
    t0 = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.22, -0.12), table_z - zmin_l])
    return _Scene(spec, rng, np.arange(T, dtype=np.float64), n, at, 1.0 if spec.hand == "right" else -1.0,
                  table_z, R0, t0, mesh, samples @ R0.T + t0, normals @ R0.T, R0 @ site_l + t0, mode)


def _search_grasp(sc: _Scene, hf: HandFrame) -> Grasp:
    """The active hand's grasp of the object at rest: up to 6 seeded rounds of approach
    directions (objects marked "top" also try a side grasp), the best :attr:`Grasp.score` kept."""
    rng, sgn, mverts = sc.rng, sc.sgn, sc.mesh[0]
    tree = cKDTree(sc.samples_w)
    grasp = None
    modes = (sc.mode,) if sc.mode == "side" else ("top", "side")
    for attempt in range(6):
        for mode_k in modes:
            if mode_k == "side":
                alpha = math.radians(rng.uniform(25, 80))
                d = unit(np.array([-sgn * math.sin(alpha), math.cos(alpha), rng.uniform(-0.15, 0.05)]))
                f = unit(np.cross(_UP, d))
                R = hand_rotation(hf, d, f)
                if (R @ hf.thumb_dir)[2] < 0:
                    R = hand_rotation(hf, d, -f)
                R = Rotation.from_rotvec(d * math.radians(rng.uniform(-20, 20))).as_matrix() @ R
            else:
                d = unit(np.array([-sgn * rng.uniform(0.0, 0.25), rng.uniform(0.0, 0.3), -1.0]))
                ext = mverts.max(0) - mverts.min(0)
                long_axis = sc.R0 @ (np.array([1.0, 0, 0]) if ext[0] >= ext[1] else np.array([0, 1.0, 0]))
                if abs(ext[0] - ext[1]) < 0.2 * max(ext[0], ext[1]):
                    a = rng.uniform(0, math.pi)
                    long_axis = np.array([math.cos(a), math.sin(a), 0.0])
                f = unit(np.cross(_UP, long_axis))
                if f[1] < 0:
                    f = -f
                R = hand_rotation(hf, d, f)
            g = find_grasp(hf, tree, sc.normals_w, Ray(sc.samples_w, d), sc.site_w, R, sc.table_z,
                           anchors=("palm",) if mode_k == "side" else ("palm", "pinch"),
                           lift_for_table=mode_k == "side")
            if g is not None and (grasp is None or g.score > grasp.score):
                grasp = g
                grasp.mode = mode_k
            if grasp is not None and grasp.score[:2] == (True, True):
                break
        if grasp is not None and grasp.ok:
            break
    if grasp is None:  # pragma: no cover - every object has a reachable surface
        raise RuntimeError(f"no grasp found for {sc.spec.obj}")
    return grasp


def _object_motion(sc: _Scene) -> tuple[np.ndarray, np.ndarray]:
    """The object's motion from rest, ``x -> Rd (x - t0) + t0 + od`` (Rd (T, 3, 3), od (T, 3)),
    also applied to the attached hand: lift, intent keyframes, put down, smooth noise in between."""
    rng, sgn, n, at, T = sc.rng, sc.sgn, sc.n, sc.at, len(sc.t)
    intent = sc.spec.intent
    lift = np.array([sgn * rng.uniform(0.0, 0.06), -rng.uniform(0.03, 0.08), rng.uniform(0.12, 0.22)])
    times = [at["lift"], at["manip"]]
    rots = [np.eye(3), Rotation.from_rotvec(rng.normal(0, 0.08, 3)).as_matrix()]
    offs = [np.zeros(3), lift]
    n_key = max(2, int(round(n["manip"] / 80)))
    key_t = np.linspace(at["manip"], at["place"], n_key + 1)[1:].round().astype(int)
    for j, kt in enumerate(key_t):
        jitter = rng.normal(0, 0.025, 3)
        if intent in _TO_HEAD and j % 2 == 0:
            off = np.array([-sgn * 0.04, -0.22, 0.38]) + jitter
            rv = np.array([-rng.uniform(0.5, 1.1), 0.0, 0.0]) + rng.normal(0, 0.1, 3)
        elif intent in _POUR and j % 2 == 0:
            off = lift + np.array([-sgn * 0.05, 0.05, 0.05]) + jitter
            rv = np.array([0.0, sgn * rng.uniform(0.6, 1.3), 0.0]) + rng.normal(0, 0.1, 3)
        elif intent in ("pass", "offhand"):
            off = lift + np.array([-sgn * rng.uniform(0.10, 0.18), 0.0, 0.02]) + jitter
            rv = np.array([0.0, 0.0, -sgn * rng.uniform(0.2, 0.6)]) + rng.normal(0, 0.1, 3)
        elif intent == "inspect":
            off = lift + np.array([0.0, -0.08, 0.08]) + jitter
            rv = unit(rng.normal(size=3)) * rng.uniform(0.6, 1.4)
        else:
            off = lift + jitter
            rv = rng.normal(0, 0.3, 3)
        times.append(int(kt))
        rots.append(Rotation.from_rotvec(rv).as_matrix())
        offs.append(off)
    # put down: rotation about the vertical only, so the object rests on the table again
    place_yaw = float(rng.uniform(-0.5, 0.5))
    place_off = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), 0.0])
    times.append(at["release"])
    rots.append(rz(place_yaw))
    offs.append(place_off)
    Rd, od = keyframes(T, times, rots, offs)
    # smooth manipulation noise, zero while the object rests on the table
    env = (ramp(sc.t, at["lift"], at["lift"] + 0.5 * n["lift"])
           * ramp(sc.t, at["release"], at["release"] - 0.5 * n["place"]))
    noise_r = _noise(rng, T, 3, 0.03, 12) * env[:, None]
    noise_p = _noise(rng, T, 3, 0.004, 12) * env[:, None]
    Rd = np.einsum("nij,njk->nik", Rotation.from_rotvec(noise_r).as_matrix(), Rd)
    return Rd, od + noise_p


def _active_hand(sc: _Scene, hf: HandFrame, grasp: Grasp, Rd: np.ndarray, od: np.ndarray
                 ) -> tuple[_Track, float]:
    """The active hand's track (idle, min-jerk approach arcing up, close in, attached to the
    object, release, retreat; fingers relaxed -> pre-shape -> grasp -> open) and its nearest
    vertex's distance to the object at frame 0."""
    rng, sgn, n, at, t, T = sc.rng, sc.sgn, sc.n, sc.at, sc.t, len(sc.t)
    t0, table_z = sc.t0, sc.table_z
    Rg, Pg, d = grasp.R, grasp.P, grasp.d
    a2 = at["hold"]
    R_h = np.empty((T, 3, 3))
    P_h = np.empty((T, 3))
    R_h[a2:] = np.einsum("nij,jk->nik", Rd[a2:], Rg)
    P_h[a2:] = np.einsum("nij,j->ni", Rd[a2:], Pg - t0) + t0 + od[a2:]
    # start pose: back along the approach, to the side, a little higher, more relaxed rotation
    R_start = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ Rg
    back = -d.copy()
    back[2] = max(back[2], 0.0)
    back = unit(back + np.array([sgn * 0.4, -0.4, 0.0]))
    P_start = Pg + back * 0.40 + _UP * rng.uniform(0.03, 0.10)
    closure0 = hf.coeffs[hf.index(0.1)]  # slightly relaxed open hand
    obj_tree = cKDTree(sc.mesh[0] @ sc.R0.T + t0)
    for _ in range(4):
        v0 = hf.verts[hf.index(0.1)] @ R_start.T + P_start
        P_start[2] += max(0.0, table_z + 0.05 - float(v0[:, 2].min()))
        v0 = hf.verts[hf.index(0.1)] @ R_start.T + P_start
        gap0 = float(obj_tree.query(v0, k=1)[0].min())
        if gap0 >= START_DISTANCE:
            break
        P_start = P_start + back * (START_DISTANCE - gap0 + 0.01)
    P_pre = Pg - d * 0.06 + _UP * 0.015
    # idle then approach (start -> pre-grasp, arcing up), then close in (pre -> grasp)
    s_app = minjerk((t - at["approach"]) / n["approach"])
    ia = slice(0, at["close"])
    P_h[ia] = (P_start + s_app[ia, None] * (P_pre - P_start)
               + _UP * (0.06 * np.sin(math.pi * s_app[ia]))[:, None])
    R_h[ia] = slerp(R_start, Rg, s_app[ia])
    ib = slice(at["close"], a2)
    s_in = minjerk((t[ib] - at["close"]) / (0.7 * n["close"]))
    P_h[ib] = P_pre + s_in[:, None] * (Pg - P_pre)
    R_h[ib] = Rg
    # release (open, back off along the rotated approach direction) then retreat
    a6, a7 = at["release"], at["retreat"]
    d_end = Rd[a6] @ d
    P_rel = P_h[a6] - d_end * 0.05 + _UP * 0.01
    ic = slice(a6, a7)
    s_out = minjerk((t[ic] - a6 - 0.3 * n["release"]) / (0.7 * n["release"]))
    P_h[ic] = P_h[a6] + s_out[:, None] * (P_rel - P_h[a6])
    R_h[ic] = R_h[a6]
    R_end = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ R_h[a6]
    P_end = P_start + rng.normal(0, 0.03, 3)
    v_end = hf.verts[grasp.preshape] @ R_end.T + P_end
    P_end[2] += max(0.0, table_z + 0.05 - float(v_end[:, 2].min()))
    idd = slice(a7, T)
    s_ret = minjerk((t[idd] - a7) / n["retreat"])
    P_h[idd] = P_rel + s_ret[:, None] * (P_end - P_rel) + _UP * (0.05 * np.sin(math.pi * s_ret))[:, None]
    R_h[idd] = slerp(R_h[a6], R_end, s_ret)
    # free-motion noise (zero near the object)
    a0, a1 = at["approach"], at["close"]
    env_h = np.clip(ramp(t, a1 - 0.3 * n["approach"], a1 - 0.6 * n["approach"])
                    + ramp(t, a7, a7 + 0.5 * n["retreat"]), 0, 1) * ramp(t, 0, a0)
    P_h += _noise(rng, T, 3, 0.006, 15) * env_h[:, None]
    R_h = np.einsum("nij,njk->nik", Rotation.from_rotvec(_noise(rng, T, 3, 0.03, 15) * env_h[:, None]).as_matrix(), R_h)
    # fingers: relaxed -> open pre-shape -> grasp -> open
    c_open = hf.coeffs[grasp.preshape]
    pose = np.empty((T, N_COMPS))
    pose[:] = closure0 + s_app[:, None] * (c_open - closure0)
    s_close = minjerk((t - a1 - 0.3 * n["close"]) / (0.7 * n["close"]))
    pose = pose + s_close[:, None] * (hf.coeffs[grasp.closure_index] - pose)
    s_open = minjerk((t - a6) / (0.6 * n["release"]))
    pose = pose + s_open[:, None] * (c_open - pose)
    finger_env = np.clip(ramp(t, a1 - 0.2 * n["approach"], a1 - 0.5 * n["approach"])
                         + ramp(t, a7, a7 + 0.3 * n["retreat"]), 0, 1) * ramp(t, 0, a0)
    pose[:, :8] += _noise(rng, T, 8, 0.04, 10) * finger_env[:, None] * np.linspace(1, 0.3, 8)
    return _Track(R_h, P_h, pose), gap0


def _resting_hand(sc: _Scene, of: HandFrame) -> _Track:
    """The other hand resting palm-down on the other side, clear of the object (its size
    counted) and above the table, with smooth noise."""
    rng, sgn, T = sc.rng, sc.sgn, len(sc.t)
    R_idle = hand_rotation(of, np.array([0.0, 0.0, -1.0]), np.array([sgn * 0.3, 1.0, 0.0]))
    lateral = 0.30 + sc.mesh[4] + rng.uniform(0.0, 0.08) + (0.15 if sc.spec.intent in ("pass", "offhand") else 0.0)
    P_idle = np.array([sc.t0[0] - sgn * lateral, rng.uniform(-0.42, -0.36), 0.0]) - R_idle @ of.palm_centre
    idle_low = float((of.verts[of.index(0.15)] @ R_idle.T)[:, 2].min())
    P_idle[2] = sc.table_z + 0.035 - idle_low
    R2 = np.broadcast_to(R_idle, (T, 3, 3)).copy()
    P2 = P_idle + _noise(rng, T, 3, 0.004, 25)
    R2 = np.einsum("nij,njk->nik", Rotation.from_rotvec(_noise(rng, T, 3, 0.02, 25)).as_matrix(), R2)
    pose2 = np.broadcast_to(of.coeffs[of.index(0.15)], (T, N_COMPS)).copy()
    pose2[:, :6] += _noise(rng, T, 6, 0.03, 20)
    return _Track(R2, P2, pose2)


def _hold(sc: _Scene, of: HandFrame, rest: _Track, touch: _Touch, R_o: np.ndarray, t_o: np.ndarray) -> _Track:
    """The other hand's track with its hold: from ``rest`` to the object (attached rigidly,
    fingers closed) and back, the transitions lifted above the table."""
    t, T, table_z = sc.t, len(sc.t), sc.table_z
    tb, te, tr = touch.start, touch.end, touch.transition
    # attached pose: world = R_o (R v + P) + t_o (R, P in the object frame)
    R_att = np.einsum("nij,jk->nik", R_o, touch.R)
    P_att = np.einsum("nij,j->ni", R_o, touch.P) + t_o
    w = np.clip(ramp(t, tb - tr, tb) * ramp(t, te + tr, te), 0, 1)
    R2 = rest.R.copy()
    m = w > 0
    if m.any():
        R2[m] = slerp(rest.R[m], R_att[m], w[m])
    P2 = rest.P + w[:, None] * (P_att - rest.P)
    pose2 = rest.pose + w[:, None] * (of.coeffs[touch.closure_index] - rest.pose)
    # keep the transitions above the table (the attached stretch is checked in _touch)
    moving = np.flatnonzero((w > 0) & (w < 1))
    if len(moving):
        ci_t = np.rint(np.interp(w[moving], [0, 1], [of.index(0.15), touch.closure_index])).astype(int)
        low = np.einsum("nvj,nij->nvi", of.verts[ci_t], R2[moving])[:, :, 2].min(axis=1)
        for _ in range(4):
            deficit = np.zeros(T)
            deficit[moving] = np.maximum(0.0, table_z + 0.01 - (low + P2[moving, 2]))
            if deficit.max() <= 0:
                break
            env = gaussian_filter1d(maximum_filter1d(deficit, size=21), 4.0)
            P2[:, 2] += env * (1.0 - w)  # fades out where the hand is attached
    return _Track(R2, P2, pose2)


@dataclass
class _Hand:
    """A hand in a sequence: its side's kit, the subject's hand in its local frame, its track."""

    kit: HandKit
    frame: HandFrame
    track: _Track


def _touch(sc: _Scene, of: HandFrame, active: _Hand, R_o: np.ndarray, t_o: np.ndarray) -> _Touch | None:
    """The other hand's grasp (hand frame ``of``) for a stretch of the manipulation phase, in
    the object frame, clear of the ``active`` hand and above the table; None when none is found
    or the phase is too short."""
    rng, a4, a5 = sc.rng, sc.at["manip"], sc.at["place"]
    samples, normals = sc.mesh[2], sc.mesh[3]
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
    # active hand vertices in the object frame (obstacle)
    hk, hf, (R_h, P_h, pose) = active.kit, active.frame, active.track
    act_world = hk.forward(Rotation.from_matrix(R_h[tm]).as_rotvec()[None], pose[tm][None],
                           hk.transl(R_h[tm], P_h[tm], hf.J0)[None], hf.template)[0]
    act_local = (act_world - to) @ Ro
    obstacles = cKDTree(act_local)
    sgn_other = -sc.sgn
    u_act = unit(act_local.mean(0) - ctr)
    up_l = Ro.T @ _UP
    found = None
    for attempt in range(16):
        if attempt < 6:
            # from the other hand's side of the body (world), then into the object frame
            az = rng.uniform(-0.6, 0.6)
            d_l = Ro.T @ unit(np.array([-sgn_other * math.cos(az), math.sin(az), rng.uniform(-0.3, 0.1)]))
        else:
            # any direction that comes at the object from away from the active hand, not from below
            d_l = unit(rng.normal(size=3))
            if d_l @ u_act < 0.2 or (Ro @ d_l)[2] > 0.1:
                continue
        ref = up_l if abs(up_l @ d_l) < 0.9 else Ro.T[:, 0]
        f_l = unit(np.cross(ref, d_l))
        Rl = hand_rotation(of, d_l, f_l)
        if (Rl @ of.thumb_dir) @ up_l < 0:
            Rl = hand_rotation(of, d_l, -f_l)
        g = find_grasp(of, tree, normals, Ray(samples, d_l), ctr + rng.normal(0, 0.01, 3), Rl, -np.inf,
                       preshapes=(0.0, 0.25), anchors=("palm", "pinch"), obstacles=obstacles)
        if g is not None and g.ok and g.n_close >= 3:
            # attached to the object over the stretch, the hand must stay above the table
            fr = np.linspace(tb - tr, te + tr, 9).round().astype(int)
            local = of.verts[g.closure_index] @ g.R.T + g.P
            zmin = float((np.einsum("vj,nij->nvi", local, R_o[fr])[:, :, 2].min(axis=1) + t_o[fr, 2]).min())
            if zmin < sc.table_z + 0.01:
                continue
            if found is None or g.n_close > found.n_close:
                found = g
            if g.n_close >= 12:
                break
    if found is None:
        return None
    return _Touch(tb, te, tr, found.R, found.P, found.closure_index)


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


def _pack(sc: _Scene, kits: dict[str, HandKit], subj: dict, hands: dict[str, _Track], R_o: np.ndarray,
          t_o: np.ndarray, contact_obj: np.ndarray, present: np.ndarray) -> dict:
    """The sequence's GRAB dict (module docstring): hand and body parameters, object and
    table poses, contact labels (``present`` (T, 56): the labels touching per frame)."""
    spec, rng, T, table_z = sc.spec, sc.rng, len(sc.t), sc.table_z
    gender = spec.gender
    sbj = spec.sbj
    contact_body = np.zeros((T, N_BODY_VERTS), np.int8)
    for lab in RIGHT_LABELS + LEFT_LABELS:
        rows = present[:, lab]
        if rows.any():
            contact_body[np.ix_(np.flatnonzero(rows), _body_block(lab))] = lab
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
    R_body = rz(math.pi) @ Rotation.from_rotvec([math.pi / 2, 0, 0]).as_matrix()
    # (only shapes matter for the body: a constant pose per sequence keeps the files small)
    body_go = np.tile(Rotation.from_matrix(R_body).as_rotvec(), (T, 1))
    body_tr = np.array([0.0, -0.62, 0.93]) + _noise(rng, T, 3, 0.01, 30)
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
        kits = {side: HandKit(side, mano_dir) for side in ("right", "left")}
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
