"""Synthetic stand-ins for GRAB's 51 contact meshes, with GRAB's names and real sizes.

GRAB's object meshes are licensed, so the synthetic dataset (:mod:`hoidata.synth.grab`)
writes these instead under the same names (``tools/object_meshes/contact_meshes/<name>.ply``).
Each object is built from closed primitives (surfaces of revolution, swept tubes with
rounded ends, rounded boxes, frusta) concatenated into one mesh; every part is a
closed, consistently outward-wound surface, so the whole mesh is watertight (parts may
overlap where they join: there is no boolean union without an extra dependency).

Conventions of every mesh returned by :func:`object_mesh`:

* metres; local frame with z up as the object rests on a table (its lowest point is
  the supporting one), centred on its bounding-box centre;
* vertices are float32-representable (the PLY files store float32, so the mesh read
  back is bit-identical), no duplicate or unreferenced vertices (``process=True`` and
  ``process=False`` load the same vertex order and count);
* vertex count ~1-4k (``full_size=False``, target 2,500) or 20-50k (``full_size=True``,
  target 30,000, like GRAB's contact meshes), with near-uniform vertex spacing
  (every primitive is tessellated from one target edge length).

``TEST_OBJECTS`` / ``VAL_OBJECTS`` / ``TRAIN_OBJECTS`` and :func:`split_of` are the default
split by object (:mod:`hoidata.splits`). :func:`grasp_hint` gives a plausible grasp site and
approach mode per object for the motion generator.
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import numpy as np
import trimesh

from ..splits import GRAB_TEST_OBJECTS, GRAB_VAL_OBJECTS, grab_split_of as split_of

__all__ = [
    "OBJECT_NAMES",
    "TEST_OBJECTS",
    "VAL_OBJECTS",
    "TRAIN_OBJECTS",
    "object_mesh",
    "table_mesh",
    "grasp_hint",
    "split_of",
    "surface_samples",
    "revolve",
    "revolve_exact",
]

#: GRAB's 51 objects.
OBJECT_NAMES: tuple[str, ...] = (
    "airplane", "alarmclock", "apple", "banana", "binoculars", "bowl", "camera", "cubelarge",
    "cubemedium", "cubesmall", "cup", "cylinderlarge", "cylindermedium", "cylindersmall",
    "doorknob", "elephant", "eyeglasses", "flashlight", "flute", "fryingpan", "gamecontroller",
    "hammer", "hand", "headphones", "knife", "lightbulb", "mouse", "mug", "phone", "piggybank",
    "pyramidlarge", "pyramidmedium", "pyramidsmall", "rubberduck", "scissors", "spherelarge",
    "spheremedium", "spheresmall", "stamp", "stanfordbunny", "stapler", "teapot", "toothbrush",
    "toothpaste", "toruslarge", "torusmedium", "torussmall", "train", "watch", "waterbottle",
    "wineglass",
)
TEST_OBJECTS = GRAB_TEST_OBJECTS
VAL_OBJECTS = GRAB_VAL_OBJECTS
TRAIN_OBJECTS: tuple[str, ...] = tuple(n for n in OBJECT_NAMES if n not in TEST_OBJECTS + VAL_OBJECTS)

SMALL_TARGET, SMALL_RANGE = 2500, (1000, 4000)
FULL_TARGET, FULL_RANGE = 30000, (20000, 50000)


# =========================================================================== primitives
#
# Every primitive takes ``h``, the target edge length (m), and returns (vertices, faces)
# of a closed, outward-wound surface.


def _orient(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flip the winding if the (closed, consistently wound) surface encloses negative volume."""
    tri = v[f]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if vol < 0:
        f = f[:, ::-1]
    return v, np.ascontiguousarray(f)


