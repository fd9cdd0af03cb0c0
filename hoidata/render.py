"""Offscreen rendering of hand/object meshes without a display: numpy + Pillow only.

A software z-buffer rasteriser with an orthographic camera, Lambert shading (light
fixed relative to the camera) and per-vertex colours. A *mesh* is a tuple
``(verts (V, 3) float metres, faces (F, 3) int, rgb (3,) 0-255, vertex_colors (V, 3) uint8 or None)``;
a *panel* is a list of meshes drawn together.

Rasterisation is vectorised: for a batch of triangles every pixel of every triangle's
screen bounding box is enumerated at once (``np.repeat``), tested with barycentric
coordinates and resolved against the depth buffer, so a ~1.5k-triangle hand plus a
~5k-triangle object renders in tens of milliseconds at 640x480.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np

VIEWS = {"front": (0.0, 0.0), "side": (90.0, 0.0), "top": (0.0, 90.0)}
LIGHT_CAM = np.array([-0.35, 0.5, 0.8])  # towards the light, camera frame (x right, y up, z to the viewer)
AMBIENT, DIFFUSE = 0.35, 0.65
MARGIN = 0.08  # fraction of the image left free on each side
_BATCH_PIXELS = 1_000_000  # candidate pixels per vectorised batch (memory bound)


def _normalise_mesh(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    verts, faces, rgb = mesh[0], mesh[1], mesh[2]
    vc = mesh[3] if len(mesh) > 3 else None
    verts = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    rgb = np.asarray(rgb, dtype=np.float64).reshape(3)
    if vc is not None:
        vc = np.asarray(vc, dtype=np.float64).reshape(-1, 3)
        if len(vc) != len(verts):
            raise ValueError(f"vertex_colors has {len(vc)} rows for {len(verts)} vertices")
    return verts, faces, rgb, vc


def _is_mesh(x) -> bool:
    return isinstance(x, (tuple, list)) and 3 <= len(x) <= 4 and isinstance(x[0], np.ndarray) and x[0].ndim == 2


def camera_basis(view) -> np.ndarray:
    """Rows: camera right, up, towards-viewer, in world coordinates (world y is up).

    ``view`` is ``"front"`` (looking along -z), ``"side"`` (from +x), ``"top"`` (from +y)
    or ``(azimuth_deg, elevation_deg)``.
    """
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"view {view!r}: one of {', '.join(VIEWS)} or (azimuth_deg, elevation_deg)")
        az, el = VIEWS[view]
    else:
        az, el = (float(v) for v in view)
    a, e = np.radians(az), np.radians(el)
    back = np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
    up = np.array([0.0, 1.0, 0.0])
    if abs(back @ up) > 0.999:  # looking straight down/up: world -z is screen up
        up = np.array([-np.sin(a), 0.0, -np.cos(a)]) * np.sign(back[1])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    cam_up = np.cross(back, right)
    return np.stack([right, cam_up, back])


def mesh_bounds(meshes) -> np.ndarray:
    """``(2, 3)`` joint axis-aligned bounding box (min, max) of the meshes' vertices."""
    pts = [np.asarray(m[0], dtype=np.float64).reshape(-1, 3) for m in meshes]
    pts = [p[np.isfinite(p).all(axis=1)] for p in pts]
    pts = [p for p in pts if len(p)]
    if not pts:
        return np.array([[-0.1] * 3, [0.1] * 3])
    allp = np.concatenate(pts)
    return np.stack([allp.min(axis=0), allp.max(axis=0)])


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area-weighted
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(n, 1e-20)


