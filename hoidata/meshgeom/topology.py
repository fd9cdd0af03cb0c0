"""Mesh topology and input checks: directed edges, closedness (every directed edge matched by
its reverse), sealing MANO's open wrist, finite coordinates.

``faces (F,3)`` int vertex ids; ``verts (V,3)`` or ``(N,V,3)`` metres.
"""

from __future__ import annotations

import numpy as np

from ..cache import BoundedCache, array_digest
from ..mano import WRIST_RING_IDS

__all__ = ["directed_edges", "is_closed", "faces_closed", "seal_wrist", "check_finite"]

_CLOSED_CACHE = BoundedCache(64)


def directed_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All directed edges of ``faces (F,3)``: ``(3F,)`` tails and heads, local edge order
    (v0->v1, v1->v2, v2->v0) face by face."""
    f = np.asarray(faces, dtype=np.int64)
    return f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)


def _unmatched_directed_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges ``(u, v)`` whose count exceeds that of ``(v, u)`` (with multiplicity);
    empty for a closed mesh."""
    u, v = directed_edges(faces)
    n = int(max(u.max(initial=-1), v.max(initial=-1))) + 1
    fwd = u * n + v
    keys, counts = np.unique(fwd, return_counts=True)
    rev = (keys % n) * n + keys // n
    pos = np.searchsorted(keys, rev)
    pos_c = np.minimum(pos, len(keys) - 1)
    rev_counts = np.where((pos < len(keys)) & (keys[pos_c] == rev), counts[pos_c], 0)
    excess = counts - rev_counts
    sel = excess > 0
    keys = np.repeat(keys[sel], excess[sel])
    return keys // n, keys % n


def is_closed(faces: np.ndarray) -> bool:
    """Whether every directed edge of ``faces (F,3)`` is matched by its reverse (with multiplicity)."""
    return _unmatched_directed_edges(faces)[0].size == 0


def faces_closed(faces: np.ndarray) -> bool:
    """:func:`is_closed`, kept per process for the last 64 face arrays asked about."""
    f = np.asarray(faces, dtype=np.int64)
    return _CLOSED_CACHE.get(array_digest(f), lambda: is_closed(f))


def check_finite(name: str, a: np.ndarray) -> None:
    """A ``ValueError`` naming ``name`` when ``a`` holds NaN or inf."""
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds non-finite values (NaN/inf frames must be dropped first)")


def seal_wrist(verts: np.ndarray, faces: np.ndarray, ring=WRIST_RING_IDS) -> tuple[np.ndarray, np.ndarray]:
    """Close MANO's open wrist with a fan around one new centre vertex.

    Parameters
    ----------
    verts : ``(V, 3)`` or ``(N, V, 3)`` vertices (V = 778 for MANO).
    faces : ``(F, 3)`` faces (F = 1538 for MANO), any consistent winding (right or mirrored left).
    ring : the vertex ids of the hole (any order; default MANO's 16 wrist ids).

    Returns
    -------
    verts2 : ``(V+1, 3)`` / ``(N, V+1, 3)``: the centre (mean of the ring, per frame) appended
        at index ``V``.
    faces2 : ``(F + len(ring), 3)``: for every boundary edge ``a -> b`` of ``faces`` between ring
        vertices, the face ``(b, a, centre)``, which holds the reversed edge and so is wound like
        its neighbour. The ring order and orientation come from the boundary edges, not from the
        order of ``ring``; the new faces follow the loop starting at ``ring[0]``.
    """
    v = np.asarray(verts)
    f = np.asarray(faces)
    ring_ids = np.asarray(ring, dtype=np.int64).ravel()
    k = ring_ids.size
    if k < 3 or np.unique(ring_ids).size != k:
        raise ValueError("ring must hold at least 3 distinct vertex ids")
    if v.shape[-1] != 3 or v.ndim not in (2, 3):
        raise ValueError(f"verts must be (V,3) or (N,V,3), got {v.shape}")
    n_v = v.shape[-2]
    tails, heads = _unmatched_directed_edges(f)
    in_ring = np.isin(tails, ring_ids) & np.isin(heads, ring_ids)
    tails, heads = tails[in_ring], heads[in_ring]
    if tails.size != k or np.unique(tails).size != k or not np.array_equal(np.sort(tails), np.sort(ring_ids)):
        raise ValueError(f"the ring vertices do not bound one hole of {k} boundary edges "
                         f"(found {tails.size} boundary edges among them)")
    nxt = dict(zip(tails.tolist(), heads.tolist()))
    loop = [int(ring_ids[0])]
    for _ in range(k - 1):
        loop.append(nxt[loop[-1]])
    if nxt[loop[-1]] != loop[0] or len(set(loop)) != k:
        raise ValueError("the boundary edges of the ring vertices do not form a single loop")
    a = np.array(loop, dtype=np.int64)
    b = np.roll(a, -1)  # boundary edge a -> b exists in faces
    fan = np.stack([b, a, np.full(k, n_v, dtype=np.int64)], axis=1).astype(f.dtype, copy=False)
    centre = v[..., ring_ids, :].mean(axis=-2, keepdims=True)
    return np.concatenate([v, centre.astype(v.dtype, copy=False)], axis=-2), np.concatenate([f, fan], axis=0)