def _loft_faces(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Triangles between two closed rings of vertex ids (any sizes), both at angles 2*pi*i/n.

    Ring ``b`` follows ``a`` along the profile; the winding is outward for a profile that
    runs upward on the outside of a surface of revolution. A ring of size 1 is a pole.
    """
    na, nb = len(a), len(b)
    if na == 1:
        j = np.arange(nb)
        return np.stack([np.full(nb, a[0]), b[(j + 1) % nb], b[j]], axis=1)
    if nb == 1:
        i = np.arange(na)
        return np.stack([a[i], a[(i + 1) % na], np.full(na, b[0])], axis=1)
    ev = np.concatenate([np.arange(1, na + 1) / na, np.arange(1, nb + 1) / nb])
    is_a = np.concatenate([np.ones(na, bool), np.zeros(nb, bool)])
    order = np.lexsort((~is_a, ev))  # by event position, A first on ties
    is_a = is_a[order]
    i = np.concatenate([[0], np.cumsum(is_a)[:-1]])  # A events before this step
    j = np.concatenate([[0], np.cumsum(~is_a)[:-1]])
    faces = np.where(
        is_a[:, None],
        np.stack([a[i % na], a[(i + 1) % na], b[j % nb]], axis=1),
        np.stack([a[i % na], b[(j + 1) % nb], b[j % nb]], axis=1),
    )
    return faces


def _resample_polyline(pts: np.ndarray, h: float, closed: bool = False) -> np.ndarray:
    """Split every segment of a polyline into pieces no longer than ``h``; corners are kept."""
    pts = np.asarray(pts, dtype=np.float64)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    out = [pts[:1]]
    for p, q in zip(pts[:-1], pts[1:]):
        if np.linalg.norm(q - p) < 1e-9:  # repeated point: skip, it would duplicate a ring
            continue
        n = max(1, int(math.ceil(np.linalg.norm(q - p) / h - 1e-9)))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(p + t * (q - p))
    res = np.vstack(out)
    return res[:-1] if closed else res


def revolve(profile: np.ndarray, h: float, min_sections: int = 8, sections: int | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about z of a (radius, z) profile that starts and ends on the axis.

    Each ring gets ``~2*pi*r/h`` vertices (or ``sections`` for all rings), so the spacing is
    near-uniform; consecutive rings of different sizes are stitched by angle.
    """
    prof = np.asarray(profile, float).copy()
    prof[np.abs(prof[:, 0]) < 1e-9, 0] = 0.0
    prof = _resample_polyline(prof, h)
    if prof[0, 0] != 0 or prof[-1, 0] != 0:
        raise ValueError("a revolved profile must start and end on the axis")
    verts, rings = [], []
    n_done = 0
    for k, (r, z) in enumerate(prof):
        if k in (0, len(prof) - 1) or r <= 0:
            if 0 < k < len(prof) - 1:
                raise ValueError("the profile touches the axis in its interior")
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.array([n_done]))
            n_done += 1
            continue
        n = sections if sections else max(min_sections, int(round(2 * math.pi * r / h)))
        th = 2 * math.pi * np.arange(n) / n
        verts.append(np.stack([r * np.cos(th), r * np.sin(th), np.full(n, z)], axis=1))
        rings.append(np.arange(n_done, n_done + n))
        n_done += n
    faces = np.vstack([_loft_faces(a, b) for a, b in zip(rings[:-1], rings[1:])])
    return _orient(np.vstack(verts), faces)


