"""Shared fixtures: one synthetic GRAB root and one prepared store per test session."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# keep torch on few threads: the CI machine has 2 cores and dask workers share them
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def grab_root(tmp_path_factory) -> Path:
    """The default synthetic GRAB root (seed 0), written once per session."""
    from pipelines.synth import synth_grab

    out = tmp_path_factory.mktemp("grab") / "grab-synth"
    synth_grab(out, seed=0)
    return out


@pytest.fixture(scope="session")
def mano_dir(grab_root) -> Path:
    return grab_root / "mano"


@pytest.fixture(scope="session")
def store(grab_root, mano_dir, tmp_path_factory) -> Path:
    """A store prepared from the synthetic root with the protocol defaults (in-process)."""
    from pipelines.prepare import prepare_grab

    out = tmp_path_factory.mktemp("store") / "grab.zarr"
    prepare_grab(grab_root, mano_dir, out, workers=0)
    return out


@pytest.fixture(scope="session")
def smplx_layers():
    """smplx MANO built from the generator's arrays: an independent forward for the tests."""
    from helpers import make_smplx_layers

    return make_smplx_layers()


@pytest.fixture(scope="session")
def ho3d_root(tmp_path_factory) -> Path:
    """The synthetic HO3D root (seed 0, 300 frames per sequence), written once per session,
    with the frames ``helpers.HO3D_EVAL_UNLISTED`` taken out of evaluation.txt (the train
    side is as generated)."""
    from helpers import HO3D_EVAL_UNLISTED
    from pipelines.synth import synth_ho3d

    root = tmp_path_factory.mktemp("ho3d") / "ho3d"
    synth_ho3d(root, frames=300, seed=0)
    lst = root / "evaluation.txt"
    lines = [ln for ln in lst.read_text().split() if int(ln.split("/")[1]) not in HO3D_EVAL_UNLISTED]
    lst.write_text("\n".join(lines) + "\n")
    return root


@pytest.fixture(scope="session")
def ho3d_eval_store(ho3d_root, tmp_path_factory) -> Path:
    """``prepare ho3d --include-evaluation`` of :func:`ho3d_root` (in-process); treat as read-only."""
    from pipelines.prepare import PrepareParams, prepare_ho3d

    out = tmp_path_factory.mktemp("ho3d-eval") / "ho3d-eval.zarr"
    prepare_ho3d(ho3d_root, ho3d_root / "mano", ho3d_root / "models", out,
                 params=PrepareParams(step=1, hands="right", include_evaluation=True), workers=0)
    return out


@pytest.fixture(scope="session")
def two_hands(store, tmp_path_factory):
    """A copy of :func:`store` whose left-hand row of a split takes the name of one of its
    right-hand rows (of another length where there is one): one sequence name with both hands.
    Returns ``(path, split, name, {hand: row}, the left row's own name)``; treat as read-only."""
    import shutil

    import numpy as np
    import zarr

    s = tmp_path_factory.mktemp("two-hands") / "s.zarr"
    shutil.copytree(store, s)
    g = zarr.open_group(str(s), mode="r+")
    split = next(sp for sp in ("test", "val", "train")
                 if {"left", "right"} <= {str(h) for h in g[f"{sp}/sequences/hand"][:]})
    hands = [str(h) for h in g[f"{split}/sequences/hand"][:]]
    counts = np.bincount(g[f"{split}/frame/sequence"][:], minlength=len(hands))
    left = hands.index("left")
    right = max((i for i, h in enumerate(hands) if h == "right"), key=lambda i: counts[i] != counts[left])
    name, own = str(g[f"{split}/sequences/name"][right]), str(g[f"{split}/sequences/name"][left])
    g[f"{split}/sequences/name"][left] = name
    return s, split, name, {"right": right, "left": left}, own
