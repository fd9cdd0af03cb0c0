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

Construction (see :func:`_build_raw_mesh` and :func:`_relax`): the palm is a tube of cross-section
rings (wrist ring of 16 vertices, two transition rings, then rings of 40
vertices laid out like the perimeter of a 5 x 17 grid) closed at the knuckles
by a 5 x 17 grid that has four 8-vertex holes; the four finger tubes
(octagonal rings + one apex vertex per fingertip) start at those holes and the
thumb tube starts at an 8-vertex hole in the radial-palmar side of the palm
tube.  The raw vertex layout is then relaxed onto a smooth implicit hand
surface (tapered capsules for the digits, a swept rounded rectangle for the
palm, smooth unions), which makes it look organic while keeping the topology.

Left hand = exact mirror image through x -> -x (see :func:`_mirror_arrays`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = [
    "build_hand_arrays",
    "grasp_pose_coefficients",
    "N_VERTS",
    "N_FACES",
    "WRIST_RING_IDS",
    "TIP_IDS",
    "JOINT_NAMES",
    "PARENTS",
    "GRASP_CYLINDER",
]

N_VERTS = 778
N_FACES = 1538
N_JOINTS = 16
ROOT_PARENT = 4294967295  # "no parent" marker of the official kintree_table

#: Wrist boundary ring, in ring order (MANO ids).  As in MANO, the mesh faces
#: traverse the ring backwards (they contain the directed edges
#: ``ids[i+1] -> ids[i]`` for the right hand), so the usual sealing fan
#: ``[ids[i-1], ids[i], centre]`` is consistently wound for the right hand
#: (reverse it for the left hand).
WRIST_RING_IDS = (108, 79, 78, 121, 214, 215, 279, 239, 234, 92, 38, 122, 118, 117, 119, 120)
#: Fingertip vertex ids (apex of each fingertip cap).
TIP_IDS = {"thumb": 745, "index": 317, "middle": 444, "ring": 556, "pinky": 673}

JOINT_NAMES = (
    "wrist",
    "index1", "index2", "index3",
    "middle1", "middle2", "middle3",
    "pinky1", "pinky2", "pinky3",
    "ring1", "ring2", "ring3",
    "thumb1", "thumb2", "thumb3",
)
PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)

# --------------------------------------------------------------------------
# Skeleton of the right hand (metres).
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Digit:
    name: str
    joints: tuple  # MANO joint ids of the three joints, proximal first
    base: tuple  # position of the first joint (MCP, or CMC for the thumb)
    direction: tuple  # unit vector along the (straight) digit at rest
    lengths: tuple  # joint1->joint2, joint2->joint3, joint3->fingertip surface
    radii: tuple  # radius at joint1, joint2, joint3, fingertip
    first_ring: float  # axial position of the first tube ring (from joint1)
    free_until: float = 0.0  # rings proximal of this may slide (they blend into the palm)

    @property
    def d(self) -> np.ndarray:
        return np.asarray(self.direction, float)

    def joint_positions(self) -> np.ndarray:
        """(4, 3): joint1, joint2, joint3 and the fingertip surface point."""
        s = np.concatenate([[0.0], np.cumsum(self.lengths)])
        return np.asarray(self.base, float) + s[:, None] * self.d


def _splayed(deg: float) -> tuple:
    """Unit direction in the palm plane, rotated by `deg` from +x towards +z."""
    a = np.deg2rad(deg)
    return (float(np.cos(a)), 0.0, float(np.sin(a)))