def revolve_exact(profile: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution with exactly ``counts[k]`` vertices on interior ring k.

    ``profile`` (K+2, 2) holds the two poles and K rings (no resampling); the mesh has
    ``2 + sum(counts)`` vertices and ``2 * (V - 2)`` faces (closed, genus 0).
    """
    prof = np.asarray(profile, float)
    counts = np.asarray(counts, int)
    if len(counts) != len(prof) - 2:
        raise ValueError("one count per interior profile point")
    verts = [np.array([[0.0, 0.0, prof[0, 1]]])]
    rings = [np.array([0])]
    n_done = 1
    for (r, z), n in zip(prof[1:-1], counts):
        th = 2 * math.pi * np.arange(n) / n
        verts.append(np.stack([r * np.cos(th), r * np.sin(th), np.full(n, z)], axis=1))
        rings.append(np.arange(n_done, n_done + n))
        n_done += n
    verts.append(np.array([[0.0, 0.0, prof[-1, 1]]]))
    rings.append(np.array([n_done]))
    faces = np.vstack([_loft_faces(a, b) for a, b in zip(rings[:-1], rings[1:])])
    return _orient(np.vstack(verts), faces)


def _arc(r: float, z0: float, a0: float, a1: float, n: int = 16, cx: float = 0.0) -> np.ndarray:
    """Points (radius, z) on a circle of radius r centred at (cx, z0), angles a0..a1 (rad)."""
    a = np.linspace(a0, a1, n)
    return np.stack([cx + r * np.cos(a), z0 + r * np.sin(a)], axis=1)


def ellipsoid(radii, h: float, centre=(0, 0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid with semi-axes ``radii`` (x, y, z), tessellated for the largest radius."""
    rx, ry, rz = radii
    rmax = max(radii)
    prof = _arc(rmax, 0.0, -math.pi / 2, math.pi / 2, 64)
    prof[0, 0] = prof[-1, 0] = 0.0
    v, f = revolve(prof, h)
    v = v / rmax * np.array([rx, ry, rz]) + np.asarray(centre, float)
    return v, f


def sphere(r: float, h: float, centre=(0, 0, 0)):
    return ellipsoid((r, r, r), h, centre)


def cylinder(r: float, length: float, h: float, round_edge: float = 0.0015) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder along z, base at z=0, with slightly rounded rims."""
    e = min(round_edge, r / 3, length / 3)
    prof = np.vstack([[0, 0], [r - e, 0], _arc(e, e, -math.pi / 2, 0, 4, r - e),
                      _arc(e, length - e, 0, math.pi / 2, 4, r - e), [0, length]])
    return revolve(prof, h)


def tube(path: np.ndarray, radius, h: float, closed: bool = False, min_around: int = 8
         ) -> tuple[np.ndarray, np.ndarray]:
    """A tube swept along a 3-D polyline (parallel-transport frames).

    ``radius`` is a scalar or one value per path point (linearly interpolated).
    Open tubes get hemispherical end caps; ``closed=True`` joins the ends (a loop).
    """
    path = np.asarray(path, float)
    rad = np.broadcast_to(np.asarray(radius, float), (len(path),)).copy()
    # resample the path (and radii) by arc length
    seg = np.linalg.norm(np.diff(np.vstack([path, path[:1]]) if closed else path, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    total = s[-1]
    n = max(3 if closed else 1, int(math.ceil(total / h)))
    si = np.linspace(0, total, n + 1)
    if closed:
        si = si[:-1]
        pp = np.vstack([path, path[:1]])
        rr = np.concatenate([rad, rad[:1]])
    else:
        pp, rr = path, rad
    c = np.stack([np.interp(si, s, pp[:, k]) for k in range(3)], axis=1)
    r = np.interp(si, s, rr)
    # tangents
    if closed:
        t = np.roll(c, -1, axis=0) - np.roll(c, 1, axis=0)
    else:
        t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    # parallel transport of a normal
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    nrm = np.empty_like(c)
    nrm[0] = ref - (ref @ t[0]) * t[0]
    nrm[0] /= np.linalg.norm(nrm[0])
    for k in range(1, len(c)):
        v = nrm[k - 1] - (nrm[k - 1] @ t[k]) * t[k]
        nrm[k] = v / np.linalg.norm(v)
    bin_ = np.cross(t, nrm)
    m = max(min_around, int(round(2 * math.pi * r.max() / h)))
    th = 2 * math.pi * np.arange(m) / m
    ring_dirs = np.cos(th)[None, :, None] * nrm[:, None, :] + np.sin(th)[None, :, None] * bin_[:, None, :]
    verts = [(c[:, None, :] + r[:, None, None] * ring_dirs).reshape(-1, 3)]
    rings = [np.arange(k * m, (k + 1) * m) for k in range(len(c))]
    n_done = len(c) * m
    if not closed:
        caps_start, caps_end = [], []
        for end, sign, lst in ((0, -1.0, caps_start), (len(c) - 1, 1.0, caps_end)):
            q = max(2, int(math.ceil(0.5 * math.pi * r[end] / h)))
            for k in range(1, q):
                a = 0.5 * math.pi * k / q
                ring = c[end] + sign * r[end] * math.sin(a) * t[end] + r[end] * math.cos(a) * ring_dirs[end]
                verts.append(ring)
                lst.append(np.arange(n_done, n_done + m))
                n_done += m
            verts.append((c[end] + sign * r[end] * t[end])[None])
            lst.append(np.array([n_done]))
            n_done += 1
        rings = caps_start[::-1] + rings + caps_end
    faces = [_loft_faces(a, b) for a, b in zip(rings[:-1], rings[1:])]
    if closed:
        faces.append(_loft_faces(rings[-1], rings[0]))
    return _orient(np.vstack(verts), np.vstack(faces))


def torus(major: float, minor: float, h: float, centre=(0, 0, 0), axis: str = "z"):
    """Torus around ``axis`` (a closed tube along a circle)."""
    n = 128
    a = 2 * math.pi * np.arange(n) / n
    circle = np.stack([major * np.cos(a), major * np.sin(a), np.zeros(n)], axis=1)
    v, f = tube(circle, minor, h, closed=True)
    return _axis(v, axis) + np.asarray(centre, float), f


def _axis(v: np.ndarray, axis: str) -> np.ndarray:
    """Map a z-axis primitive onto ``axis`` ('x', 'y' or 'z')."""
    if axis == "z":
        return v
    if axis == "x":
        return v[:, [2, 0, 1]]
    if axis == "y":
        return v[:, [1, 2, 0]]
    raise ValueError(axis)


def box(extents, h: float, round_radius: float = 0.002, centre=(0, 0, 0), top_scale: float = 1.0
        ) -> tuple[np.ndarray, np.ndarray]:
    """A box (rounded edges of ``round_radius``) on a grid of spacing ~h.

    ``top_scale`` < 1 tapers x and y linearly with z into a frustum (``~0`` gives a pyramid).
    """
    ext = np.asarray(extents, float)
    ns = [max(2, int(math.ceil(e / h))) for e in ext]
    axes = [np.linspace(-e / 2, e / 2, n + 1) for e, n in zip(ext, ns)]
    nx, ny, nz = ns
    lid = lambda i, j, k: (i * (ny + 1) + j) * (nz + 1) + k  # noqa: E731
    faces = []

    def grid(u_n, w_n, fn):
        u, w = np.meshgrid(np.arange(u_n), np.arange(w_n), indexing="ij")
        u, w = u.ravel(), w.ravel()
        a, b, c, d = fn(u, w), fn(u + 1, w), fn(u + 1, w + 1), fn(u, w + 1)
        return np.vstack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])

    # +x: (y, z) ccw; -x reversed; +y: (z, x); +z: (x, y)
    faces.append(grid(ny, nz, lambda j, k: lid(nx, j, k)))
    faces.append(grid(ny, nz, lambda j, k: lid(0, j, k))[:, ::-1])
    faces.append(grid(nz, nx, lambda k, i: lid(i, ny, k)))
    faces.append(grid(nz, nx, lambda k, i: lid(i, 0, k))[:, ::-1])
    faces.append(grid(nx, ny, lambda i, j: lid(i, j, nz)))
    faces.append(grid(nx, ny, lambda i, j: lid(i, j, 0))[:, ::-1])
    faces = np.vstack(faces)
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    faces = inv.reshape(-1, 3)
    i, rem = np.divmod(used, (ny + 1) * (nz + 1))
    j, k = np.divmod(rem, nz + 1)
    p = np.stack([axes[0][i], axes[1][j], axes[2][k]], axis=1)
    rr = min(round_radius, ext.min() / 2 * 0.95)
    if rr > 0:
        inner = ext / 2 - rr
        q = np.clip(p, -inner, inner)
        d = p - q
        nd = np.linalg.norm(d, axis=1, keepdims=True)
        p = q + rr * d / np.maximum(nd, 1e-12)
    if top_scale != 1.0:
        t = (p[:, 2] + ext[2] / 2) / ext[2]
        p[:, :2] *= (1 - (1 - top_scale) * t)[:, None]
    return _orient(p + np.asarray(centre, float), faces)


# =========================================================================== objects


def _place(vf, R=None, t=(0, 0, 0)):
    v, f = vf
    if R is not None:
        v = v @ np.asarray(R, float).T
    return v + np.asarray(t, float), f


def _rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _hollow_profile(outer: list, wall: float, bottom: float) -> np.ndarray:
    """Profile of an open vessel: up the outside (``outer`` (r, z) pairs, bottom first),
    over a rounded rim, down the inside (offset by ``wall``) to an inner floor at ``bottom``."""
    outer = np.asarray(outer, float)
    top_r, top_z = outer[-1]
    rim = _arc(wall / 2, top_z, 0, math.pi, 6, top_r - wall / 2)
    inner = outer[::-1].copy()
    inner[:, 0] -= wall
    inner = inner[inner[:, 1] >= bottom]
    inner[0, 1] = top_z
    return np.vstack([[0, 0], outer, rim[1:-1], inner, [inner[-1, 0] * 0.5, bottom], [0, bottom]])


def _mug(h):
    body = revolve(_hollow_profile([[0.039, 0], [0.040, 0.004], [0.040, 0.100]], 0.004, 0.007), h)
    a = np.linspace(-0.42 * math.pi, 0.42 * math.pi, 24)
    handle = np.stack([0.037 + 0.03 * np.cos(a), np.zeros_like(a), 0.052 + 0.034 * np.sin(a)], axis=1)
    return [body, tube(handle, 0.006, h)]


def _cup(h):
    return [revolve(_hollow_profile([[0.029, 0], [0.030, 0.004], [0.040, 0.090]], 0.003, 0.006), h)]


def _wineglass(h):
    prof = np.vstack([[0, 0], [0.036, 0], [0.037, 0.002], [0.034, 0.004], [0.006, 0.007],
                      [0.0042, 0.015], [0.0042, 0.085], [0.012, 0.095], [0.030, 0.110],
                      [0.040, 0.135], [0.041, 0.160], [0.037, 0.190],
                      [0.0355, 0.1915], [0.0345, 0.190],
                      [0.0385, 0.160], [0.0375, 0.135], [0.028, 0.112], [0.010, 0.099], [0, 0.097]])
    return [revolve(prof, h)]


def _bowl(h):
    z = np.linspace(0.004, 0.06, 12)
    wall = np.stack([0.045 + 0.035 * np.sqrt((z - 0.004) / 0.056), z], axis=1)
    outer = np.vstack([[0.040, 0], wall])
    return [revolve(_hollow_profile(outer, 0.004, 0.006), h)]


def _waterbottle(h):
    prof = [[0, 0], [0.031, 0], [0.033, 0.003], [0.033, 0.17], [0.027, 0.19], [0.014, 0.205],
            [0.014, 0.212], [0.016, 0.213], [0.016, 0.232], [0.013, 0.235], [0, 0.235]]
    return [revolve(prof, h)]


def _apple(h):
    a = np.linspace(-math.pi / 2, math.pi / 2, 40)
    r = 0.04 * (1 + 0.06 * np.cos(2 * a))
    prof = np.stack([r * np.cos(a), 0.037 + 0.037 * np.sin(a)], axis=1)
    prof[:, 1] -= 0.006 * np.exp(-((prof[:, 0]) / 0.01) ** 2) * np.sign(np.sin(a))  # dimples
    prof[0] = [0, prof[0, 1]]
    prof[-1] = [0, prof[-1, 1]]
    stem = tube(np.array([[0, 0, 0.060], [0.002, 0, 0.075], [0.004, 0, 0.083]]), 0.0022, h)
    return [revolve(prof, h), stem]


def _sphere_obj(r):
    return lambda h: [sphere(r, h)]


def _cylinder_obj(r, length):
    return lambda h: [cylinder(r, length, h)]


def _cube_obj(e):
    return lambda h: [box((e, e, e), h, round_radius=0.0015)]


def _pyramid_obj(base, height):
    return lambda h: [box((base, base, height), h, round_radius=0.001, top_scale=0.03)]


def _torus_obj(major, minor):
    return lambda h: [torus(major, minor, h)]


def _binoculars(h):
    parts = []
    for x in (-0.033, 0.033):
        parts.append(_place(_place(cylinder(0.026, 0.10, h), _rot("x", -90)), t=(x, -0.05, 0)))
        parts.append(_place(_place(cylinder(0.017, 0.035, h), _rot("x", -90)), t=(x, -0.078, 0)))
    parts.append(box((0.05, 0.05, 0.016), h, 0.004, centre=(0, -0.01, 0.0)))
    parts.append(_place(_place(cylinder(0.006, 0.05, h), _rot("x", -90)), t=(0, -0.04, 0.014)))
    return parts


def _camera(h):
    return [box((0.12, 0.065, 0.08), h, 0.008),
            _place(_place(cylinder(0.031, 0.055, h), _rot("x", 90)), t=(0.005, -0.0275, -0.002)),
            box((0.045, 0.04, 0.022), h, 0.004, centre=(-0.02, 0.0, 0.046)),
            _place(cylinder(0.007, 0.008, h), t=(0.035, 0.01, 0.039))]


def _fryingpan(h):
    outer = [[0.080, 0.0], [0.092, 0.004], [0.106, 0.030], [0.110, 0.045]]
    pan = revolve(_hollow_profile(outer, 0.004, 0.005), h)
    handle = tube(np.array([[0.100, 0, 0.035], [0.16, 0, 0.045], [0.28, 0, 0.055]]),
                  np.array([0.008, 0.011, 0.012]), h)
    return [pan, handle]


def _toothpaste(h):
    v, f = cylinder(0.019, 0.17, h)
    t = np.clip((v[:, 2] - 0.06) / 0.11, 0, 1) ** 1.2
    v = v.copy()
    v[:, 0] *= 1 + 0.45 * t
    v[:, 1] *= 1 - 0.85 * t
    cap = _place(cylinder(0.012, 0.02, h), t=(0, 0, -0.019))
    return [_place((v, f), _rot("y", 90)), _place(cap, _rot("y", 90))]


def _toothbrush(h):
    handle = box((0.14, 0.014, 0.011), h, 0.0045, centre=(-0.02, 0, 0))
    neck = box((0.04, 0.008, 0.007), h, 0.0034, centre=(0.068, 0, 0.0))
    head = box((0.03, 0.012, 0.009), h, 0.004, centre=(0.095, 0, 0.002))
    bristles = box((0.026, 0.010, 0.011), h, 0.0015, centre=(0.095, 0, 0.011))
    return [handle, neck, head, bristles]


def _elephant(h):
    parts = [ellipsoid((0.065, 0.042, 0.040), h, (0, 0, 0.07)),
             ellipsoid((0.032, 0.030, 0.030), h, (0.068, 0, 0.09))]
    for x in (-0.04, 0.04):
        for y in (-0.022, 0.022):
            parts.append(_place(cylinder(0.013, 0.06, h), t=(x, y, 0.0)))
    trunk = np.array([[0.09, 0, 0.085], [0.105, 0, 0.06], [0.11, 0, 0.035], [0.12, 0, 0.025]])
    parts.append(tube(trunk, np.array([0.010, 0.008, 0.006, 0.005]), h))
    for y in (-0.03, 0.03):
        parts.append(ellipsoid((0.008, 0.022, 0.025), h, (0.06, y, 0.095)))
    parts.append(tube(np.array([[-0.064, 0, 0.075], [-0.075, 0, 0.05]]), 0.003, h))
    return parts


def _hand(h):
    parts = [ellipsoid((0.048, 0.042, 0.016), h, (0, 0, 0.016))]
    fingers = [(0.045, 0.026, 0.07, 0.0085), (0.05, 0.009, 0.078, 0.009), (0.047, -0.009, 0.073, 0.0085),
               (0.042, -0.026, 0.058, 0.0075)]
    for x0, y0, length, r in fingers:
        parts.append(tube(np.array([[x0 - 0.01, y0, 0.017], [x0 + length * 0.6, y0 * 1.1, 0.016],
                                    [x0 + length, y0 * 1.15, 0.012]]), r, h))
    parts.append(tube(np.array([[-0.01, 0.035, 0.014], [0.025, 0.06, 0.012], [0.05, 0.072, 0.010]]),
                      0.010, h))
    parts.append(_place(_place(cylinder(0.022, 0.04, h), _rot("y", -90)), t=(-0.03, 0, 0.016)))
    return parts


def _banana(h):
    a = np.linspace(-0.55, 0.55, 20)
    R = 0.14
    path = np.stack([R * np.sin(a), np.zeros_like(a), R * (1 - np.cos(a))], axis=1)
    rad = 0.017 * np.sqrt(np.clip(1 - (a / 0.62) ** 2, 0.05, 1))
    return [tube(path, rad, h), tube(np.array([path[-1], path[-1] + [0.012, 0, 0.004]]), 0.004, h)]


def _flashlight(h):
    prof = [[0, 0], [0.015, 0], [0.016, 0.002], [0.016, 0.12], [0.022, 0.14], [0.022, 0.165],
            [0.020, 0.167], [0, 0.167]]
    v, f = revolve(prof, h)
    return [_place((v, f), _rot("y", 90))]


def _hammer(h):
    return [tube(np.array([[-0.15, 0, 0], [0.12, 0, 0]]), 0.013, h),
            box((0.03, 0.11, 0.028), h, 0.004, centre=(0.125, 0.01, 0))]


def _knife(h):
    blade = box((0.13, 0.022, 0.0025), h, 0.001, centre=(0.065, 0, -0.006))
    v, f = blade
    v = v.copy()
    tip = np.clip((v[:, 0] - 0.07) / 0.06, 0, 1)
    v[:, 1] = v[:, 1] - tip ** 2 * (v[:, 1] + 0.011) * 0.9
    return [(v, f), box((0.11, 0.022, 0.017), h, 0.006, centre=(-0.055, 0, 0))]


def _mouse(h):
    v, f = ellipsoid((0.058, 0.032, 0.03), h)
    v = v.copy()
    v[:, 2] = np.where(v[:, 2] < 0, v[:, 2] * 0.25, v[:, 2])
    v[:, 1] *= 1 - 0.15 * (v[:, 0] / 0.058)
    return [(v, f)]


def _phone(h):
    return [box((0.14, 0.07, 0.009), h, 0.004)]


def _stapler(h):
    base = box((0.16, 0.04, 0.016), h, 0.005, centre=(0, 0, 0.008))
    arm = box((0.15, 0.034, 0.02), h, 0.006, centre=(0.003, 0, 0.028))
    return [base, _place(arm, _rot("y", -3), t=(0, 0, 0.002))]


def _teapot(h):
    a = np.linspace(-math.pi / 2, math.pi / 2, 40)
    prof = np.stack([0.075 * np.cos(a), 0.06 + 0.06 * np.sin(a)], axis=1)
    prof = prof[prof[:, 1] >= 0.006]
    prof = np.vstack([[0, 0], [0.05, 0], prof[prof[:, 1] < 0.115], [0.03, 0.118], [0.006, 0.12],
                      [0.006, 0.135], [0, 0.137]])
    body = revolve(prof, h)
    spout = tube(np.array([[0.06, 0, 0.05], [0.095, 0, 0.08], [0.115, 0, 0.11]]),
                 np.array([0.014, 0.010, 0.007]), h)
    a = np.linspace(0.35 * math.pi, 1.65 * math.pi, 24)
    handle = np.stack([-0.072 + 0.035 * np.cos(a), np.zeros_like(a), 0.065 + 0.035 * np.sin(a)], axis=1)
    return [body, spout, tube(handle, 0.0065, h), sphere(0.012, h, (0, 0, 0.135))]


def _airplane(h):
    return [tube(np.array([[-0.11, 0, 0.03], [0.11, 0, 0.03]]), np.array([0.012, 0.016]), h),
            box((0.045, 0.2, 0.006), h, 0.0025, centre=(0.01, 0, 0.028)),
            box((0.025, 0.07, 0.005), h, 0.002, centre=(-0.1, 0, 0.03)),
            box((0.03, 0.005, 0.035), h, 0.002, centre=(-0.1, 0, 0.048))]


def _alarmclock(h):
    body = _place(_place(cylinder(0.05, 0.04, h), _rot("x", 90)), t=(0, 0.02, 0.062))
    parts = [body]
    for x in (-0.03, 0.03):
        parts.append(sphere(0.018, h, (x, 0, 0.115)))
        parts.append(tube(np.array([[x, 0, 0.02], [x * 1.5, 0, 0.0]]), 0.005, h))
    return parts


def _doorknob(h):
    prof = [[0, 0], [0.03, 0], [0.031, 0.008], [0.009, 0.012], [0.009, 0.045], [0.026, 0.055],
            [0.030, 0.07], [0.024, 0.085], [0, 0.088]]
    return [revolve(prof, h)]


def _eyeglasses(h):
    parts = []
    for x in (-0.033, 0.033):
        a = 2 * math.pi * np.arange(64) / 64
        loop = np.stack([x + 0.025 * np.cos(a), np.zeros(64), 0.02 + 0.017 * np.sin(a)], axis=1)
        parts.append(tube(loop, 0.0025, h, closed=True))
        parts.append(tube(np.array([[x * 2.2, 0.0, 0.03], [x * 2.3, 0.11, 0.03], [x * 2.3, 0.135, 0.012]]),
                          0.002, h))
    parts.append(tube(np.array([[-0.009, 0, 0.03], [0, 0, 0.034], [0.009, 0, 0.03]]), 0.0025, h))
    return parts


def _flute(h):
    return [tube(np.array([[-0.17, 0, 0], [0.17, 0, 0]]), 0.0105, h)]


def _gamecontroller(h):
    return [box((0.1, 0.05, 0.03), h, 0.012),
            ellipsoid((0.025, 0.03, 0.015), h, (-0.045, -0.025, 0)),
            ellipsoid((0.025, 0.03, 0.015), h, (0.045, -0.025, 0))]


def _headphones(h):
    a = np.linspace(0.05 * math.pi, 0.95 * math.pi, 30)
    band = np.stack([0.075 * np.cos(a), np.zeros_like(a), 0.02 + 0.075 * np.sin(a)], axis=1)
    cups = [_place(_place(cylinder(0.035, 0.03, h), _rot("y", 90)), t=(x, 0, 0.035)) for x in (-0.1, 0.07)]
    return [tube(band, 0.006, h)] + cups


def _lightbulb(h):
    a = np.linspace(-0.25 * math.pi, math.pi / 2, 30)
    bulb = np.stack([0.03 * np.cos(a), 0.06 + 0.03 * np.sin(a)], axis=1)
    prof = np.vstack([[0, 0], [0.008, 0], [0.013, 0.005], [0.013, 0.028], [0.016, 0.032],
                      bulb[bulb[:, 1] > 0.04], [0, 0.09]])
    return [_place(revolve(prof, h), _rot("y", 90))]


def _piggybank(h):
    parts = [ellipsoid((0.075, 0.055, 0.055), h, (0, 0, 0.08))]
    for x in (-0.04, 0.04):
        for y in (-0.03, 0.03):
            parts.append(_place(cylinder(0.012, 0.04, h), t=(x, y, 0)))
    parts.append(_place(_place(cylinder(0.02, 0.02, h), _rot("y", 90)), t=(0.07, 0, 0.085)))
    for y in (-0.025, 0.025):
        parts.append(ellipsoid((0.012, 0.012, 0.018), h, (0.045, y, 0.13)))
    return parts


def _rubberduck(h):
    return [ellipsoid((0.05, 0.038, 0.03), h, (0, 0, 0.03)),
            sphere(0.026, h, (0.028, 0, 0.078)),
            ellipsoid((0.018, 0.012, 0.006), h, (0.058, 0, 0.074))]


def _scissors(h):
    parts = []
    for y in (-0.017, 0.017):
        a = 2 * math.pi * np.arange(48) / 48
        loop = np.stack([-0.055 + 0.022 * np.cos(a), y + 0.014 * np.sin(a), np.zeros(48)], axis=1)
        parts.append(tube(loop, 0.0035, h, closed=True))
        parts.append(tube(np.array([[-0.033, y * 0.7, 0], [0.0, y * 0.05, 0.0]]), 0.0035, h))
    for d in (-1, 1):
        parts.append(_place(box((0.09, 0.012, 0.0025), h, 0.001), _rot("z", d * 4), t=(0.045, d * 0.002, 0)))
    return parts


def _stamp(h):
    prof = [[0, 0], [0.022, 0], [0.022, 0.014], [0.008, 0.018], [0.007, 0.05], [0.015, 0.06],
            [0.016, 0.072], [0.01, 0.08], [0, 0.081]]
    return [revolve(prof, h, sections=None)]


def _stanfordbunny(h):
    return [ellipsoid((0.055, 0.04, 0.042), h, (-0.01, 0, 0.042)),
            sphere(0.027, h, (0.045, 0, 0.075)),
            ellipsoid((0.008, 0.012, 0.03), h, (0.035, -0.012, 0.115)),
            ellipsoid((0.008, 0.012, 0.03), h, (0.04, 0.014, 0.112)),
            sphere(0.012, h, (-0.068, 0, 0.05))]


def _train(h):
    parts = [box((0.16, 0.05, 0.04), h, 0.004, centre=(0, 0, 0.035)),
             box((0.05, 0.05, 0.04), h, 0.004, centre=(-0.05, 0, 0.075)),
             _place(cylinder(0.009, 0.03, h), t=(0.05, 0, 0.05))]
    for x in (-0.05, 0.0, 0.05):
        for y in (-0.027, 0.027):
            parts.append(_place(_place(cylinder(0.014, 0.008, h), _rot("x", 90)), t=(x, y + 0.004, 0.014)))
    return parts


def _watch(h):
    a = 2 * math.pi * np.arange(64) / 64
    band = np.stack([0.032 * np.cos(a), np.zeros(64), 0.032 + 0.028 * np.sin(a)], axis=1)
    v, f = tube(band, 0.006, h, closed=True)
    v = v.copy()
    v[:, 1] *= 2.0
    face = _place(_place(cylinder(0.02, 0.011, h), _rot("x", 0)), t=(0, 0, 0.058))
    return [(v, f), face]


_BUILDERS: dict[str, Callable[[float], list]] = {
    "airplane": _airplane, "alarmclock": _alarmclock, "apple": _apple, "banana": _banana,
    "binoculars": _binoculars, "bowl": _bowl, "camera": _camera,
    "cubelarge": _cube_obj(0.10), "cubemedium": _cube_obj(0.07), "cubesmall": _cube_obj(0.05),
    "cup": _cup, "cylinderlarge": _cylinder_obj(0.04, 0.14), "cylindermedium": _cylinder_obj(0.03, 0.10),
    "cylindersmall": _cylinder_obj(0.02, 0.06), "doorknob": _doorknob, "elephant": _elephant,
    "eyeglasses": _eyeglasses, "flashlight": _flashlight, "flute": _flute, "fryingpan": _fryingpan,
    "gamecontroller": _gamecontroller, "hammer": _hammer, "hand": _hand, "headphones": _headphones,
    "knife": _knife, "lightbulb": _lightbulb, "mouse": _mouse, "mug": _mug, "phone": _phone,
    "piggybank": _piggybank, "pyramidlarge": _pyramid_obj(0.10, 0.09),
    "pyramidmedium": _pyramid_obj(0.075, 0.07), "pyramidsmall": _pyramid_obj(0.05, 0.045),
    "rubberduck": _rubberduck, "scissors": _scissors, "spherelarge": _sphere_obj(0.06),
    "spheremedium": _sphere_obj(0.04), "spheresmall": _sphere_obj(0.025), "stamp": _stamp,
    "stanfordbunny": _stanfordbunny, "stapler": _stapler, "teapot": _teapot, "toothbrush": _toothbrush,
    "toothpaste": _toothpaste, "toruslarge": _torus_obj(0.055, 0.02), "torusmedium": _torus_obj(0.04, 0.015),
    "torussmall": _torus_obj(0.03, 0.01), "train": _train, "watch": _watch, "waterbottle": _waterbottle,
    "wineglass": _wineglass,
}
assert set(_BUILDERS) == set(OBJECT_NAMES)

#: Grasp hints: (site in the builder's frame, approach mode). Mode "side": the palm comes
#: horizontally at the site; "top": from above. Objects not listed: bounding-box centre,
#: "side" when the object is tall, else "top".
_SITES: dict[str, tuple[tuple[float, float, float], str]] = {
    "mug": ((0.0, 0.0, 0.055), "side"),
    "cup": ((0.0, 0.0, 0.05), "side"),
    "wineglass": ((0.0, 0.0, 0.06), "side"),
    "waterbottle": ((0.0, 0.0, 0.11), "side"),
    "fryingpan": ((0.2, 0.0, 0.05), "top"),
    "hammer": ((-0.06, 0.0, 0.0), "top"),
    "knife": ((-0.055, 0.0, 0.0), "top"),
    "toothbrush": ((-0.03, 0.0, 0.0), "top"),
    "teapot": ((0.0, 0.0, 0.07), "side"),
    "flute": ((-0.05, 0.0, 0.0), "top"),
}


def _assemble(parts: list) -> tuple[np.ndarray, np.ndarray]:
    vs, fs, n = [], [], 0
    for v, f in parts:
        vs.append(np.asarray(v, float))
        fs.append(np.asarray(f, np.int64) + n)
        n += len(v)
    return np.vstack(vs), np.vstack(fs)


def _build(name: str, h: float) -> tuple[np.ndarray, np.ndarray]:
    v, f = _assemble(_BUILDERS[name](h))
    return v, f


@functools.lru_cache(maxsize=None)
def _built(name: str, full_size: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices float32-valued float64, faces int64, centring offset) for ``name``."""
    if name not in _BUILDERS:
        raise KeyError(f"unknown object {name!r}; known: {', '.join(OBJECT_NAMES)}")
    target, (lo, hi) = (FULL_TARGET, FULL_RANGE) if full_size else (SMALL_TARGET, SMALL_RANGE)
    h = 0.01
    v, f = _build(name, h)
    for _ in range(6):
        if abs(len(v) - target) < 0.15 * target:
            break
        h *= math.sqrt(len(v) / target)
        v, f = _build(name, h)
    if not lo <= len(v) <= hi:  # pragma: no cover - guarded by the tests
        raise RuntimeError(f"{name}: {len(v)} vertices, outside {lo}-{hi}")
    lo_c, hi_c = v.min(0), v.max(0)
    offset = (lo_c + hi_c) / 2
    v = (v - offset).astype(np.float32).astype(np.float64)
    if len(np.unique(np.round(v, 7), axis=0)) != len(v):  # pragma: no cover - guarded by the tests
        raise RuntimeError(f"{name}: coincident vertices")
    return v, f, offset


def object_mesh(name: str, full_size: bool = False) -> trimesh.Trimesh:
    """The synthetic contact mesh of GRAB object ``name`` (local frame, z up, metres).

    Deterministic (no randomness); ~2.5k vertices, or ~30k with ``full_size``.
    """
    v, f, _ = _built(name, bool(full_size))
    return trimesh.Trimesh(vertices=v.copy(), faces=f.copy(), process=False)


def grasp_hint(name: str) -> tuple[np.ndarray, str]:
    """``(site (3,), mode)``: a grasp site in the mesh's local frame and ``"side"`` or ``"top"``."""
    v, _, offset = _built(name, False)
    if name in _SITES:
        site, mode = _SITES[name]
        return np.asarray(site, float) - offset, mode
    ext = v.max(0) - v.min(0)
    mode = "side" if ext[2] >= 0.07 and ext[2] >= 0.6 * max(ext[0], ext[1]) else "top"
    return np.zeros(3), mode


@functools.lru_cache(maxsize=None)
def _samples(name: str, n: int, full_size: bool) -> tuple[np.ndarray, np.ndarray]:
    import zlib

    from hoidata.objects import sample_surface

    v, f, _ = _built(name, full_size)
    return sample_surface(v, f, n, zlib.crc32(name.encode()))


def surface_samples(name: str, n: int = 20000, full_size: bool = False, return_normals: bool = False):
    """``(n, 3)`` area-weighted points on the mesh surface (local frame), seeded by the name;
    with ``return_normals`` also their (outward, unit) face normals."""
    pts, nrm = _samples(name, int(n), bool(full_size))
    return (pts.copy(), nrm.copy()) if return_normals else pts.copy()


def table_mesh(extents=(1.2, 0.8, 0.04)) -> trimesh.Trimesh:
    """GRAB's ``table.ply`` stand-in: a box whose top face is at local z = 0."""
    v, f = box(extents, 0.2, round_radius=0.0, centre=(0, 0, -extents[2] / 2))
    v = v.astype(np.float32).astype(np.float64)
    return trimesh.Trimesh(vertices=v, faces=f, process=False)