def render_frame(meshes: Sequence, width: int = 640, height: int = 480, view="front",
                 background=(255, 255, 255), bounds: np.ndarray | None = None,
                 margin: float = MARGIN) -> np.ndarray:
    """Render ``meshes`` to an ``(height, width, 3) uint8`` image.

    The orthographic camera looks at the centre of the joint bounding box of the meshes
    (or of ``bounds``, a ``(2, 3)`` min/max box, to share one camera between images) and
    is scaled so that the box's projection fits the image with ``margin`` on each side.
    Deterministic: the same input gives the same bytes.
    """
    W, H = int(width), int(height)
    img = np.empty((H, W, 3), dtype=np.float64)
    img[:] = np.asarray(background, dtype=np.float64).reshape(3)
    meshes = [_normalise_mesh(m) for m in meshes]
    meshes = [m for m in meshes if len(m[0]) and len(m[1])]
    if not meshes:
        return img.astype(np.uint8)
    basis = camera_basis(view)
    box = np.asarray(bounds, dtype=np.float64) if bounds is not None else mesh_bounds(meshes)
    corners = np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pc = corners @ basis.T
    lo, hi = pc.min(axis=0), pc.max(axis=0)
    centre = (lo + hi) / 2
    ext = np.maximum(hi - lo, 1e-6)
    usable = max(1e-6, 1.0 - 2.0 * margin)
    scale = min(W * usable / ext[0], H * usable / ext[1])

    # concatenate all meshes into one triangle soup (camera space)
    vs, fs, vcols, vnorms = [], [], [], []
    base = 0
    for v, f, rgb, vc in meshes:
        good = (f >= 0).all(axis=1) & (f < len(v)).all(axis=1)
        f = f[good]
        vn = _vertex_normals(v, f)
        vs.append(v)
        fs.append(f + base)
        vcols.append(vc if vc is not None else np.broadcast_to(rgb, v.shape))
        vnorms.append(vn)
        base += len(v)
    v = np.concatenate(vs)
    f = np.concatenate(fs)
    col = np.concatenate(vcols).astype(np.float64)
    vn = np.concatenate(vnorms) @ basis.T
    pv = v @ basis.T
    sx = W / 2 + (pv[:, 0] - centre[0]) * scale  # pixel coordinates, pixel centres at i + 0.5
    sy = H / 2 - (pv[:, 1] - centre[1]) * scale
    sz = pv[:, 2]  # larger = closer to the viewer

    light = LIGHT_CAM / np.linalg.norm(LIGHT_CAM)
    vshade = AMBIENT + DIFFUSE * np.abs(vn @ light)  # two-sided: winding need not be consistent

    X, Y, Z = sx[f], sy[f], sz[f]  # (F, 3)
    ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1) & np.isfinite(Z).all(1)
    area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
    ok &= np.abs(area) > 1e-12
    x0 = np.floor(np.nan_to_num(X.min(1)) - 0.5).astype(np.int64)
    x1 = np.ceil(np.nan_to_num(X.max(1)) - 0.5).astype(np.int64)
    y0 = np.floor(np.nan_to_num(Y.min(1)) - 0.5).astype(np.int64)
    y1 = np.ceil(np.nan_to_num(Y.max(1)) - 0.5).astype(np.int64)
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, W - 1), np.minimum(y1, H - 1)
    ok &= (x1 >= x0) & (y1 >= y0)
    tri = np.flatnonzero(ok)
    bw = (x1 - x0 + 1)[tri]
    bh = (y1 - y0 + 1)[tri]
    counts = bw * bh

    # barycentric coordinates as affine functions of the pixel offset (ox, oy) inside each
    # triangle's bounding box: l_k = e_k + b_k ox + c_k oy (rows of 1-D arrays: fast gathers)
    Xt, Yt, At = X[tri], Y[tri], area[tri]
    ex, ey = x0[tri] + 0.5, y0[tri] + 0.5
    e, bx, cy_ = [], [], []
    for k in range(2):
        i, j = (k + 1) % 3, (k + 2) % 3
        b = (Yt[:, i] - Yt[:, j]) / At
        c = (Xt[:, j] - Xt[:, i]) / At
        a = (Xt[:, i] * Yt[:, j] - Xt[:, j] * Yt[:, i]) / At
        e.append((a + b * ex + c * ey).astype(np.float32))
        bx.append(b.astype(np.float32))
        cy_.append(c.astype(np.float32))
    Zt = [Z[tri, k].astype(np.float32) for k in range(3)]
    bx0, by0 = x0[tri].astype(np.int32), y0[tri].astype(np.int32)
    bw32 = bw.astype(np.int32)
    tol = np.float32(-1e-5)

    zbuf = np.full(H * W, -np.inf, dtype=np.float32)
    tri_buf = np.full(H * W, -1, dtype=np.int64)
    bary_buf = np.zeros((H * W, 2), dtype=np.float32)

    # batches of triangles whose bounding boxes hold at most _BATCH_PIXELS pixels in all
    cum = np.cumsum(counts)
    start = 0
    while start < len(tri):
        limit = (cum[start - 1] if start else 0) + _BATCH_PIXELS
        stop = max(start + 1, int(np.searchsorted(cum, limit, side="right")))
        c = counts[start:stop]
        rep = np.repeat(np.arange(start, stop, dtype=np.int32), c)
        off = np.arange(len(rep), dtype=np.int32) - np.repeat((np.cumsum(c) - c).astype(np.int32), c)
        w = bw32[rep]
        oy = off // w
        ox = off - oy * w
        fx, fy = ox.astype(np.float32), oy.astype(np.float32)
        l0 = e[0][rep] + bx[0][rep] * fx + cy_[0][rep] * fy
        l1 = e[1][rep] + bx[1][rep] * fx + cy_[1][rep] * fy
        inside = (l0 >= tol) & (l1 >= tol) & ((np.float32(1) - l0 - l1) >= tol)
        if inside.any():
            ti = rep[inside]
            l0, l1 = l0[inside], l1[inside]
            pix = (by0[ti] + oy[inside]) * W + bx0[ti] + ox[inside]
            depth = Zt[2][ti] + l0 * (Zt[0][ti] - Zt[2][ti]) + l1 * (Zt[1][ti] - Zt[2][ti])
            np.maximum.at(zbuf, pix, depth)
            win = depth >= zbuf[pix]  # nearest so far (ties: one of them, deterministically)
            pw = pix[win]
            tri_buf[pw] = ti[win]
            bary_buf[pw, 0] = l0[win]
            bary_buf[pw, 1] = l1[win]
        start = stop

    filled = np.flatnonzero(tri_buf >= 0)
    fv = f[tri[tri_buf[filled]]]
    l0 = np.clip(bary_buf[filled, 0], 0, 1).astype(np.float64)[:, None]
    l1 = np.clip(bary_buf[filled, 1], 0, 1).astype(np.float64)[:, None]
    l2 = np.clip(1.0 - l0 - l1, 0, 1)
    shaded = col * vshade[:, None]  # Gouraud: shade per vertex, interpolate the colour
    colour = l0 * shaded[fv[:, 0]] + l1 * shaded[fv[:, 1]] + l2 * shaded[fv[:, 2]]
    colour /= l0 + l1 + l2
    img.reshape(-1, 3)[filled] = colour
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _font(size: int = 14):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def label_image(img: np.ndarray, text: str, *, size: int = 13) -> np.ndarray:
    """``img`` with ``text`` written in its top-left corner (dark text on a light box)."""
    from PIL import Image, ImageDraw

    if not text:
        return img
    im = Image.fromarray(np.ascontiguousarray(img))
    d = ImageDraw.Draw(im)
    font = _font(size)
    lines = text.split("\n")
    y = 3
    for line in lines:
        box = d.textbbox((5, y), line, font=font)
        d.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(245, 245, 245))
        d.text((5, y), line, fill=(20, 20, 20), font=font)
        y = box[3] + 3
    return np.asarray(im)