# Order = construction order of the tubes (index, middle, ring, pinky, thumb),
# roughly MANO's vertex order, so the tip ids land near their MANO neighbours.
_DIGITS = (
    _Digit("index", (1, 2, 3), (0.086, 0.000, 0.028), _splayed(9.0),
           (0.040, 0.024, 0.021), (0.0096, 0.0086, 0.0078, 0.0071), 0.017),
    _Digit("middle", (4, 5, 6), (0.090, 0.000, 0.008), _splayed(2.0),
           (0.044, 0.027, 0.022), (0.0098, 0.0089, 0.0080, 0.0073), 0.017),
    _Digit("ring", (10, 11, 12), (0.086, 0.000, -0.011), _splayed(-6.0),
           (0.041, 0.026, 0.022), (0.0092, 0.0083, 0.0075, 0.0069), 0.017),
    _Digit("pinky", (7, 8, 9), (0.077, -0.001, -0.029), _splayed(-14.0),
           (0.032, 0.020, 0.020), (0.0082, 0.0074, 0.0067, 0.0063), 0.016),
    _Digit("thumb", (13, 14, 15), (0.019, -0.009, 0.022),
           tuple(np.array([0.80, -0.26, 0.54]) / np.linalg.norm([0.80, -0.26, 0.54])),
           (0.046, 0.033, 0.027), (0.0130, 0.0110, 0.0098, 0.0088), 0.034, 0.058),
)
_FINGERS = _DIGITS[:4]
_THUMB = _DIGITS[4]

_RING_SPACING = 0.0066  # target distance between consecutive digit rings
_WRIST_X = -0.008  # x of the wrist opening
_PALM_RING_X = (0.026, 0.038, 0.050, 0.062, 0.074)  # x of the 40-vertex rings
_TRANSITION_X = (0.003, 0.014)  # x of the two transition rings
_GRID_J, _GRID_K = 4, 16  # the 40-rings are the perimeter of a 5 x 17 grid
_HOLE_COLS = (14, 10, 6, 2)  # distal-grid column of index, middle, ring, pinky
_THUMB_HOLE = (1, 20)  # (40-ring number, perimeter position) of the thumb hole


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# --------------------------------------------------------------------------
# Implicit surface the raw mesh is relaxed onto.
# --------------------------------------------------------------------------


def _palm_section(x):
    """Cross-section parameters of the palm at x: half-thickness, half-width, corner radius."""
    u = _smoothstep(x / 0.035)
    hy = 0.0190 + (0.0145 - 0.0190) * u
    hz = 0.0290 + (0.0425 - 0.0290) * u
    rc = 0.0160 + (0.0100 - 0.0160) * u
    return hy, hz, rc


def _knuckle_line_coeffs():
    z = np.array([f.base[2] for f in _FINGERS])
    x = np.array([f.base[0] for f in _FINGERS])
    return np.polyfit(z, x, 2)


_KNUCKLE_POLY = _knuckle_line_coeffs()
_WEB_OFFSET = 0.012  # the palm surface ends this far distal of the knuckle line


def _sd_round_rect(a, b, ha, hb, r):
    qa = np.abs(a) - (ha - r)
    qb = np.abs(b) - (hb - r)
    out = np.hypot(np.maximum(qa, 0), np.maximum(qb, 0))
    return out + np.minimum(np.maximum(qa, qb), 0) - r


def _sd_palm(p):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    hy, hz, rc = _palm_section(x)
    d2 = _sd_round_rect(y, z, hy, hz, rc)
    # rounded distal end along the (curved) web line
    dx = x - (np.polyval(_KNUCKLE_POLY, np.clip(z, -0.04, 0.04)) + _WEB_OFFSET)
    re = 0.009
    qa, qb = dx + re, d2 + re
    return np.hypot(np.maximum(qa, 0), np.maximum(qb, 0)) + np.minimum(np.maximum(qa, qb), 0) - re


def _digit_segments():
    """Tapered capsules along every digit: (A, B, rA, rB), 3 per digit in _DIGITS order."""
    a, b, ra, rb = [], [], [], []
    for digit in _DIGITS:
        pts = digit.joint_positions()
        r = np.asarray(digit.radii, float)
        pts[3] -= r[3] * digit.d  # last capsule ends on the fingertip surface
        a += list(pts[:-1])
        b += list(pts[1:])
        ra += list(r[:-1])
        rb += list(r[1:])
    return np.array(a), np.array(b), np.array(ra), np.array(rb)


_SEGMENTS = _digit_segments()


