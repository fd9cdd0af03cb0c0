"""The motion of one synthetic GRAB sequence (:mod:`hoidata.synth.grab` writes it), deterministic
per seed, vectorised over frames, 120 fps:

* the object rests on the table (its lowest vertex on the top, seeded yaw and place);
* one active hand (the left in every 4th sequence, else the right) starts with its nearest
  vertex >= 32 cm from the object, approaches on a min-jerk path (arcing up), opens to a
  pre-shape, moves in and closes its fingers (``grasp_pose_coefficients``);
* the grasp is searched, once per sequence, against 20k surface samples of the posed object
  (KD-trees): the hand's palm centre (or, for low objects approached from above, the point
  between thumb and fingertips) is aimed at a grasp site and moved along the approach
  direction to exact first contact, where its nearest vertex is 2 mm from the samples; the
  fingers then close until the middle/distal phalanges of two digits reach the surface
  without any vertex going > 2 mm into the object or under the table, and each digit closes
  on until its pad is 1 mm into the surface (or would go deeper than 2 mm). The best of a few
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

The phases are data (:data:`PHASES`); each step below takes the sequence's :class:`Scene`
(spec, random stream, phases, table and object at rest) and draws from its stream in a fixed
order, so the same seed gives the same floats. Metres, frames at 120 fps, rotations in the
column convention (``world = R @ local + P``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from . import objects as O
from .grasp import N_COMPS, Grasp, HandFrame, HandKit, Ray, find_grasp, hand_rotation
from .hand_model import pca_row_norms
from .motion import START_DISTANCE, keyframes, minjerk, ramp, rz, slerp, smooth_noise, unit

#: Intents whose keyframes bring the object to the head / tilt it (the others: see object_motion).
_TO_HEAD = {"drink", "eat", "see", "takepicture", "call", "brush", "wear", "play", "toast", "peel"}
_POUR = {"pour", "shake", "cook", "chop", "squeeze", "use", "stamp", "staple", "screw", "on", "set",
         "fly", "browse", "clean"}


@dataclass
class Spec:
    """What the schedule fixes for one sequence."""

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


# =========================================================================== phases

#: A sequence's phases in time order: (name, share of the frames, fewest, most frames).
#: ``manip`` (no share) takes the frames the others leave; where the others' shares add up
#: to more than 75 % of the sequence, they are scaled down to 75 %.
PHASES = (("idle", 0.04, 8, 60), ("approach", 0.16, 30, 150), ("close", 0.08, 16, 60),
          ("hold", 0.05, 8, 40), ("lift", 0.10, 24, 120), ("manip", None, 0, 0),
          ("place", 0.10, 24, 120), ("release", 0.06, 12, 60), ("retreat", 0.10, 24, 150))


def phases(T: int) -> tuple[dict[str, int], dict[str, int]]:
    """Length (frames) and first frame of each phase of :data:`PHASES` in a T-frame sequence."""
    base = {name: np.clip(share * T, lo, hi) for name, share, lo, hi in PHASES if share is not None}
    total = sum(base.values())
    if total > 0.75 * T:
        base = {k: v * 0.75 * T / total for k, v in base.items()}
    n = {k: max(2, int(round(v))) for k, v in base.items()}
    n["manip"] = T - sum(n.values())  # >= 4 for the >= 120 frames write_grab_root allows
    at, a = {}, 0
    for name, *_ in PHASES:
        at[name] = a
        a += n[name]
    return n, at


# =========================================================================== one sequence


class ObjectMesh(NamedTuple):
    """An object in its local frame (m): vertices (V, 3), surface samples (S, 3) and their
    outward unit normals (S, 3), bounding radius about the bounding-box centre."""

    vertices: np.ndarray
    samples: np.ndarray
    normals: np.ndarray
    radius: float


class Track(NamedTuple):
    """A hand's motion: rotation R (T, 3, 3) and placement P (T, 3) of its local frame
    (``world = R v_local + P``), PCA pose (T, 24)."""

    R: np.ndarray
    P: np.ndarray
    pose: np.ndarray


@dataclass
class Scene:
    """One sequence's setting: its spec and random stream, frames, phases, table and object at rest."""

    spec: Spec
    rng: np.random.Generator
    t: np.ndarray            # (T,) frame numbers, float
    n: dict[str, int]        # phase -> length (frames)
    at: dict[str, int]       # phase -> first frame
    sgn: float               # the active hand's side of the body: +1 (right, +x) or -1
    table_z: float           # table top (m)
    R0: np.ndarray           # (3, 3) object rotation at rest (column convention)
    t0: np.ndarray           # (3,) object translation at rest
    mesh: ObjectMesh         # the object in its local frame
    samples_w: np.ndarray    # (S, 3) surface samples at rest, world
    normals_w: np.ndarray    # (S, 3) their outward normals
    site_w: np.ndarray       # (3,) grasp site of :func:`objects.grasp_hint`, world
    mode: str                # its approach mode