def _cell_labels(labels, rows: int, cols: int) -> list[list[str]]:
    if labels is None:
        return [[""] * cols for _ in range(rows)]
    labels = list(labels)
    if labels and all(isinstance(x, str) for x in labels):  # one per column
        if len(labels) != cols:
            raise ValueError(f"{len(labels)} labels for {cols} columns")
        return [list(labels) for _ in range(rows)]
    if len(labels) != rows or any(len(r) != cols for r in labels):
        raise ValueError("labels: one string per column, or rows x columns strings")
    return [[str(x) for x in r] for r in labels]


def _panels(row) -> list[list]:
    """A row/frame given as one panel (list of meshes) or as a list of panels."""
    row = list(row)
    if row and _is_mesh(row[0]):
        return [row]
    return [list(p) for p in row]


def compose_grid(cells: list[list[np.ndarray]], border=(200, 200, 200)) -> np.ndarray:
    """Tile equally sized images (rows x columns) into one, with a 1-pixel border per cell."""
    rows = []
    for r in cells:
        imgs = []
        for c in r:
            c = c.copy()
            c[0, :], c[-1, :], c[:, 0], c[:, -1] = border, border, border, border
            imgs.append(c)
        rows.append(np.concatenate(imgs, axis=1))
    return np.concatenate(rows, axis=0)