def _sd_digits(p):
    """(N, 5) approximate signed distance to each digit (chain of tapered capsules)."""
    a, b, ra, rb = _SEGMENTS
    ab = b - a
    rel = [p[:, i : i + 1] - a[:, i] for i in range(3)]  # per component: no tiny-axis reductions
    t = np.clip(sum(r * ab[:, i] for i, r in enumerate(rel)) / (ab * ab).sum(1), 0.0, 1.0)
    d2 = sum((r - t * ab[:, i]) ** 2 for i, r in enumerate(rel))
    d = np.sqrt(d2) - (ra + (rb - ra) * t)
    return d.reshape(len(p), len(_DIGITS), 3).min(-1)


def _smin(a, b, k):
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _hand_sdf(p):
    """Approximate signed distance (m) to the rest-pose hand surface, (N,3) -> (N,)."""
    dig = _sd_digits(p)
    d = _smin(_sd_palm(p), dig[:, 4], 0.012)  # palm + thumb (its base makes the thenar)
    return _smin(d, dig[:, :4].min(1), 0.007)  # fingers: no blending between them


def _sdf_grad(p, h=1e-5):
    off = np.concatenate([np.eye(3), -np.eye(3)]) * h
    f = _hand_sdf((p[None] + off[:, None]).reshape(-1, 3)).reshape(6, len(p))
    return (f[:3] - f[3:]).T / (2 * h)


# --------------------------------------------------------------------------
# Mesh construction.
# --------------------------------------------------------------------------


class _MeshBuilder:
    """Accumulates vertices (with part labels) and triangles."""

    def __init__(self):
        self.pos: list = []
        self.part: list = []  # -1 palm, else index into _DIGITS
        self.axis_s: list = []  # axial position along own digit (nan for palm)
        self.faces: list = []

    def add(self, pts, part=-1, s=np.nan) -> np.ndarray:
        pts = np.atleast_2d(pts)
        start = len(self.pos)
        self.pos.extend(pts)
        self.part.extend([part] * len(pts))
        self.axis_s.extend(np.broadcast_to(s, len(pts)))
        return np.arange(start, start + len(pts))

    def quad(self, a, b, c, d):
        """Quad a-b-c-d, counter-clockwise seen from outside."""
        self.faces.append((a, b, c))
        self.faces.append((a, c, d))

    def strip(self, ring_a, ring_b):
        """Quads between two equal rings, both CCW about the direction a -> b."""
        n = len(ring_a)
        for m in range(n):
            self.quad(ring_a[m], ring_a[(m + 1) % n], ring_b[(m + 1) % n], ring_b[m])

    def loft(self, ring_a, ang_a, ring_b, ang_b):
        """Triangulate between two rings of different sizes by merging their angles.

        Both rings are ordered CCW about the direction a -> b; ``ang_*`` are their
        angular parameters (any offset, increasing along the ring).
        """
        ang_a, ang_b = np.mod(ang_a, 2 * np.pi), np.mod(ang_b, 2 * np.pi)
        ia, ib = int(np.argmin(ang_a)), int(np.argmin(ang_b))
        ra, rb = np.roll(ring_a, -ia), np.roll(ring_b, -ib)
        ta = np.unwrap(np.roll(ang_a, -ia))
        tb = np.unwrap(np.roll(ang_b, -ib))
        ta = np.append(ta, ta[0] + 2 * np.pi)
        tb = np.append(tb, tb[0] + 2 * np.pi)
        n, m = len(ra), len(rb)
        i = j = 0
        while i < n or j < m:
            if j == m or (i < n and ta[i + 1] <= tb[j + 1]):
                self.faces.append((ra[i], ra[(i + 1) % n], rb[j % m]))
                i += 1
            else:
                self.faces.append((ra[i % n], rb[(j + 1) % m], rb[j]))
                j += 1