@dataclass
class Touch:
    """The other hand's hold in a bimanual sequence: frames [start, end) attached, ``transition``
    frames to get there and back; hand rotation / placement in the object frame, the closure
    the whole hand closed to and the PCA coefficients of the hold (its digits pressed on)."""

    start: int
    end: int
    transition: int
    R: np.ndarray
    P: np.ndarray
    closure_index: int
    coeffs: np.ndarray


_UP = np.array([0.0, 0.0, 1.0])
#: GRAB's smooth noise wraps around the sequence ends.
noise = functools.partial(smooth_noise, edges="wrap")


def make_scene(spec: Spec, seed: int, mesh: ObjectMesh) -> Scene:
    """The table height and the object's resting pose (lowest vertex on the table, seeded yaw and place)."""
    rng = np.random.default_rng([int(seed), 202, spec.index])
    n, at = phases(spec.frames)
    site_l, mode = O.grasp_hint(spec.obj)
    table_z = float(rng.uniform(0.72, 0.78))
    R0 = rz(float(rng.uniform(-math.pi, math.pi)))
    zmin_l = float((mesh.vertices @ R0.T)[:, 2].min())
    t0 = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.22, -0.12), table_z - zmin_l])
    return Scene(spec=spec, rng=rng, t=np.arange(spec.frames, dtype=np.float64), n=n, at=at,
                 sgn=1.0 if spec.hand == "right" else -1.0, table_z=table_z, R0=R0, t0=t0, mesh=mesh,
                 samples_w=mesh.samples @ R0.T + t0, normals_w=mesh.normals @ R0.T, site_w=R0 @ site_l + t0,
                 mode=mode)


def search_grasp(sc: Scene, hf: HandFrame) -> Grasp:
    """The active hand's grasp of the object at rest: up to 6 seeded rounds of approach
    directions (objects marked "top" also try a side grasp), the best :attr:`Grasp.score` kept."""
    rng, sgn, mverts = sc.rng, sc.sgn, sc.mesh.vertices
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


def object_motion(sc: Scene) -> tuple[np.ndarray, np.ndarray]:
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
    noise_r = noise(rng, T, 3, 0.03, 12) * env[:, None]
    noise_p = noise(rng, T, 3, 0.004, 12) * env[:, None]
    Rd = np.einsum("nij,njk->nik", Rotation.from_rotvec(noise_r).as_matrix(), Rd)
    return Rd, od + noise_p


