"""benchmarks/refine_bounds.py: its oracle rows are bounds only if the oracles are right."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

_spec = importlib.util.spec_from_file_location(
    "refine_bounds", Path(__file__).resolve().parents[1] / "benchmarks" / "refine_bounds.py")
rb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rb)


def test_kabsch_undoes_a_known_rigid_motion():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 50, 3))
    rot = Rotation.random(4, random_state=1).as_matrix()
    p = np.einsum("fvi,fji->fvj", q, rot) + rng.normal(size=(4, 1, 3))  # q rotated and moved, per frame
    np.testing.assert_allclose(rb.kabsch_onto(p, q), q, atol=1e-9)


def test_oracle_gate_picks_the_candidate_that_is_the_truth():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(30, 5, 3))
    gt = gaussian_filter1d(x, 4.0, axis=0, mode="nearest")  # exactly the sigma-4 candidate of the one window
    np.testing.assert_allclose(rb.oracle_gate(x, gt, window=30, stride=15, per_frame=False), gt, atol=1e-12)
    # per frame: the truth is the window mean in the first half and the sigma-1 low-pass after
    gt2 = np.concatenate([np.broadcast_to(x.mean(0), (15, 5, 3)), gaussian_filter1d(x, 1.0, axis=0, mode="nearest")[15:]])
    np.testing.assert_allclose(rb.oracle_gate(x, gt2, window=30, stride=15, per_frame=True), gt2, atol=1e-12)
    # a single window can not be both: the per-window pick is worse than the per-frame one
    assert np.abs(rb.oracle_gate(x, gt2, window=30, stride=15, per_frame=False) - gt2).max() > 0.01
