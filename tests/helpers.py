"""Independent re-implementations shared by the tests (plain numpy/smplx, not hoi's code)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

WRIST = [108, 79, 78, 121, 214, 215, 279, 239, 234, 92, 38, 122, 118, 117, 119, 120]
TIPS = [745, 317, 444, 556, 673]
LEFT_LABELS = [21] + list(range(26, 41))
RIGHT_LABELS = [22] + list(range(41, 56))


def tree_digest(path: Path) -> dict[str, str]:
    """sha256 of every file under a store (the ledger aside: it is gone when complete)."""
    out = {}
    for p in sorted(path.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(path))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def make_smplx_layers():
    """Independent MANO: smplx built from the generator's arrays (not from our loader)."""
    import smplx
    from smplx.utils import Struct

    from hoidata.synth.hand_model import build_hand_arrays

    layers = {}
    for side in ("right", "left"):
        arr = build_hand_arrays(side, seed=0)
        arr["shapedirs"] = np.asarray(arr["shapedirs"])
        layers[side] = smplx.MANO("unused", is_rhand=side == "right", data_struct=Struct(**arr), use_pca=True,
                                  num_pca_comps=24, flat_hand_mean=True, batch_size=1)
    return layers


def raw_sequence(grab_root: Path, name: str) -> dict:
    d = np.load(grab_root / "grab" / f"{name}.npz", allow_pickle=True)
    return {k: d[k].item() if d[k].dtype == object else d[k] for k in d.files}


def smplx_forward(layer, template, go, hp, tr):
    import torch
    import trimesh

    v_t = np.asarray(trimesh.load(template, process=False).vertices, np.float32)
    layer.v_template = torch.tensor(v_t)
    n = len(go)
    with torch.no_grad():
        out = layer(global_orient=torch.tensor(go, dtype=torch.float32), hand_pose=torch.tensor(hp, dtype=torch.float32),
                    transl=torch.tensor(tr, dtype=torch.float32), betas=torch.zeros(n, 10))
    verts = out.vertices.numpy()
    return verts, np.concatenate([out.joints.numpy(), verts[:, TIPS]], axis=1)




# --------------------------------------------------------------------------- HO3D

#: Evaluation frame ids the session's synthetic HO3D root leaves out of evaluation.txt
#: (conftest ``ho3d_root``): two inside the approach-and-hold motion, one near the end.
HO3D_EVAL_UNLISTED = (150, 151, 290)


def ho3d_meta(root: Path, split: str, seq: str, fid: int) -> dict:
    """A synthetic HO3D meta read with plain pickle (the generator wrote it: trusted here)."""
    import pickle

    with open(Path(root) / split / seq / "meta" / f"{int(fid):04d}.pkl", "rb") as fh:
        return pickle.load(fh)


def rodrigues(rotvec) -> np.ndarray:
    """Axis-angle (3,) -> rotation matrix (3, 3), column convention (plain numpy)."""
    rv = np.asarray(rotvec, np.float64).ravel()
    theta = np.linalg.norm(rv)
    if theta < 1e-12:
        return np.eye(3)
    k = rv / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * K @ K


def obj_vertices(path: Path) -> np.ndarray:
    """The ``v x y z`` lines of a Wavefront OBJ, (V, 3) float64 (plain text parsing)."""
    rows = [ln.split()[1:4] for ln in Path(path).read_text().splitlines() if ln.startswith("v ")]
    return np.array(rows, np.float64)


def nearest_distance(points: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Brute force: distance from each row of ``query (Q,3)`` to its nearest row of ``points (P,3)``."""
    d2 = ((query[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return np.sqrt(d2.min(axis=1))