def render_grid(frames_meshes, labels=None, *, width: int = 480, height: int = 360, view="front",
                background=(255, 255, 255), bounds=None) -> np.ndarray:
    """The grid image as an array: rows = ``frames_meshes``, columns = the panels of each row.

    ``frames_meshes[r]`` is a list of panels (each a list of meshes), or a single panel.
    ``labels``: one string per column, or ``rows x columns`` strings (``\\n`` for lines).
    ``bounds``: None (each row fits its own panels jointly, so the columns of a row share
    a camera), or a ``(2, 3)`` box, or one box per row.
    """
    rows = [_panels(r) for r in frames_meshes]
    if not rows:
        raise ValueError("no rows to render")
    cols = len(rows[0])
    if any(len(r) != cols for r in rows):
        raise ValueError("every row needs the same number of panels")
    lab = _cell_labels(labels, len(rows), cols)
    cells = []
    for ri, r in enumerate(rows):
        if bounds is None:
            b = mesh_bounds([m for p in r for m in p])
        else:
            b = np.asarray(bounds, dtype=np.float64)
            b = b[ri] if b.ndim == 3 else b
        cells.append([label_image(render_frame(p, width, height, view, background, bounds=b), lab[ri][ci])
                      for ci, p in enumerate(r)])
    return compose_grid(cells)


def render_sequence_png(path, frames_meshes, labels=None, *, width: int = 480, height: int = 360,
                        view="front", background=(255, 255, 255), bounds=None) -> dict:
    """Render a grid (rows = frames, columns = views) and save it as PNG at ``path``.

    See :func:`render_grid` for the arguments. Returns ``{"path", "bytes", "width", "height"}``;
    the image is ``columns * width`` by ``rows * height`` pixels.
    """
    from PIL import Image

    grid = render_grid(frames_meshes, labels, width=width, height=height, view=view,
                       background=background, bounds=bounds)
    path = os.fspath(path)
    Image.fromarray(grid).save(path, format="PNG", optimize=True)
    return {"path": path, "bytes": os.path.getsize(path), "width": int(grid.shape[1]), "height": int(grid.shape[0])}


def render_gif(path, frames_meshes, fps: float = 10, *, labels=None, width: int = 480, height: int = 360,
               view="front", background=(255, 255, 255), bounds=None, loop: int = 0) -> dict:
    """An animated GIF: one frame per item of ``frames_meshes``.

    Each item is one panel (list of meshes) or a list of panels drawn side by side.
    ``labels``: one string per panel, or one list per frame. ``bounds``: None (a single
    camera fitted to every frame's meshes, so the animation does not jump), a ``(2, 3)``
    box, or one box per frame. Pillow merges consecutive identical frames (their
    durations add up), so the GIF may have fewer frames than given when nothing moves.
    Returns ``{"path", "bytes", "width", "height", "frames"}``.
    """
    from PIL import Image

    frames = [_panels(fr) for fr in frames_meshes]
    if not frames:
        raise ValueError("no frames to render")
    if bounds is None:
        bounds = mesh_bounds([m for fr in frames for p in fr for m in p])
    b = np.asarray(bounds, dtype=np.float64)
    images = []
    for i, fr in enumerate(frames):
        lab = _cell_labels(labels[i] if labels is not None and not isinstance(labels[0], str) else labels,
                           1, len(fr))[0]
        bi = b[i] if b.ndim == 3 else b
        cells = [label_image(render_frame(p, width, height, view, background, bounds=bi), lab[ci])
                 for ci, p in enumerate(fr)]
        images.append(Image.fromarray(compose_grid([cells])))
    path = os.fspath(path)
    duration = max(1, int(round(1000.0 / fps)))
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=duration,
                   loop=loop, optimize=False, disposal=1)
    with Image.open(path) as im:
        n = getattr(im, "n_frames", 1)
    return {"path": path, "bytes": os.path.getsize(path), "width": images[0].width,
            "height": images[0].height, "frames": int(n)}
