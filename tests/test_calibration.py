"""The synthetic data's calibration (docs/formats.md, "Calibration of the synthetic data").

The paper's perturbations (``hoi perturb``, seed 3, the test split) must move the synthetic
hand as they move GRAB's. The calibration itself is made on the ``--full-size`` root; these
checks pin its outcome on the small default root with that root's own figures (measured
2026-12-15), so a change of the hand model or of the grasps that moves them fails here.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import zarr

from hoidata.perturb import Sigmas
from hoidata.synth.hand_model import PCA_SCALE, pca_row_norms
from pipelines.perturb import perturb_store

#: The small root's figures (test split, 323 frames), mm: MPJPE over the 16 MANO joints and MPVPE.
POSE_03 = {"mpjpe16": 4.88, "mpvpe": 5.20}
#: The small root's surface-voxel IV (test split, all frames), cm^3: GRAB-T (0.01), GRAB-R (0.3) (2026-12-23).
SURFACE_IV = [0.769, 0.640]


@pytest.fixture(scope="module")
def views(store, tmp_path_factory):
    """A copy of the session store with the GRAB-R views at sigma 0.3 and 0.5 and GRAB-T 0.01."""
    out = tmp_path_factory.mktemp("calibration") / "c.zarr"
    shutil.copytree(store, out)
    for name, sigmas in (("r03", Sigmas(0.0, 0.0, 0.3)), ("r05", Sigmas(0.0, 0.0, 0.5)),
                         ("t01", Sigmas(0.01, 0.0, 0.0))):
        perturb_store(out, mode="translation" if name == "t01" else "pose", sigmas=sigmas, seed=3, workers=0,
                      name=name, splits=["test"])
    return out


def _errors(path, view):
    """(MPJPE over the 16 MANO joints, MPVPE) in mm, straight from the stored arrays."""
    g = zarr.open_group(str(path), mode="r")["test"]
    j = np.linalg.norm(g[f"perturbed/{view}/hand/joints"][:, :16] - g["hand/joints"][:, :16], axis=-1)
    v = np.linalg.norm(g[f"perturbed/{view}/hand/verts"][:] - g["hand/verts"][:], axis=-1)
    return 1000 * float(j.mean()), 1000 * float(v.mean())


def test_pose_noise_moves_the_hand_by_the_calibrated_amount(views):
    j3, v3 = _errors(views, "r03")
    j5, v5 = _errors(views, "r05")
    np.testing.assert_allclose(j3, POSE_03["mpjpe16"], rtol=0.04)
    np.testing.assert_allclose(v3, POSE_03["mpvpe"], rtol=0.04)
    # the vertices move more than the joints (the thumb's longer rows), as on GRAB
    assert v3 / j3 > 1.03 and v5 / j5 > 1.03
    # linear in sigma: the noise is on the coefficients, the basis is fixed
    assert 1.58 < j5 / j3 < 1.70 and 1.58 < v5 / v3 < 1.70


def test_the_basis_scale_is_what_sets_the_pose_rows(views, store):
    """The stored coefficients carry 1 / the row norms: times the norms they are plausible radians."""
    g = zarr.open_group(str(store), mode="r")["test"]
    hp = g["hand/params/hand_pose"][:]
    norms = pca_row_norms()[:24]
    # the stored coefficients of the clean hands, times the row norms, are radians along unit
    # rows: a closed grasp is a rotation of about a radian along the flexion synergy
    assert 0.3 < np.percentile(np.abs(hp[:, 0] * norms[0]), 90) < 3.0
    assert norms[0] == PCA_SCALE


def test_translation_noise_keeps_part_of_the_contact(views):
    """Grasps rest on fingertip pads: under 1 cm of translation noise part of the contact stays
    (C-IoU was 9 % with a vertex or two of the middle phalanges touching). The surface-voxel IV
    (the paper's, docs/formats.md "Intersection volume") is pinned at the small root's figures
    and, as the paper's, hardly grows from 0.3 to 0.5 of pose noise (the solid IV: 1.40x)."""
    from pipelines.evaluate import evaluate_store

    res = evaluate_store(views, split="test", views=["perturbed/t01", "perturbed/r03", "perturbed/r05"],
                         workers=0, iv="surface")["views"]
    assert res["perturbed/t01"]["ciou_pct"] > 10.0
    assert res["perturbed/r03"]["ciou_pct"] > 12.0
    np.testing.assert_allclose([res[f"perturbed/{v}"]["iv_cm3"] for v in ("t01", "r03")], SURFACE_IV, rtol=0.05)
    assert 1.0 < res["perturbed/r05"]["iv_cm3"] / res["perturbed/r03"]["iv_cm3"] < 1.3


def test_the_ground_truth_does_not_depend_on_the_scale(tmp_path, monkeypatch):
    """Two roots written with different PCA_SCALE: the same axis-angle poses (``fullpose``) and
    placements, coefficients in proportion to 1 / the row norms."""
    from hoidata.synth import hand_model
    from pipelines.synth import synth_grab

    seqs = {}
    for scale in (PCA_SCALE, 0.3):
        monkeypatch.setattr(hand_model, "PCA_SCALE", scale)
        root = tmp_path / f"s{scale}"
        synth_grab(root, subjects=1, sequences_per_subject=2, seed=0)
        norms = pca_row_norms()[:24]
        seqs[scale] = [(dict(np.load(f, allow_pickle=True)), norms) for f in sorted((root / "grab/s1").glob("*.npz"))]
    assert len(seqs[0.3]) == 2
    for (a, na), (b, nb) in zip(seqs[PCA_SCALE], seqs[0.3]):
        for hand in ("rhand", "lhand"):
            pa, pb = a[hand].item()["params"], b[hand].item()["params"]
            np.testing.assert_allclose(pa["fullpose"], pb["fullpose"], atol=1e-12)
            np.testing.assert_allclose(pa["transl"], pb["transl"], atol=1e-7)
            np.testing.assert_allclose(pa["hand_pose"] * na, pb["hand_pose"] * nb, atol=1e-12)
            assert not np.allclose(pa["hand_pose"], pb["hand_pose"])
