"""`hoi mano`: load MANO model files and describe them."""

from __future__ import annotations

import os

import numpy as np

from hoidata.errors import InputError
from hoidata.mano import SIDES, ManoLayer, load_mano


def describe_mano(path: str | os.PathLike) -> dict:
    """Load every side found at ``path`` and run one zero-pose forward; return facts per side."""
    info: dict[str, dict] = {}
    errors = []
    for side in SIDES:
        try:
            model = load_mano(path, side)
        except InputError as err:
            errors.append(err)
            continue
        if os.path.isfile(path) and info:
            break
        layer = ManoLayer(model)
        verts, joints = layer(np.zeros((1, 3)), np.zeros((1, layer.pose_dim)), np.zeros((1, 3)))
        info[side] = {
            "path": model.path, "sha256": model.sha256, "vertices": int(verts.shape[1]),
            "faces": int(model.faces.shape[0]), "joints": 16,
            "hand_length_mm": float(np.linalg.norm(joints[0, 18] - joints[0, 0]) * 1000.0),
        }
        if os.path.isfile(path):
            break
    if not info:
        raise errors[0]
    return info