def _perimeter_jk():
    """(40, 2) grid coordinates (j, k) of the 40-ring, CCW about +x.

    j = 0..4 runs palm (-y) -> back (+y), k = 0..16 runs ulnar (-z) -> radial (+z);
    CCW about +x means going from +y towards +z: along the back with k
    increasing, down the radial side, back along the palm, up the ulnar side.
    """
    J, K = _GRID_J, _GRID_K
    top = [(J, k) for k in range(K + 1)]
    radial = [(j, K) for j in range(J - 1, 0, -1)]
    bottom = [(0, k) for k in range(K, -1, -1)]
    ulnar = [(j, 0) for j in range(1, J)]
    return np.array(top + radial + bottom + ulnar)


def _section_points(x, angles):
    """Points on the palm cross-section at x (superellipse), at normalised angles."""
    hy, hz, _ = _palm_section(np.float64(x))
    c, s = np.cos(angles), np.sin(angles)
    n = (np.abs(c) ** 3 + np.abs(s) ** 3) ** (1 / 3)
    return np.stack([np.full_like(c, x), hy * c / n, hz * s / n], axis=1)


def _digit_ring_positions(digit: _Digit, spacing=_RING_SPACING):
    """Axial positions and nominal radii of the rings of a digit tube, plus apex s."""
    L1, L2, L3 = digit.lengths
    r = digit.radii
    s_list, r_list = [], []
    n = max(1, int(round((L1 - digit.first_ring) / spacing)))
    for s in np.linspace(digit.first_ring, L1, n + 1):
        s_list.append(s)
        r_list.append(np.interp(s, [0, L1], r[:2]))
    n = max(1, int(round(L2 / spacing)))
    for s in np.linspace(L1, L1 + L2, n + 1)[1:]:
        s_list.append(s)
        r_list.append(np.interp(s, [L1, L1 + L2], r[1:3]))
    # distal phalanx: cylinder then quarter circle, rings equally spaced along the profile
    cyl = L3 - r[3]
    total = cyl + 0.5 * np.pi * r[3]
    n = max(2, int(round(total / spacing)))
    for u in np.linspace(0, total, n + 1)[1:-1]:
        if u <= cyl:
            s_list.append(L1 + L2 + u)
            r_list.append(np.interp(u, [0, cyl], r[2:4]))
        else:
            phi = (u - cyl) / r[3]
            s_list.append(L1 + L2 + cyl + r[3] * np.sin(phi))
            r_list.append(r[3] * np.cos(phi))
    return np.array(s_list), np.array(r_list), L1 + L2 + L3


