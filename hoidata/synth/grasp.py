"""The synthetic hand at a grasp: per-subject hand geometry and the grasp search of :mod:`hoidata.synth.grab`.

A :class:`HandKit` holds one side's MANO model (as :func:`hoidata.mano.load_mano` reads the
synthetic file), its PCA layer and the GRAB contact label of every vertex; :class:`HandFrame`
is a subject's hand in its local frame at a grid of closures. :func:`find_grasp` places a
hand along an approach direction at exact first contact with an object's surface samples
closes the fingers until two digits touch, then closes each digit on until its pad rests on
the surface (metres, column convention: ``world = R @ local + P``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..mano import TIP_VERTEX_IDS, ManoLayer, load_mano
from .hand_mesh import DIGITS
from .hand_model import digit_grasp_coefficients, grasp_pose_coefficients
from .motion import unit

N_COMPS = 24
CONTACT_RADIUS = 0.005   # object vertex labelled when a hand vertex is this close
GRASP_CLEARANCE = 0.002  # nearest hand vertex to the object surface at the grasp
#: How deep each digit's pad presses into the surface once the hand has closed: a pad resting
#: on a surface, as GRAB's fitted hands do, touches it over a patch, not at one vertex.
PRESS_DEPTH = 0.001
PRESS_LIMIT = 1.5  # the largest closure a pressing digit reaches


@dataclass
class HandFrame:
    """Per (side, subject) geometry of the hand in its local frame (MANO output, no global pose)."""

    template: np.ndarray     # (778, 3) float64 (float32 values), the subject's rest hand
    J0: np.ndarray           # (3,) wrist joint of the rest hand
    closures: np.ndarray     # (C,) grid of closures, 0 to PRESS_LIMIT
    coeffs: np.ndarray       # (C, 24) PCA coefficients of each closure
    verts: np.ndarray        # (C, 778, 3) local vertices at each closure
    palm_centre: np.ndarray  # (3,) local
    palm_normal: np.ndarray  # (3,) local, unit, pointing out of the palm
    finger_dir: np.ndarray   # (3,) local, unit, wrist -> middle fingertip, orthogonal to palm_normal
    thumb_dir: np.ndarray    # (3,) local, unit
    radius: float            # bounding radius about palm_centre (all closures)
    part: np.ndarray         # (778,) MANO joint owning each vertex
    pinch: np.ndarray        # (3,) local: between thumb and index/middle tips at closure 0.6
    digit: np.ndarray        # (778,) index in DIGITS of the digit owning each vertex, -1: palm
    distal: np.ndarray       # (778,) bool, the vertex belongs to a distal phalanx (its pad)

    def index(self, closure: float) -> int:
        """Index of the grid closure nearest to ``closure``."""
        return int(np.abs(self.closures - closure).argmin())


class HandKit:
    """A side's model (as the reader would load it), its layer and labels."""

    def __init__(self, side: str, mano_dir: Path):
        self.model = load_mano(mano_dir, side)
        self.layer = ManoLayer(self.model, use_pca=True, num_pca_comps=N_COMPS, flat_hand_mean=True)
        self.components = np.asarray(self.model.arrays["hands_components"], np.float64)[:N_COMPS]
        self.faces = self.model.faces
        part = np.asarray(self.model.arrays["weights"]).argmax(axis=1)  # MANO joint owning each vertex
        base = 40 if side == "right" else 25
        palm = 22 if side == "right" else 21
        self.vertex_label = np.where(part == 0, palm, base + part).astype(np.int8)
        self.part = part
        self.digit = np.full(len(part), -1)
        for di, dg in enumerate(DIGITS):
            self.digit[np.isin(part, dg.joints)] = di
        self.frames: dict[str, HandFrame] = {}

    def template_for(self, betas: np.ndarray) -> np.ndarray:
        a = self.model.arrays
        v = np.asarray(a["v_template"], np.float64) + np.asarray(a["shapedirs"], np.float64)[:, :, :10] @ betas
        return v.astype(np.float32).astype(np.float64)

    def forward(self, global_orient, hand_pose, transl, template) -> np.ndarray:
        v, _ = self.layer(global_orient, hand_pose, transl, v_template=template)
        return v.astype(np.float64)

    def frame(self, key: str, template: np.ndarray) -> HandFrame:
        if key in self.frames:
            return self.frames[key]
        # steps of 0.025: the whole hand closes to at most 1 (the power grasp), a digit
        # pressing on to PRESS_LIMIT
        closures = np.linspace(0.0, PRESS_LIMIT, int(round(PRESS_LIMIT / 0.025)) + 1)
        coeffs = np.stack([np.asarray(grasp_pose_coefficients(float(c), N_COMPS), np.float64) for c in closures])
        n = len(closures)
        verts, joints = self.layer(np.zeros((n, 3)), coeffs, np.zeros((n, 3)), v_template=template)
        verts = verts.astype(np.float64)
        J0 = joints[0, 0].astype(np.float64)
        tips = list(TIP_VERTEX_IDS)  # thumb, then the fingers
        fd = unit(verts[0, tips[1:]].mean(0) - J0)
        curl = verts[-1, tips[1:]].mean(0) - verts[0, tips[1:]].mean(0)
        pn = unit(curl - (curl @ fd) * fd)
        palm_ids = np.flatnonzero(self.part == 0)
        pc = verts[0, palm_ids].mean(0)
        # put the palm centre on the palm surface
        pc = pc + pn * max(0.0, float(((verts[0, palm_ids] - pc) @ pn).max()))
        k6 = int(np.abs(closures - 0.6).argmin())
        self.frames[key] = HandFrame(
            template=template, J0=J0, closures=closures, coeffs=coeffs, verts=verts, palm_centre=pc,
            palm_normal=pn, finger_dir=fd, thumb_dir=unit(verts[0, tips[0]] - J0),
            radius=float(np.linalg.norm(verts - pc, axis=2).max()), part=self.part,
            pinch=0.5 * (verts[k6, tips[0]] + verts[k6, tips[1:3]].mean(0)),
            digit=self.digit, distal=np.isin(self.part, [dg.joints[2] for dg in DIGITS]))
        return self.frames[key]

    def transl(self, R: np.ndarray, P: np.ndarray, J0: np.ndarray) -> np.ndarray:
        """MANO transl that puts local vertices v at ``R v + P``: transl = P + R J0 - J0."""
        return P + np.einsum("...ij,j->...i", R, J0) - J0


