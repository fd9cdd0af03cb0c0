"""`hoi refine --tracker`: a tracker's output imported as a view (vertices or MANO parameters)."""

from __future__ import annotations

import shutil

import numpy as np
import zarr
from click.testing import CliRunner

from cli import cli
from hoidata.validate import validate_store


def _write_tracker(d, g, split, use_params):
    sg = g[split]
    names, hands = sg["sequences/name"][:], sg["sequences/hand"][:]
    seq, sf = sg["frame/sequence"][:], sg["frame/source_frame"][:]
    d.mkdir()
    for row in range(len(names)):
        sel = np.flatnonzero(seq == row)
        out = {"sequence": np.array(str(names[row])), "hand": np.array(str(hands[row])), "source_frame": sf[sel]}
        if use_params:
            for k in ("global_orient", "hand_pose", "transl"):
                out[k] = sg[f"hand/params/{k}"].get_orthogonal_selection((sel,))
        else:
            v = sg["hand/verts"].get_orthogonal_selection((sel,))
            out["verts"] = v * [-1, 1, 1] if hands[row] == "left" else v  # the hand's own side
        np.savez(d / f"{row}.npz", **out)


def test_import_vertices_and_parameters(store, tmp_path):
    out = tmp_path / "t.zarr"
    shutil.copytree(store, out)
    g = zarr.open_group(str(out), mode="r")
    _write_tracker(tmp_path / "verts", g, "test", use_params=False)
    _write_tracker(tmp_path / "params", g, "test", use_params=True)
    runner = CliRunner()
    for kind in ("verts", "params"):
        r = runner.invoke(cli, ["refine", str(out), "--tracker", str(tmp_path / kind), "--split", "test", "--name",
                                f"trk-{kind}"])
        assert r.exit_code == 0, r.output
    g = zarr.open_group(str(out), mode="r")
    clean = g["test/hand/verts"][:]
    np.testing.assert_allclose(g["test/perturbed/trk-verts/hand/verts"][:], clean, atol=1e-7)
    np.testing.assert_allclose(g["test/perturbed/trk-params/hand/verts"][:], clean, atol=2e-5)
    np.testing.assert_allclose(g["test/perturbed/trk-params/hand/joints"][:], g["test/hand/joints"][:], atol=2e-5)
    np.testing.assert_allclose(g["test/perturbed/trk-verts/features/closest_offset"][:],
                               g["test/features/closest_offset"][:], atol=1e-6)
    assert validate_store(out) == []


def test_uncovered_frames_are_refused(store, tmp_path):
    out = tmp_path / "u.zarr"
    shutil.copytree(store, out)
    g = zarr.open_group(str(out), mode="r")
    _write_tracker(tmp_path / "v", g, "test", use_params=False)
    first = sorted((tmp_path / "v").glob("*.npz"))[0]
    first.unlink()
    r = CliRunner().invoke(cli, ["refine", str(out), "--tracker", str(tmp_path / "v"), "--name", "x"])
    assert r.exit_code != 0 and "not covered" in r.output and "source_frame" in r.output