def _build_raw_mesh():
    """Topology + initial vertex positions (before relaxation and id permutation).

    Returns the builder and a dict of vertex groups: ``wrist_ring`` (CCW about
    +x), ``tips`` (apex of each digit, in _DIGITS order) and ``unused`` (the
    hole-centre placeholders, dropped by :func:`_compact`).
    """
    mb = _MeshBuilder()
    groups = {}
    perim = _perimeter_jk()
    n_ring = len(perim)  # 40

    # --- vertex budget: digits are fixed by the skeleton, the two transition
    # rings absorb the remainder so that the total is exactly N_VERTS.
    digit_rings = [_digit_ring_positions(dg) for dg in _DIGITS]
    n_digit = sum(8 * len(s) + 1 for s, _, _ in digit_rings)
    n_grid = (_GRID_J - 1) * (_GRID_K - 1) - len(_HOLE_COLS)
    n_fixed = 16 + n_ring * len(_PALM_RING_X) - 1 + n_grid + n_digit
    rest = N_VERTS - n_fixed
    n1 = int(round(rest * 0.43))
    n2 = rest - n1
    assert 16 < n1 < n2 <= n_ring, (n1, n2)

    # --- palm tube: wrist ring, transitions, 40-rings (all CCW about +x)
    def ring_angles(n):
        return 2 * np.pi * (np.arange(n) + 0.5) / n

    rings, angles = [], []
    for x, n in zip((_WRIST_X,) + _TRANSITION_X, (16, n1, n2)):
        a = ring_angles(n)
        rings.append(mb.add(_section_points(x, a)))
        angles.append(a)
    groups["wrist_ring"] = rings[0]
    for x in _PALM_RING_X:
        hy, hz, _ = _palm_section(np.float64(x))
        yn = perim[:, 0] / _GRID_J * 2 - 1
        zn = perim[:, 1] / _GRID_K * 2 - 1
        a = np.arctan2(zn, yn)
        pts = _section_points(x, a)
        rings.append(mb.add(pts))
        angles.append(a)
    for i in range(2):
        mb.loft(rings[i], angles[i], rings[i + 1], angles[i + 1])
    mb.loft(rings[2], angles[2], rings[3], angles[3])
    palm40 = rings[3:]

    # quads between 40-rings, leaving out the 2x2 quads of the thumb hole
    tr, tp = _THUMB_HOLE
    for r in range(len(palm40) - 1):
        for p in range(n_ring):
            if r in (tr - 1, tr) and (p - tp) % n_ring in (n_ring - 1, 0):
                continue
            q = (p + 1) % n_ring
            mb.quad(palm40[r][p], palm40[r][q], palm40[r + 1][q], palm40[r + 1][p])
    # thumb hole ring, CCW seen from outside (u = around, w = along x)
    hole = [(tr, tp + 1), (tr + 1, tp + 1), (tr + 1, tp), (tr + 1, tp - 1),
            (tr, tp - 1), (tr - 1, tp - 1), (tr - 1, tp), (tr - 1, tp + 1)]
    thumb_hole = np.array([palm40[r][p % n_ring] for r, p in hole])
    unused = [palm40[tr][tp]]

    # --- distal grid closing the palm tube at the knuckles
    last = palm40[-1]
    grid = -np.ones((_GRID_J + 1, _GRID_K + 1), dtype=int)
    grid[perim[:, 0], perim[:, 1]] = last
    hole_rings = []
    for j in range(1, _GRID_J):
        for k in range(1, _GRID_K):
            grid[j, k] = mb.add(np.zeros(3))[0]  # positioned below
    for j in range(_GRID_J):
        for k in range(_GRID_K):
            if any(j in (1, 2) and k in (c - 1, c) for c in _HOLE_COLS):
                continue
            mb.quad(grid[j, k], grid[j + 1, k], grid[j + 1, k + 1], grid[j, k + 1])
    pos = np.array(mb.pos)
    for finger, c in zip(_FINGERS, _HOLE_COLS):
        ring = [(3, c), (3, c + 1), (2, c + 1), (1, c + 1), (1, c), (1, c - 1), (2, c - 1), (3, c - 1)]
        ids = np.array([grid[j, k] for j, k in ring])
        hole_rings.append(ids)
        unused.append(grid[2, c])
        # initial positions: a circle around the finger just distal of the knuckle
        e1, e2 = _ring_basis(finger.d, np.array([0.0, 1.0, 0.0]))
        th = 2 * np.pi * np.arange(8) / 8
        ctr = np.asarray(finger.base) + 0.008 * finger.d
        pos[ids] = ctr + finger.radii[0] * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
    # web vertices: the grid columns between two finger holes
    for k in range(1, _GRID_K):
        if any(abs(k - c) <= 1 for c in _HOLE_COLS):
            continue
        left = [f for f, c in zip(_FINGERS, _HOLE_COLS) if c < k]
        right = [f for f, c in zip(_FINGERS, _HOLE_COLS) if c > k]
        zs = [np.asarray(f.base) for f in (left[0], right[-1])]
        mid = 0.5 * (zs[0] + zs[1])
        for j in range(1, _GRID_J):
            pos[grid[j, k]] = mid + np.array([_WEB_OFFSET * 0.8, (j - 2) * 0.006, 0.0])
    mb.pos = list(pos)

    # --- digit tubes: octagonal rings from the hole outwards, apex at the tip
    tips = []
    for di, (digit, (s_r, r_r, s_tip), hole_ids) in enumerate(
            zip(_DIGITS, digit_rings, hole_rings + [thumb_hole])):
        pos = np.array(mb.pos)
        ref = pos[hole_ids[0]] - pos[hole_ids].mean(0)
        e1, e2 = _ring_basis(digit.d, ref)
        th = 2 * np.pi * np.arange(8) / 8
        circle = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
        prev = hole_ids
        for s, r in zip(s_r, r_r):
            ids = mb.add(np.asarray(digit.base) + s * digit.d + r * circle, part=di, s=s)
            mb.strip(prev, ids)
            prev = ids
        apex = mb.add(np.asarray(digit.base) + s_tip * digit.d, part=di, s=s_tip)[0]
        for m in range(8):
            mb.faces.append((prev[m], prev[(m + 1) % 8], apex))
        tips.append(apex)
    groups["tips"] = np.array(tips)
    groups["unused"] = np.array(unused)
    return mb, groups