def hand_rotation(hf: HandFrame, d: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Rotation taking the palm normal to ``d`` and the finger direction to ``f`` (orthonormalised)."""
    d = unit(d)
    f = unit(f - (f @ d) * d)
    A = np.stack([hf.palm_normal, hf.finger_dir, np.cross(hf.palm_normal, hf.finger_dir)], axis=1)
    B = np.stack([d, f, np.cross(d, f)], axis=1)
    return B @ A.T



@dataclass
class Grasp:
    """A hand placement at an object found by :func:`find_grasp` (world = R v_local + P)."""

    R: np.ndarray        # (3,3) hand rotation (column convention)
    P: np.ndarray        # (3,) hand placement
    closure_index: int   # the closure the whole hand closed to (HandFrame grid index)
    d: np.ndarray        # approach direction (unit)
    gap: float           # nearest hand vertex to the surface samples
    n_close: int         # hand vertices within 5 mm of the surface
    ok: bool             # above the table and clear of the obstacles
    preshape: int        # closure index the fingers closed from
    score: tuple         # (ok, two digits wrap, n_close): larger is better
    digit_index: np.ndarray   # (5,) grid index each digit closed to (DIGITS order), >= closure_index
    coeffs: np.ndarray        # (24,) PCA coefficients of that pose
    local: np.ndarray         # (778, 3) the hand's local vertices at that pose
    mode: str = ""       # approach mode ("top" / "side") chosen by the caller


class Ray:
    """The object's surface samples seen along an approach direction ``d``: their coordinate
    along ``d`` and a 2-D KD-tree of their projection on the plane orthogonal to ``d``."""

    def __init__(self, samples: np.ndarray, d: np.ndarray):
        self.d = unit(np.asarray(d, float))
        a = np.array([1.0, 0, 0]) if abs(self.d[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = unit(a - (a @ self.d) * self.d)
        self.basis = np.stack([e1, np.cross(self.d, e1)], axis=1)  # (3, 2)
        self.along = samples @ self.d
        self.tree = cKDTree(samples @ self.basis)

    def first_contact(self, pts: np.ndarray) -> float:
        """Largest ``lam`` at which ``pts - lam d`` comes within ``GRASP_CLEARANCE`` (c) of a sample
        when moved from far behind (lam = +inf) along ``+d``; -inf if no point ever gets that close.

        Point i and sample j are c apart, first, at ``lam = pts_i.d - s_j.d + sqrt(c^2 - r_ij^2)``
        (r_ij: distance across ``d``).
        """
        clearance = GRASP_CLEARANCE
        pairs = cKDTree(pts @ self.basis).sparse_distance_matrix(self.tree, clearance, output_type="ndarray")
        if len(pairs) == 0:
            return -math.inf
        r = pairs["v"]
        lam = (pts @ self.d)[pairs["i"]] - self.along[pairs["j"]] + np.sqrt(np.maximum(clearance ** 2 - r * r, 0.0))
        return float(lam.max())


_DISTAL_PARTS = (2, 3, 5, 6, 8, 9, 11, 12, 14, 15)  # middle and distal phalanges (MANO joint ids)
MAX_PENETRATION = 0.002


def _pick(dist, n_digits, bad, zmin):
    """First step where two digits touch, else the last step before a penetration/table stop."""
    bad = bad.copy()
    bad[0] = False
    stop = np.flatnonzero(bad)
    last_ok = (int(stop[0]) - 1) if len(stop) else len(bad) - 1
    done = np.flatnonzero(n_digits[1:last_ok + 1] >= 2)
    k = int(done[0]) + 1 if len(done) else last_ok
    return k, int(n_digits[k]), float(zmin[k]), float(zmin[0]), dist[k]


def find_grasp(hf: HandFrame, tree: cKDTree, normals: np.ndarray, ray: Ray, site: np.ndarray,
                R: np.ndarray, table_z: float, *, preshapes=(0.0, 0.3), anchors=("palm",),
                lift_for_table: bool = False, obstacles: cKDTree | None = None) -> Grasp | None:
    """A grasp for the hand with rotation R moving along ``ray.d`` with an anchor point of the
    hand (``"palm"``: palm centre, power grasp; ``"pinch"``: between thumb and fingertips) on
    the line through ``site``.

    For each anchor and pre-shape closure: stop the hand at first contact (nearest vertex
    ``GRASP_CLEARANCE`` from the surface samples of ``tree``, outward ``normals``), then close
    the fingers until the middle/distal phalanges of two digits reach the surface, or until
    closing further would push a vertex deeper than ``MAX_PENETRATION`` into the object or
    under the table. The best grasp is feasible (above the table, clear of ``obstacles``),
    then wraps two digits, then has the most vertices within 5 mm of the surface. Each digit
    of the best then closes on by itself (:func:`_press`) until its pad is ``PRESS_DEPTH`` into
    the surface, so the grasp touches with fingertip pads, not with a vertex or two. With
    ``lift_for_table`` a placement that would go under the table is moved up and searched again.
    """
    d = ray.d
    up = np.array([0.0, 0.0, 1.0])
    best = None
    distal = np.isin(hf.part, _DISTAL_PARTS)
    centre = tree.data.mean(0)
    reach_r = float(np.linalg.norm(tree.data - centre, axis=1).max()) + 0.01

    def sweep(ks, P):
        """Per closure index in ``ks`` at placement (R, P): distances of all vertices to the
        samples (inf beyond 1 cm), digits touching, too deep or under the table, lowest z, and
        every vertex's signed distance (K, 778) (inf beyond 1 cm)."""
        later = hf.verts[ks] @ R.T + P  # (K, 778, 3)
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
        dist = dist.reshape(len(later), -1)
        pen = np.where(np.isfinite(sd), -sd, -np.inf).reshape(len(later), -1).max(axis=1)
        zmin = later[:, :, 2].min(axis=1)
        touching = (dist <= GRASP_CLEARANCE) & distal[None, :]
        n_digits = np.array([len(np.unique(hf.digit[row])) for row in touching])
        return dist, n_digits, (pen > MAX_PENETRATION) | (zmin < table_z + 0.001), zmin, sd.reshape(len(later), -1)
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
            k_all = np.arange(i0, hf.index(1.0) + 1)
            coarse = k_all[::2]
            k, n_dig, zk, z0, dk = _pick(*sweep(coarse, P)[:4])
            if 0 < k < len(coarse) and coarse[k] - coarse[k - 1] > 1:
                fine = np.arange(coarse[k - 1], min(coarse[k] + 1, len(k_all) + i0))
                k2, n_dig, zk, _, dk = _pick(*sweep(fine, P)[:4])
                ci = int(fine[k2])
            else:
                ci = int(coarse[k])
            world = hf.verts[ci] @ R.T + P
            n_close = int((dk <= CONTACT_RADIUS).sum())
            ok = float(min(zk, z0)) >= table_z + 0.001
            if obstacles is not None:
                ok = ok and not _hits(obstacles, world)
            score = (ok, bool(n_dig >= 2), n_close)
            if best is not None and score <= best[0]:
                continue
            # then each digit closes on until its pad rests on the surface
            ks = np.arange(ci, len(hf.closures))
            dist, _, _, zmin, sd = sweep(ks, P)
            steps = _press(hf, sd, zmin, table_z)
            local = _digits_at(hf, ci + steps)
            if obstacles is not None and _hits(obstacles, local @ R.T + P):
                steps[:] = 0
                local = hf.verts[ci]
            dk = dist[steps[np.maximum(hf.digit, 0)], np.arange(dist.shape[1])]
            dk = np.where(hf.digit >= 0, dk, dist[0])
            gap = float(dk.min()) if np.isfinite(dk).any() else CONTACT_RADIUS
            coeffs = digit_grasp_coefficients(hf.closures[ci + steps], N_COMPS)
            best = (score, Grasp(R, P, ci, d, gap, int((dk <= CONTACT_RADIUS).sum()), ok, i0, score,
                                 ci + steps, coeffs, local))
    return None if best is None else best[1]


def _hits(obstacles: cKDTree, pts: np.ndarray) -> bool:
    """Whether any point is within 3 mm of the obstacle points."""
    od, _ = obstacles.query(pts, k=1, distance_upper_bound=0.003)
    return bool(np.isfinite(od).any())


def _press(hf: HandFrame, sd: np.ndarray, zmin: np.ndarray, table_z: float) -> np.ndarray:
    """(5,) steps past the hand's closure at which each digit (DIGITS order) stops: the first
    where its distal phalanx is ``PRESS_DEPTH`` into the surface, else the last before any of its
    vertices would go deeper than ``MAX_PENETRATION`` (0 if it never touches).

    sd: (K, 778) signed distance of every vertex to the surface (inf beyond 1 cm), K grid
    steps from the hand's closure on with all digits closed together; a digit's vertices
    depend on its own joints only, so each digit's column can be read on its own.
    """
    steps = np.zeros(len(DIGITS), int)
    for di in range(len(DIGITS)):
        own = hf.digit == di
        depth = np.where(np.isfinite(sd[:, own]), -sd[:, own], -np.inf).max(axis=1)
        pad = np.where(np.isfinite(sd[:, own & hf.distal]), sd[:, own & hf.distal], np.inf).min(axis=1)
        bad = (depth > MAX_PENETRATION) | (zmin < table_z + 0.001)
        last = (int(np.flatnonzero(bad)[0]) - 1) if bad.any() else len(sd) - 1
        if last <= 0 or not np.isfinite(pad[:last + 1]).any() or pad[:last + 1].min() > GRASP_CLEARANCE:
            continue  # never reaches the surface: stays where the hand closed
        pressed = np.flatnonzero(pad[:last + 1] <= -PRESS_DEPTH)
        steps[di] = int(pressed[0]) if len(pressed) else last
    return steps


def _digits_at(hf: HandFrame, index: np.ndarray) -> np.ndarray:
    """(778, 3) local vertices with digit i at grid closure ``index[i]`` and the palm at the smallest."""
    out = hf.verts[int(index.min())].copy()
    for di, k in enumerate(index):
        own = hf.digit == di
        out[own] = hf.verts[int(k)][own]
    return out