def active_hand(sc: Scene, hf: HandFrame, grasp: Grasp, Rd: np.ndarray, od: np.ndarray
                 ) -> tuple[Track, float]:
    """The active hand's track (idle, min-jerk approach arcing up, close in, attached to the
    object, release, retreat; fingers relaxed -> pre-shape -> grasp -> open) and its nearest
    vertex's distance to the object at frame 0."""
    rng, sgn, n, at, t, T = sc.rng, sc.sgn, sc.n, sc.at, sc.t, len(sc.t)
    t0, table_z = sc.t0, sc.table_z
    Rg, Pg, d = grasp.R, grasp.P, grasp.d
    hold, release, retreat = at["hold"], at["release"], at["retreat"]
    R_h = np.empty((T, 3, 3))
    P_h = np.empty((T, 3))
    # from the hold on, the hand moves with the object
    R_h[hold:] = np.einsum("nij,jk->nik", Rd[hold:], Rg)
    P_h[hold:] = np.einsum("nij,j->ni", Rd[hold:], Pg - t0) + t0 + od[hold:]
    # start pose: back along the approach, to the side, a little higher, more relaxed rotation
    R_start = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ Rg
    back = -d.copy()
    back[2] = max(back[2], 0.0)
    back = unit(back + np.array([sgn * 0.4, -0.4, 0.0]))
    P_start = Pg + back * 0.40 + _UP * rng.uniform(0.03, 0.10)
    closure0 = hf.coeffs[hf.index(0.1)]  # slightly relaxed open hand
    obj_tree = cKDTree(sc.mesh.vertices @ sc.R0.T + t0)
    for _ in range(4):  # above the table and START_DISTANCE from the object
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
    ib = slice(at["close"], hold)
    s_in = minjerk((t[ib] - at["close"]) / (0.7 * n["close"]))
    P_h[ib] = P_pre + s_in[:, None] * (Pg - P_pre)
    R_h[ib] = Rg
    # release (open, back off along the rotated approach direction) then retreat
    P_rel = P_h[release] - (Rd[release] @ d) * 0.05 + _UP * 0.01
    ic = slice(release, retreat)
    s_out = minjerk((t[ic] - release - 0.3 * n["release"]) / (0.7 * n["release"]))
    P_h[ic] = P_h[release] + s_out[:, None] * (P_rel - P_h[release])
    R_h[ic] = R_h[release]
    R_end = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ R_h[release]
    P_end = P_start + rng.normal(0, 0.03, 3)
    v_end = hf.verts[grasp.preshape] @ R_end.T + P_end
    P_end[2] += max(0.0, table_z + 0.05 - float(v_end[:, 2].min()))
    idd = slice(retreat, T)
    s_ret = minjerk((t[idd] - retreat) / n["retreat"])
    P_h[idd] = P_rel + s_ret[:, None] * (P_end - P_rel) + _UP * (0.05 * np.sin(math.pi * s_ret))[:, None]
    R_h[idd] = slerp(R_h[release], R_end, s_ret)
    # free-motion noise (zero near the object)
    approach, close = at["approach"], at["close"]
    env_h = np.clip(ramp(t, close - 0.3 * n["approach"], close - 0.6 * n["approach"])
                    + ramp(t, retreat, retreat + 0.5 * n["retreat"]), 0, 1) * ramp(t, 0, approach)
    P_h += noise(rng, T, 3, 0.006, 15) * env_h[:, None]
    R_h = np.einsum("nij,njk->nik", Rotation.from_rotvec(noise(rng, T, 3, 0.03, 15) * env_h[:, None]).as_matrix(), R_h)
    # fingers: relaxed -> open pre-shape -> grasp -> open
    c_open = hf.coeffs[grasp.preshape]
    pose = np.empty((T, N_COMPS))
    pose[:] = closure0 + s_app[:, None] * (c_open - closure0)
    s_close = minjerk((t - close - 0.3 * n["close"]) / (0.7 * n["close"]))
    pose = pose + s_close[:, None] * (grasp.coeffs - pose)
    s_open = minjerk((t - release) / (0.6 * n["release"]))
    pose = pose + s_open[:, None] * (c_open - pose)
    finger_env = np.clip(ramp(t, close - 0.2 * n["approach"], close - 0.5 * n["approach"])
                         + ramp(t, retreat, retreat + 0.3 * n["retreat"]), 0, 1) * ramp(t, 0, approach)
    # (in radians along each row, then in the file's units)
    pose[:, :8] += noise(rng, T, 8, 0.04, 10) * finger_env[:, None] * np.linspace(1, 0.3, 8) / pca_row_norms()[:8]
    return Track(R_h, P_h, pose), gap0


