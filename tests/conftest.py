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
    synth_grab(out, seed=0, show_progress=False)
    return out


@pytest.fixture(scope="session")
def mano_dir(grab_root) -> Path:
    return grab_root / "mano"


@pytest.fixture(scope="session")
def store(grab_root, mano_dir, tmp_path_factory) -> Path:
    """A store prepared from the synthetic root with the protocol defaults (in-process)."""
    from pipelines.prepare import prepare_grab

    out = tmp_path_factory.mktemp("store") / "grab.zarr"
    prepare_grab(grab_root, mano_dir, out, workers=0, show_progress=False, log=lambda *a: None)
    return out


@pytest.fixture(scope="session")
def smplx_layers():
    """smplx MANO built from the generator's arrays: an independent forward for the tests."""
    from helpers import make_smplx_layers

    return make_smplx_layers()