def _ring_basis(d, ref):
    """Orthonormal (e1, e2) spanning the plane normal to d, e1 along ref, e2 = d x e1."""
    e1 = ref - (ref @ d) * d
    e1 = e1 / np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def _compact(mb: _MeshBuilder, groups):
    """Drop the hole-centre placeholders; returns arrays in compact numbering."""
    keep = np.ones(len(mb.pos), bool)
    keep[groups["unused"]] = False
    new = -np.ones(len(mb.pos), int)
    new[keep] = np.arange(keep.sum())
    faces = new[np.array(mb.faces)]
    assert (faces >= 0).all()
    out = dict(
        pos=np.array(mb.pos)[keep],
        part=np.array(mb.part)[keep],
        axis_s=np.array(mb.axis_s)[keep],
        faces=faces,
        wrist_ring=new[groups["wrist_ring"]],
        tips=new[groups["tips"]],
    )
    return out


def _umbrella_operator(faces, n):
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(float)
    return sp.diags(1.0 / np.asarray(a.sum(1)).ravel()) @ a


def _relax(mesh, n_iter=40, step=0.5):
    """Relax the raw vertex layout onto the implicit hand surface.

    Alternates tangential umbrella smoothing (evens out the vertex spacing
    without shrinking) with Newton projection onto ``_hand_sdf``.  Digit-tube
    vertices and the wrist ring only move inside the plane of their ring, so
    rings stay exactly at their designed axial positions (joints fall on
    rings); fingertip apexes stay put.
    """
    pos = mesh["pos"].copy()
    n = len(pos)
    part, s_ax = mesh["part"], mesh["axis_s"]
    lap_op = _umbrella_operator(mesh["faces"], n)
    axis = np.zeros((n, 3))
    for di, digit in enumerate(_DIGITS):
        axis[(part == di) & (s_ax >= digit.free_until)] = digit.d
    axis[mesh["wrist_ring"]] = (1.0, 0.0, 0.0)
    free = np.ones((n, 1))
    free[mesh["tips"]] = 0.0

    def newton(p):
        f, g = _hand_sdf(p), _sdf_grad(p)
        gp = g - (g * axis).sum(1, keepdims=True) * axis
        return p - free * f[:, None] * gp / np.maximum((gp * gp).sum(1, keepdims=True), 1e-12), g

    for _ in range(3):
        pos, g = newton(pos)
    for _ in range(n_iter):
        lap = lap_op @ pos - pos
        nrm = g / np.linalg.norm(g, axis=1, keepdims=True)
        lap -= (lap * nrm).sum(1, keepdims=True) * nrm
        lap -= (lap * axis).sum(1, keepdims=True) * axis
        pos, g = newton(pos + step * free * lap)
    for _ in range(2):
        pos, g = newton(pos)
    return pos


# --------------------------------------------------------------------------
# Template assembly: vertex ids, joints, skinning.
# --------------------------------------------------------------------------


def _mano_id_permutation(mesh):
    """new id of every compact vertex, enforcing the MANO wrist-ring and tip ids."""
    n = len(mesh["pos"])
    new = -np.ones(n, dtype=np.int64)
    ring = mesh["wrist_ring"]  # CCW about +x = the direction the faces traverse it
    # the faces traverse the MANO list backwards: ids[m] <- ring[-m]
    new[ring[(-np.arange(16)) % 16]] = WRIST_RING_IDS
    for digit, tip in zip(_DIGITS, mesh["tips"]):
        new[tip] = TIP_IDS[digit.name]
    free_ids = np.setdiff1d(np.arange(n), new[new >= 0])
    new[new < 0] = free_ids  # everything else keeps its construction order
    return new


