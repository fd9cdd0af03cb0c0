"""Synthetic stand-in for the MANO hand model, in the exact MANO array layout.

MANO is licensed and must never be shipped, so this module *generates* a hand
model from scratch (pure numpy/scipy, deterministic) whose arrays have the
same keys, shapes, dtypes and vertex-id conventions as ``MANO_RIGHT.pkl`` /
``MANO_LEFT.pkl``.  Code written against MANO (e.g. ``smplx.MANO``) runs on it
unchanged.

Frame of the right hand (metres), rest pose = flat hand:

* wrist joint (joint 0) at the origin, the mesh is open at the wrist
  (x ~= -8 mm) with a 16-vertex boundary ring;
* fingers point along +x, the palm faces -y (back of the hand is +y),
  the thumb is on the +z side.

The surface (topology and rest shape) is :mod:`hoidata.synth.hand_mesh`'s; this module
gives it MANO's vertex ids and rigs it: joint regressor, skinning weights, shape and pose
blend shapes, the PCA hand-pose basis and grasp poses.

Left hand = exact mirror image through x -> -x (see :func:`_mirror_arrays`).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.sparse as sp

from ..mano import N_JOINTS, WRIST_RING_IDS
from .hand_mesh import (DIGITS, FINGERS, PARENTS, ROOT_PARENT, THUMB, TIP_IDS, Digit, build_raw_mesh, compact, relax,
                        smoothstep)

# --------------------------------------------------------------------------
# Template assembly: vertex ids, joints, skinning.
# --------------------------------------------------------------------------


def _mano_id_permutation(mesh):
    """new id of every compact vertex, enforcing the MANO wrist-ring and tip ids."""
    n = len(mesh["pos"])
    new = -np.ones(n, dtype=np.int64)
    ring = mesh["wrist_ring"]  # CCW about +x = the direction the faces traverse it
    # as in MANO, the faces traverse WRIST_RING_IDS backwards (edges ids[i+1] -> ids[i]): ids[m] <- ring[-m]
    new[ring[(-np.arange(16)) % 16]] = WRIST_RING_IDS
    for digit, tip in zip(DIGITS, mesh["tips"]):
        new[tip] = TIP_IDS[digit.name]
    free_ids = np.setdiff1d(np.arange(n), new[new >= 0])
    new[new < 0] = free_ids  # everything else keeps its construction order
    return new


def _joint_targets():
    """(16, 3) designed joint locations of the right hand (MANO joint order)."""
    j = np.zeros((N_JOINTS, 3))
    for digit in DIGITS:
        j[list(digit.joints)] = digit.joint_positions()[:3]
    return j


def _convex_weights(pts, target, prior, lam=3e-3, n_iter=20):
    """Weights w >= 0, sum 1, minimising |pts^T w - target|^2 + lam^2 |w - prior|^2.

    Small active-set loop on the equality-constrained ridge problem (KKT solve),
    dropping the most negative weight until all are non-negative.
    """
    active = np.ones(len(pts), bool)
    for _ in range(n_iter):
        p, q = pts[active], prior[active]
        m = len(p)
        kkt = np.zeros((m + 1, m + 1))
        kkt[:m, :m] = p @ p.T + lam**2 * np.eye(m)
        kkt[:m, m] = kkt[m, :m] = 1.0
        rhs = np.concatenate([p @ target + lam**2 * q, [1.0]])
        w_act = np.linalg.solve(kkt, rhs)[:m]
        if w_act.min() >= 0:
            break
        idx = np.flatnonzero(active)
        active[idx[np.argmin(w_act)]] = False
    w = np.zeros(len(pts))
    w[active] = np.clip(w_act, 0.0, None)
    return w / w.sum()


def _joint_regressor(verts, part, targets, k=20):
    """Sparse (16, V) regressor: each joint a convex combination of nearby vertices.

    For every joint, the k nearest vertices of the palm or of the joint's own
    digit are taken and non-negative weights summing to one are solved for so
    that their weighted mean hits the designed joint location (small ridge
    towards distance-based weights keeps the solution spread out).
    """
    rows, cols, vals = [], [], []
    digit_of_joint = np.full(N_JOINTS, -1)
    for di, digit in enumerate(DIGITS):
        digit_of_joint[list(digit.joints)] = di
    for j, t in enumerate(targets):
        ok = (part == -1) | (part == digit_of_joint[j])
        cand = np.flatnonzero(ok)
        d = np.linalg.norm(verts[cand] - t, axis=1)
        cand = cand[np.argsort(d)[:k]]
        d = np.sort(d)[:k]
        prior = np.exp(-((d / d.mean()) ** 2))
        w = _convex_weights(verts[cand], t, prior / prior.sum())
        w[w < 1e-4] = 0.0
        w /= w.sum()
        nz = w > 0
        rows += [j] * int(nz.sum())
        cols += list(cand[nz])
        vals += list(w[nz])
    return sp.csc_matrix((vals, (rows, cols)), shape=(N_JOINTS, len(verts)))


def _s(u):
    """Smooth 0 -> 1 transition for u in [-1, 1]."""
    return smoothstep(0.5 * (u + 1.0))


# Transition centre / half-width (m) of the skinning blend at each joint of a
# digit, measured along the digit from its first joint.
_BLEND = {
    "finger": ((0.000, 0.012), (None, 0.005), (None, 0.005)),
    "thumb": ((0.012, 0.018), (None, 0.007), (None, 0.005)),
}


def _digit_coords(verts, digit):
    rel = verts - np.asarray(digit.base)
    s = rel @ digit.d
    rho = np.linalg.norm(rel - s[:, None] * digit.d, axis=1)
    return s, rho


def _chain_weights(s, digit):
    """(N, 4) weights of [parent of joint1, joint1, joint2, joint3] along a digit."""
    blend = _BLEND["thumb" if digit is THUMB else "finger"]
    centres = [blend[0][0], digit.lengths[0], digit.lengths[0] + digit.lengths[1]]
    t = [_s((s - c) / hw) for c, (_, hw) in zip(centres, blend)]
    return np.stack([1 - t[0], t[0] - t[1], t[1] - t[2], t[2]], axis=1)


def _skinning_weights(verts, part):
    """(V, 16) LBS weights.

    Digit-tube vertices follow their own chain (smooth blends of a few mm
    across each joint).  Palm vertices belong to the wrist, with a share of the
    nearby digit's first joint near the knuckles / thenar; the share of each
    digit is a Gaussian of the distance to the digit axis, normalised over digits.
    """
    n = len(verts)
    w = np.zeros((n, N_JOINTS))
    palm = part == -1
    share = np.zeros((n, len(DIGITS)))
    coords = [_digit_coords(verts, dg) for dg in DIGITS]
    for di, (digit, (s, rho)) in enumerate(zip(DIGITS, coords)):
        sigma = 0.013 if digit is THUMB else 0.010
        a = np.exp(-((rho / sigma) ** 2))
        if digit is THUMB:  # the thumb only pulls the thenar, not the distal palm
            a *= 1.0 - _s((s - 0.055) / 0.012)
        share[:, di] = a
    share /= np.maximum(share.sum(1, keepdims=True), 0.5)
    for di, (digit, (s, _)) in enumerate(zip(DIGITS, coords)):
        chain = _chain_weights(s, digit)
        own = part == di
        j1, j2, j3 = digit.joints
        w[own, 0] += chain[own, 0]
        w[own, j1] += chain[own, 1]
        w[own, j2] += chain[own, 2]
        w[own, j3] += chain[own, 3]
        # palm vertices: only the first joint of the digit can take a share
        w[palm, j1] += share[palm, di] * (1.0 - chain[palm, 0])
    w[palm, 0] = 1.0 - w[palm].sum(1)
    w = np.clip(w, 0.0, None)
    return w / w.sum(1, keepdims=True)


@functools.lru_cache(maxsize=1)
def _right_template():
    """Seed-independent part of the right hand, in MANO vertex numbering."""
    mb, groups = build_raw_mesh()
    mesh = compact(mb, groups)
    verts = relax(mesh)
    new = _mano_id_permutation(mesh)
    order = np.argsort(new)  # order[new_id] = compact index
    verts, part = verts[order], mesh["part"][order]
    faces = new[mesh["faces"]].astype(np.uint32)
    regressor = _joint_regressor(verts, part, _joint_targets())
    weights = _skinning_weights(verts, part)
    for a in (verts, part, faces, weights):
        a.setflags(write=False)
    return verts, part, faces, regressor, weights


# --------------------------------------------------------------------------
# Blend shapes.
# --------------------------------------------------------------------------


def _shape_blendshapes(verts, weights, joints, rng):
    """(V, 3, 10) shape directions (m per unit beta).

    0 global scale about the wrist (+3 %), 1 finger length (+4 %), 2 palm width
    (+4 %), 3 digit thickness (+6 %), 4 palm thickness (+5 %), 5 thumb length
    (+4 %), 6-9 smooth seeded deformations (<= 1.5 mm).
    """
    n = len(verts)
    dirs = np.zeros((n, 3, 10))
    dirs[:, :, 0] = 0.03 * (verts - joints[0])
    palm_w = weights[:, 0]
    zc = np.mean([f.base[2] for f in FINGERS])
    width = palm_w * (verts[:, 2] - zc)
    for digit in DIGITS:
        mem = weights[:, list(digit.joints)].sum(1)  # the digit's share of each vertex
        s, _ = _digit_coords(verts, digit)
        axis_pt = np.asarray(digit.base) + s[:, None] * digit.d
        along = np.maximum(s, 0.0)[:, None] * digit.d * mem[:, None]
        if digit is THUMB:
            dirs[:, :, 5] += 0.04 * along
        else:
            dirs[:, :, 1] += 0.04 * along
        width += mem * (digit.base[2] - zc)  # digits move rigidly with the palm edge
        dirs[:, :, 3] += 0.06 * mem[:, None] * (verts - axis_pt)
    dirs[:, 2, 2] = 0.04 * width
    dirs[:, 1, 4] = 0.05 * palm_w * verts[:, 1]
    # smooth random fields: sums of a few Gaussian bumps with random directions
    for c in range(6, 10):
        centres = verts[rng.choice(n, 6, replace=False)]
        amps = rng.normal(size=(6, 3))
        d2 = ((verts[:, None, :] - centres[None]) ** 2).sum(-1)
        field = np.exp(-d2 / (2 * 0.03 ** 2)) @ amps
        dirs[:, :, c] = 1.5e-3 * field / np.abs(field).max()
    return dirs


def _pose_blendshapes(verts, weights, joints, rng):
    """(V, 3, 135) small smooth pose correctives, 1e-3 m per unit of (R - I).

    Entry 9*(j-1) + 3*r + c belongs to element (r, c) of joint j's rotation
    matrix minus identity (smplx's pose_feature layout).  Each is a seeded
    linear vector field around the joint, localised by a Gaussian and by the
    skinning weights of the joint and its parent.
    """
    n = len(verts)
    dirs = np.zeros((n, 3, 9 * (N_JOINTS - 1)))
    for j in range(1, N_JOINTS):
        rel = (verts - joints[j]) / 0.01
        local = np.exp(-0.5 * (rel ** 2).sum(1)) * (weights[:, j] + weights[:, PARENTS[j]])
        for e in range(9):
            a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
            field = local[:, None] * (rel @ a.T + b)
            dirs[:, :, 9 * (j - 1) + e] = 1e-3 * field / np.linalg.norm(field, axis=1).max()
    return dirs


# --------------------------------------------------------------------------
# Pose space: grasp synergies (PCA basis), mean pose, grasp coefficients.
# --------------------------------------------------------------------------

_PALM_NORMAL = np.array([0.0, -1.0, 0.0])  # the palm faces -y
# Thumb pad direction at rest (palmar-ulnar, towards the fingers).
_THUMB_PAD = np.array([0.0, -0.55, -0.83])

# Power grasp of a 6 cm cylinder (axis along z, touching the palm), fitted
# once against this model's skeleton: flexion angles (rad) of MCP, PIP, DIP.
_GRASP_FLEXION = {
    "index": (0.673, 0.761, 0.567),
    "middle": (0.799, 0.865, 0.600),
    "ring": (0.687, 0.810, 0.586),
    "pinky": (0.433, 0.524, 0.482),
}
# Thumb at the same grasp (wrapping the far side of the cylinder, radial of
# the index finger): CMC axis-angle (rad, hand frame) and MCP, IP flexion (rad).
_GRASP_THUMB_CMC = (0.710, -0.637, -0.162)
_GRASP_THUMB_FLEXION = (0.255, 0.884)
#: The fitted cylinder: radius (m), axis along z through (x, y) in the right-hand frame.
GRASP_CYLINDER = {"radius": 0.030, "axis_xy": (0.082, -0.0445)}
_MEAN_CLOSURE = 0.25  # hands_mean = the grasp at this closure (relaxed hand)


def _flexion_axis(digit: Digit) -> np.ndarray:
    """Axis (hand frame) about which a positive rotation curls the digit towards the palm."""
    pad = _THUMB_PAD if digit is THUMB else _PALM_NORMAL
    pad = pad - (pad @ digit.d) * digit.d
    a = np.cross(digit.d, pad)
    return a / np.linalg.norm(a)


def _pose_vec(per_joint: dict) -> np.ndarray:
    """45-D MANO hand pose from {joint id (1..15): axis-angle (3,)}."""
    p = np.zeros(45)
    for j, aa in per_joint.items():
        p[3 * (j - 1): 3 * j] += aa
    return p


def _digit_grasp_parts() -> dict[str, np.ndarray]:
    """{digit name: 45-D axis-angle pose of that digit alone at the closure-1 power grasp}."""
    parts = {}
    for f in FINGERS:
        a = _flexion_axis(f)
        parts[f.name] = _pose_vec({j: ang * a for j, ang in zip(f.joints, _GRASP_FLEXION[f.name])})
    a = _flexion_axis(THUMB)
    j1, j2, j3 = THUMB.joints
    parts[THUMB.name] = _pose_vec({j1: np.asarray(_GRASP_THUMB_CMC, float),
                                   j2: _GRASP_THUMB_FLEXION[0] * a, j3: _GRASP_THUMB_FLEXION[1] * a})
    return parts


def _grasp_parts():
    """(fingers, thumb): 45-D axis-angle poses of the closure-1 power grasp."""
    parts = _digit_grasp_parts()
    return sum(parts[f.name] for f in FINGERS), parts[THUMB.name]


def _synergies() -> np.ndarray:
    """(10, 45) hand-designed synergies (not yet orthonormal), most important first.

    Rows 0, 1, 2, 7 and 9 span every pose that closes each digit by its own amount along the
    power grasp (:func:`digit_grasp_coefficients`), so such poses are exact in 24 components.
    """
    grasp_f, grasp_t = _grasp_parts()
    part = _digit_grasp_parts()
    rows = [grasp_f, grasp_t]
    flex = {f.name: _flexion_axis(f) for f in FINGERS}
    by_name = {f.name: f for f in FINGERS}

    def fingers(weights_per_finger, joint_pattern):
        out = {}
        for name, wf in weights_per_finger.items():
            for j, wj in zip(by_name[name].joints, joint_pattern):
                out[j] = wf * wj * flex[name]
        return _pose_vec(out)

    def grasp_mix(weights_per_finger):  # the fingers' grasp poses, weighted
        return sum(w * part[name] for name, w in weights_per_finger.items())

    # 2: differential flexion, index closes while pinky opens
    rows.append(grasp_mix({"index": 1.0, "middle": 1 / 3, "ring": -1 / 3, "pinky": -1.0}))
    # 3: abduction / spread (rotations about the palm normal), thumb moves radially
    up = np.array([0.0, 1.0, 0.0])
    spread = {1: -1.0 * up, 4: -0.2 * up, 10: 0.5 * up, 7: 1.0 * up, 13: -0.8 * up}
    rows.append(_pose_vec(spread))
    # 4: hook (PIP/DIP flex with MCP extension)
    rows.append(fingers({n: 1.0 for n in by_name}, (-1.0, 1.0, 1.0)))
    # 5: thumb pinch (thumb MCP/IP flexion only)
    a = _flexion_axis(THUMB)
    rows.append(_pose_vec({14: a, 15: a}))
    # 6: thumb axial rotation (pronation) at the CMC
    rows.append(_pose_vec({13: THUMB.d}))
    # 7: ulnar vs radial fingers (ring/pinky close, index/middle open)
    rows.append(grasp_mix({"index": -1.0, "middle": -1.0, "ring": 1.0, "pinky": 1.0}))
    # 8: PIP vs DIP
    rows.append(fingers({n: 1.0 for n in by_name}, (0.0, 1.0, -1.0)))
    # 9: middle and ring against index and pinky
    rows.append(grasp_mix({"index": -1.0, "middle": 1.0, "ring": 1.0, "pinky": -1.0}))
    return np.array(rows)


#: Norm of every row of ``hands_components``: a PCA coefficient of 1 turns the hand by
#: PCA_SCALE rad along its row. It sets how far ``hoi perturb``'s pose noise (sigma per
#: coefficient) moves the hand, calibrated against the paper's GRAB-R rows (docs/formats.md,
#: "Calibration of the synthetic data"); the ground-truth poses do not depend on it.
PCA_SCALE = 0.4425
#: The thumb's rows (1: opposition, 5: pinch, 6: axial rotation) are this much longer than the
#: others: pose noise moves the thumb more, as it does the real MANO hand (calibrated with
#: PCA_SCALE: it sets how much more the vertices move than the joints, docs/formats.md).
THUMB_ROW_GAIN = 2.0
_THUMB_ROWS = (1, 5, 6)


def pca_row_norms() -> np.ndarray:
    """(45,) norm of each row of ``hands_components``: PCA_SCALE, the thumb's rows THUMB_ROW_GAIN x."""
    norms = np.full(45, PCA_SCALE)
    norms[list(_THUMB_ROWS)] *= THUMB_ROW_GAIN
    return norms


@functools.lru_cache(maxsize=1)
def _designed_rows() -> np.ndarray:
    """(10, 45) orthonormal rows: Gram-Schmidt of :func:`_synergies` in order, each keeping its sign."""
    rows = _synergies()
    q, _ = np.linalg.qr(rows.T)
    q *= np.sign((q * rows.T).sum(0))
    q = np.ascontiguousarray(q.T)
    q.setflags(write=False)
    return q


def _orthonormal_basis(rng) -> np.ndarray:
    """(45, 45) orthonormal rows: :func:`_designed_rows`, then a seeded completion."""
    q = _designed_rows()
    g = rng.normal(size=(45, 45 - len(q)))
    g -= q.T @ (q @ g)
    qc, _ = np.linalg.qr(g)
    return np.concatenate([q, qc.T])


def _mean_pose() -> np.ndarray:
    grasp_f, grasp_t = _grasp_parts()
    return _MEAN_CLOSURE * (grasp_f + grasp_t)


def digit_grasp_coefficients(closures, n_comps: int = 24, flat_hand_mean: bool = True) -> np.ndarray:
    """PCA coefficients (n_comps,) of the power grasp with each digit closed by its own amount.

    closures: (5,) closure of each digit in :data:`hoidata.synth.hand_mesh.DIGITS` order
        (index, middle, ring, pinky, thumb); 0 = flat, 1 = the power grasp of
        :func:`grasp_pose_coefficients`. Each digit's joints turn linearly in axis-angle.
    n_comps, flat_hand_mean: as in :func:`grasp_pose_coefficients`.

    These poses lie in the span of the first 10 rows (seed-independent), so the coefficients
    reproduce them exactly; with ``n_comps < 10`` only equal closures can be expressed.
    """
    closures = np.asarray(closures, float)
    if closures.shape != (len(DIGITS),):
        raise ValueError(f"closures must have shape ({len(DIGITS)},), got {closures.shape}")
    part = _digit_grasp_parts()
    pose = sum(c * part[dg.name] for c, dg in zip(closures, DIGITS))
    if not flat_hand_mean:
        pose = pose - _mean_pose()
    full = (_designed_rows() @ pose) / pca_row_norms()[:len(_designed_rows())]
    if n_comps < 2 or (n_comps < len(full) and np.abs(full[n_comps:]).max() > 1e-12):
        raise ValueError(f"n_comps={n_comps} cannot express these closures (the grasp needs rows 0-1, "
                         f"unequal closures rows 0-{len(full) - 1})")
    coeffs = np.zeros(n_comps)
    m = min(n_comps, len(full))
    coeffs[:m] = full[:m]
    return coeffs


def grasp_pose_coefficients(closure: float, n_comps: int = 24, flat_hand_mean: bool = True) -> np.ndarray:
    """PCA coefficients (n_comps,) of a power grasp closed by `closure`.

    closure: 0 = flat open hand, 1 = power grasp wrapping a cylinder of ~6 cm
        diameter whose axis runs along the hand's z axis (across the palm) and
        which touches the palm (palm faces -y).  Values are interpolated
        linearly in axis-angle (each joint turns about a fixed axis), values
        slightly outside [0, 1] extrapolate.
    n_comps: number of PCA components the layer uses (``num_pca_comps``), >= 2.
    flat_hand_mean: must match the layer's ``flat_hand_mean``; with False the
        coefficients are relative to ``hands_mean`` (the hand at closure 0.25).

    Only the first two components are non-zero (row 0: finger flexion, row 1:
    thumb opposition/flexion), so the result is independent of the seed and
    of the side (the left model mirrors components and poses together).
    """
    return digit_grasp_coefficients(np.full(len(DIGITS), float(closure)), n_comps, flat_hand_mean)


# --------------------------------------------------------------------------
# Public entry point.
# --------------------------------------------------------------------------


def _mirror_arrays(arr: dict) -> dict:
    """Left hand = right hand reflected by M = diag(-1, 1, 1) (x -> -x).

    * vertices, joints, shape directions: x components negated;
    * faces re-wound (columns 1 and 2 swapped) so normals stay outward;
    * pose directions: a right-hand rotation R corresponds to M R M on the
      left, whose (R - I) entries are (r, c) -> m_r m_c (R - I)_rc; the offset
      must also be reflected (m_d), so entry (d, r, c) gets the sign m_d m_r m_c;
    * axis-angle vectors (PCA components, mean, sample coefficients unchanged):
      a reflection maps the rotation vector w to det(M) M w, i.e.
      (wx, wy, wz) -> (wx, -wy, -wz) per joint.
    """
    m = np.array([-1.0, 1.0, 1.0])
    out = dict(arr)
    out["v_template"] = arr["v_template"] * m
    out["J"] = arr["J"] * m
    out["f"] = arr["f"][:, [0, 2, 1]].copy()
    out["shapedirs"] = arr["shapedirs"] * m[None, :, None]
    sign = (m[:, None, None] * m[None, :, None] * m[None, None, :]).reshape(3, 9)
    out["posedirs"] = arr["posedirs"] * np.tile(sign, (1, N_JOINTS - 1))[None]
    aa = np.tile(-m, N_JOINTS - 1)  # det(M) M per joint
    out["hands_components"] = arr["hands_components"] * aa
    out["hands_mean"] = arr["hands_mean"] * aa
    return out


def build_hand_arrays(side: str = "right", seed: int = 0) -> dict:
    """Arrays of a synthetic MANO-format hand model, keyed exactly as the official pkl.

    Args:
        side: "right" or "left" (the left hand is the exact mirror x -> -x).
        seed: seeds the pose correctives, the smooth shape directions 6-9, the
            orthonormal completion of the PCA basis (rows >= 10) and
            ``hands_coeffs``.  The template mesh, faces, joints, regressor,
            skinning weights and the first 10 PCA rows do not depend on it.

    Returns (metres, float64 unless noted; V = 778, F = 1538):
        v_template (V, 3)       rest vertices (right: fingers +x, palm -y, thumb +z,
                                wrist joint at the origin);
        f (F, 3) uint32         outward (counter-clockwise) triangles; the mesh is a
                                disk whose only boundary is the 16-vertex wrist ring
                                WRIST_RING_IDS; fingertip apexes are TIP_IDS;
        kintree_table (2, 16) int64, J_regressor csc (16, V), J (16, 3),
        weights (V, 16)         LBS weights (rows sum to 1);
        posedirs (V, 3, 135)    pose correctives per (R - I) entry;
        shapedirs (V, 3, 10)    shape directions per beta (see _shape_blendshapes);
        hands_components (45, 45) PCA pose basis: mutually orthogonal rows of norm pca_row_norms(),
                                hands_mean (45,),
        hands_coeffs (1554, 45) sample coefficients; bs_style 'lbs', bs_type 'lrotmin'.
    """
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    rng = np.random.default_rng(seed)
    verts, _, faces, regressor, weights = _right_template()
    joints = regressor @ verts
    rows = _orthonormal_basis(rng)
    mean = _mean_pose()
    # samples: grasps of random closure with decreasing noise on the other components (in
    # radians along the unit rows, then in the file's units: rows of norm pca_row_norms())
    closure = rng.uniform(0.0, 1.0, size=1554)
    coeffs = rng.normal(size=(1554, 45)) * (0.8 * 0.9 ** np.arange(45))
    coeffs[:, :2] += closure[:, None] * (rows[:2] @ sum(_grasp_parts())) - rows[:2] @ mean
    arr = {
        "v_template": verts.copy(),
        "f": faces.copy(),
        "kintree_table": np.array([[ROOT_PARENT] + list(PARENTS[1:]), np.arange(N_JOINTS)], dtype=np.int64),
        "J_regressor": regressor.copy(),
        "J": joints,
        "weights": weights.copy(),
        "posedirs": _pose_blendshapes(verts, weights, joints, rng),
        "shapedirs": _shape_blendshapes(verts, weights, joints, rng),
        "hands_components": pca_row_norms()[:, None] * rows,
        "hands_mean": mean,
        "hands_coeffs": coeffs / pca_row_norms(),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    return _mirror_arrays(arr) if side == "left" else arr