def resting_hand(sc: Scene, of: HandFrame) -> Track:
    """The other hand resting palm-down on the other side, clear of the object (its size
    counted) and above the table, with smooth noise."""
    rng, sgn, T = sc.rng, sc.sgn, len(sc.t)
    R_idle = hand_rotation(of, np.array([0.0, 0.0, -1.0]), np.array([sgn * 0.3, 1.0, 0.0]))
    lateral = 0.30 + sc.mesh.radius + rng.uniform(0.0, 0.08) + (0.15 if sc.spec.intent in ("pass", "offhand") else 0.0)
    P_idle = np.array([sc.t0[0] - sgn * lateral, rng.uniform(-0.42, -0.36), 0.0]) - R_idle @ of.palm_centre
    idle_low = float((of.verts[of.index(0.15)] @ R_idle.T)[:, 2].min())
    P_idle[2] = sc.table_z + 0.035 - idle_low
    R2 = np.broadcast_to(R_idle, (T, 3, 3)).copy()
    P2 = P_idle + noise(rng, T, 3, 0.004, 25)
    R2 = np.einsum("nij,njk->nik", Rotation.from_rotvec(noise(rng, T, 3, 0.02, 25)).as_matrix(), R2)
    pose2 = np.broadcast_to(of.coeffs[of.index(0.15)], (T, N_COMPS)).copy()
    pose2[:, :6] += noise(rng, T, 6, 0.03, 20) / pca_row_norms()[:6]
    return Track(R2, P2, pose2)


def holding_hand(sc: Scene, of: HandFrame, rest: Track, touch: Touch, R_o: np.ndarray, t_o: np.ndarray) -> Track:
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
    pose2 = rest.pose + w[:, None] * (touch.coeffs - rest.pose)
    # keep the transitions above the table (the attached stretch is checked in touch)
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
    return Track(R2, P2, pose2)


class Hand(NamedTuple):
    """A hand in a sequence: its side's kit, the subject's hand in its local frame, its track."""

    kit: HandKit
    frame: HandFrame
    track: Track


def other_hand_grasp(sc: Scene, of: HandFrame, active: Hand, R_o: np.ndarray, t_o: np.ndarray) -> Touch | None:
    """The other hand's grasp (hand frame ``of``) for a stretch of the manipulation phase, in
    the object frame, clear of the ``active`` hand and above the table; None when none is found
    or the phase is too short."""
    rng, manip, place = sc.rng, sc.at["manip"], sc.at["place"]
    samples, normals = sc.mesh.samples, sc.mesh.normals
    tr = max(4, min(60, int(round(0.15 * (place - manip)))))
    te = place - tr - 2
    tb = te - max(8, min(360, int(round(0.35 * (place - manip)))))
    if tb - tr < manip:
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
    u_act = unit(act_local.mean(0) - ctr)
    up_l = Ro.T @ _UP
    found = None
    for attempt in range(16):
        if attempt < 6:
            # from the other hand's side of the body (world), then into the object frame
            az = rng.uniform(-0.6, 0.6)
            d_l = Ro.T @ unit(np.array([sc.sgn * math.cos(az), math.sin(az), rng.uniform(-0.3, 0.1)]))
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
            local = g.local @ g.R.T + g.P
            zmin = float((np.einsum("vj,nij->nvi", local, R_o[fr])[:, :, 2].min(axis=1) + t_o[fr, 2]).min())
            if zmin < sc.table_z + 0.01:
                continue
            if found is None or g.n_close > found.n_close:
                found = g
            if g.n_close >= 12:
                break
    if found is None:
        return None
    return Touch(tb, te, tr, found.R, found.P, found.closure_index, found.coeffs)