def _joint_targets():
    """(16, 3) designed joint locations of the right hand (MANO joint order)."""
    j = np.zeros((N_JOINTS, 3))
    for digit in _DIGITS:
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
    for di, digit in enumerate(_DIGITS):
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
    return _smoothstep(0.5 * (u + 1.0))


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
    blend = _BLEND["thumb" if digit is _THUMB else "finger"]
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
    share = np.zeros((n, len(_DIGITS)))
    coords = [_digit_coords(verts, dg) for dg in _DIGITS]
    for di, (digit, (s, rho)) in enumerate(zip(_DIGITS, coords)):
        sigma = 0.013 if digit is _THUMB else 0.010
        a = np.exp(-((rho / sigma) ** 2))
        if digit is _THUMB:  # the thumb only pulls the thenar, not the distal palm
            a *= 1.0 - _s((s - 0.055) / 0.012)
        share[:, di] = a
    share /= np.maximum(share.sum(1, keepdims=True), 0.5)
    for di, (digit, (s, _)) in enumerate(zip(_DIGITS, coords)):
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
    mb, groups = _build_raw_mesh()
    mesh = _compact(mb, groups)
    verts = _relax(mesh)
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


def _digit_membership(weights, digit):
    return weights[:, list(digit.joints)].sum(1)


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
    zc = np.mean([f.base[2] for f in _FINGERS])
    width = palm_w * (verts[:, 2] - zc)
    for digit in _DIGITS:
        mem = _digit_membership(weights, digit)
        s, _ = _digit_coords(verts, digit)
        axis_pt = np.asarray(digit.base) + s[:, None] * digit.d
        along = np.maximum(s, 0.0)[:, None] * digit.d * mem[:, None]
        if digit is _THUMB:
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


def _flexion_axis(digit: _Digit) -> np.ndarray:
    """Axis (hand frame) about which a positive rotation curls the digit towards the palm."""
    pad = _THUMB_PAD if digit is _THUMB else _PALM_NORMAL
    pad = pad - (pad @ digit.d) * digit.d
    a = np.cross(digit.d, pad)
    return a / np.linalg.norm(a)


def _pose_vec(per_joint: dict) -> np.ndarray:
    """45-D MANO hand pose from {joint id (1..15): axis-angle (3,)}."""
    p = np.zeros(45)
    for j, aa in per_joint.items():
        p[3 * (j - 1): 3 * j] += aa
    return p


def _grasp_parts():
    """(fingers, thumb): 45-D axis-angle poses of the closure-1 power grasp."""
    fingers = {}
    for f in _FINGERS:
        a = _flexion_axis(f)
        for j, ang in zip(f.joints, _GRASP_FLEXION[f.name]):
            fingers[j] = ang * a
    a = _flexion_axis(_THUMB)
    j1, j2, j3 = _THUMB.joints
    thumb = {j1: np.asarray(_GRASP_THUMB_CMC, float),
             j2: _GRASP_THUMB_FLEXION[0] * a, j3: _GRASP_THUMB_FLEXION[1] * a}
    return _pose_vec(fingers), _pose_vec(thumb)


def _synergies() -> np.ndarray:
    """(9, 45) hand-designed synergies (not yet orthonormal), most important first."""
    grasp_f, grasp_t = _grasp_parts()
    rows = [grasp_f, grasp_t]
    flex = {f.name: _flexion_axis(f) for f in _FINGERS}
    by_name = {f.name: f for f in _FINGERS}

    def fingers(weights_per_finger, joint_pattern):
        out = {}
        for name, wf in weights_per_finger.items():
            for j, wj in zip(by_name[name].joints, joint_pattern):
                out[j] = wf * wj * flex[name]
        return _pose_vec(out)

    # 2: differential flexion, index closes while pinky opens
    rows.append(fingers({"index": 1.0, "middle": 1 / 3, "ring": -1 / 3, "pinky": -1.0}, (1, 1, 1)))
    # 3: abduction / spread (rotations about the palm normal), thumb moves radially
    up = np.array([0.0, 1.0, 0.0])
    spread = {1: -1.0 * up, 4: -0.2 * up, 10: 0.5 * up, 7: 1.0 * up, 13: -0.8 * up}
    rows.append(_pose_vec(spread))
    # 4: hook (PIP/DIP flex with MCP extension)
    rows.append(fingers({n: 1.0 for n in by_name}, (-1.0, 1.0, 1.0)))
    # 5: thumb pinch (thumb MCP/IP flexion only)
    a = _flexion_axis(_THUMB)
    rows.append(_pose_vec({14: a, 15: a}))
    # 6: thumb axial rotation (pronation) at the CMC
    rows.append(_pose_vec({13: _THUMB.d}))
    # 7: ulnar vs radial fingers (ring/pinky close, index/middle open)
    rows.append(fingers({"index": -1.0, "middle": -1.0, "ring": 1.0, "pinky": 1.0}, (1, 0.7, 0.4)))
    # 8: PIP vs DIP
    rows.append(fingers({n: 1.0 for n in by_name}, (0.0, 1.0, -1.0)))
    return np.array(rows)


def _orthonormal_basis(rows: np.ndarray, rng) -> np.ndarray:
    """(45, 45) orthonormal rows: Gram-Schmidt of `rows` (in order), then a seeded completion."""
    q, _ = np.linalg.qr(rows.T)
    q *= np.sign((q * rows.T).sum(0))  # keep each synergy's sign
    g = rng.normal(size=(45, 45 - len(rows)))
    g -= q @ (q.T @ g)
    qc, _ = np.linalg.qr(g)
    return np.concatenate([q.T, qc.T])


def _mean_pose() -> np.ndarray:
    grasp_f, grasp_t = _grasp_parts()
    return _MEAN_CLOSURE * (grasp_f + grasp_t)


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
    if n_comps < 2:
        raise ValueError("n_comps must be >= 2 (fingers and thumb live in rows 0 and 1)")
    grasp_f, grasp_t = _grasp_parts()
    offset = 0.0 if flat_hand_mean else _MEAN_CLOSURE
    coeffs = np.zeros(n_comps)
    coeffs[0] = (closure - offset) * np.linalg.norm(grasp_f)
    coeffs[1] = (closure - offset) * np.linalg.norm(grasp_t)
    return coeffs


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
            orthonormal completion of the PCA basis (rows >= 9) and
            ``hands_coeffs``.  The template mesh, faces, joints, regressor,
            skinning weights and the first 9 PCA rows do not depend on it.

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
        hands_components (45, 45) orthonormal PCA pose basis (rows), hands_mean (45,),
        hands_coeffs (1554, 45) sample coefficients; bs_style 'lbs', bs_type 'lrotmin'.
    """
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    rng = np.random.default_rng(seed)
    verts, _, faces, regressor, weights = _right_template()
    joints = regressor @ verts
    components = _orthonormal_basis(_synergies(), rng)
    mean = _mean_pose()
    # samples: grasps of random closure with decreasing noise on the other components
    closure = rng.uniform(0.0, 1.0, size=1554)
    coeffs = rng.normal(size=(1554, 45)) * (0.8 * 0.9 ** np.arange(45))
    coeffs[:, :2] += closure[:, None] * np.array(grasp_pose_coefficients(1.0, 2)) - components[:2] @ mean
    arr = {
        "v_template": verts.copy(),
        "f": faces.copy(),
        "kintree_table": np.array([[ROOT_PARENT] + list(PARENTS[1:]), np.arange(N_JOINTS)], dtype=np.int64),
        "J_regressor": regressor.copy(),
        "J": joints,
        "weights": weights.copy(),
        "posedirs": _pose_blendshapes(verts, weights, joints, rng),
        "shapedirs": _shape_blendshapes(verts, weights, joints, rng),
        "hands_components": components,
        "hands_mean": mean,
        "hands_coeffs": coeffs,
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    return _mirror_arrays(arr) if side == "left" else arr
