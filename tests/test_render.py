"""Offscreen rendering (hoidata.render), hoi show (pipelines.show) and hoi plot (pipelines.plot)."""

from __future__ import annotations

import json

import numpy as np
import pytest

PIL = pytest.importorskip("PIL")
from PIL import Image  # noqa: E402

from hoidata.errors import StoreError  # noqa: E402
from hoidata.render import render_frame  # noqa: E402


def _box():
    import trimesh

    b = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    return (np.asarray(b.vertices), np.asarray(b.faces), (200, 100, 50), None)


def _non_bg(img, bg=(255, 255, 255)):
    return int((img != np.asarray(bg, dtype=np.uint8)).any(-1).sum())


def test_render_frame_box_silhouette_size_and_determinism():
    box = _box()
    img = render_frame([box], 640, 480, "front", margin=0.1)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    # front view projects the 0.1 x 0.2 face; the fitted scale is min(640*.8/.1, 480*.8/.2) px/m
    scale = min(640 * 0.8 / 0.1, 480 * 0.8 / 0.2)
    expected = 0.1 * scale * 0.2 * scale
    assert abs(_non_bg(img) - expected) < 0.03 * expected
    assert np.array_equal(img, render_frame([box], 640, 480, "front", margin=0.1))
    side = render_frame([box], 320, 240, "side", background=(0, 0, 0))
    assert side.shape == (240, 320, 3) and _non_bg(side, (0, 0, 0)) > 0.2 * 320 * 240
    for view in ("top", (30.0, 20.0)):
        assert _non_bg(render_frame([box], 200, 150, view)) > 0.1 * 200 * 150
    # shading varies over the visible faces of an oblique view
    obl = render_frame([box], 200, 150, (30.0, 20.0))
    assert len(np.unique(obl.reshape(-1, 3), axis=0)) >= 3
    assert _non_bg(render_frame([], 50, 40)) == 0


def test_render_frame_depth_order_and_vertex_colours():
    v, f, _, _ = _box()
    near = (v * 0.5 + [0, 0, 0.2], f, (255, 0, 0), None)  # closer to a front camera (+z)
    far = (v, f, (0, 0, 255), None)
    img = render_frame([far, near], 200, 200, "front")
    centre = img[100, 100].astype(int)
    assert centre[0] > centre[2]  # the near red box hides the blue one
    vc = np.tile(np.array([0, 255, 0], np.uint8), (len(v), 1))
    g = render_frame([(v, f, (255, 0, 0), vc)], 100, 100, "front")[50, 50].astype(int)
    assert g[1] > g[0] and g[1] > g[2]


@pytest.fixture(scope="module")
def seq_name(store):
    import zarr

    return str(zarr.open_group(str(store))["test/sequences/name"][0])


def test_show_sequence_png_grid(store, seq_name, tmp_path):
    from pipelines.show import show_sequence

    out = tmp_path / "show.png"
    res = show_sequence(store, split="test", sequence=seq_name, views=["clean", "clean"], out=out,
                        width=160, height=120)
    assert out.is_file() and res["bytes"] == out.stat().st_size > 0
    assert res["frames"] == sorted(res["frames"]) and len(res["frames"]) == 3
    with Image.open(out) as im:
        assert im.size == (2 * 160, 3 * 120) == (res["width"], res["height"])
        arr = np.asarray(im.convert("RGB"))
    cell = arr[:120, :160]
    assert _non_bg(cell) > 0.05 * 160 * 120
    assert np.array_equal(arr[:, :160], arr[:, 160:])  # the same view twice renders the same


def test_show_sequence_gif_and_errors(store, seq_name, tmp_path):
    from pipelines.show import show_sequence

    out = tmp_path / "show.gif"
    res = show_sequence(store, split="test", sequence=seq_name, views=["clean"], out=out,
                        frames=[0, 10, 20, 30], width=96, height=72)
    with Image.open(out) as im:
        assert im.n_frames == 4 == res["image_frames"]
        assert im.size == (96, 72)
    with pytest.raises(StoreError, match="no sequence"):
        show_sequence(store, split="test", sequence="nope", views=["clean"], out=tmp_path / "x.png")
    with pytest.raises(StoreError, match="frames 0.."):
        show_sequence(store, split="test", sequence=seq_name, views=["clean"], out=tmp_path / "x.png",
                      frames=[10**6])
    with pytest.raises(StoreError, match="does not exist"):
        show_sequence(store, split="test", sequence=seq_name, views=["perturbed/none"], out=tmp_path / "x.png")


def _non_white_fraction(path):
    with Image.open(path) as im:
        arr = np.asarray(im.convert("RGB"))
    return _non_bg(arr) / (arr.shape[0] * arr.shape[1])


def test_plot_run_and_eval(tmp_path):
    from pipelines.plot import plot_eval, plot_run

    run = tmp_path / "run"
    run.mkdir()
    lines = [{"step": s, "epoch": 0, "loss": 1.0 / s, "lr": 1e-3} for s in range(1, 101)]
    lines += [{"step": s, "epoch": 0, "val_mpjpe_mm": 20 - s / 10, "val_mpvpe_mm": 22 - s / 10}
              for s in (25, 50, 75, 100)]
    (run / "log.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n{torn")
    res = plot_run(run, tmp_path / "run.png")
    assert res["train_points"] == 100 and res["val_points"] == 4
    assert _non_white_fraction(res["path"]) > 0.01

    ev = {"split": "test", "frames": 100, "views": {
        "perturbed/balanced": {"mpjpe_mm": 12.0, "mpvpe_mm": 13.0, "iv_cm3": 4.2, "ciou_pct": 20.0,
                               "pd_mm": 5.0, "accel_mm": 9.0},
        "predictions/x": {"mpjpe_mm": 8.0, "mpvpe_mm": 9.0, "iv_cm3": 2.1, "ciou_pct": 30.0,
                          "pd_mm": 3.0, "accel_mm": None}}}
    (tmp_path / "eval.json").write_text(json.dumps(ev))
    res = plot_eval(tmp_path / "eval.json", tmp_path / "eval.png")
    assert res["metrics"] == ["mpjpe_mm", "mpvpe_mm", "iv_cm3", "ciou_pct", "pd_mm", "accel_mm"]
    assert _non_white_fraction(res["path"]) > 0.01
    with Image.open(res["path"]) as im:
        assert im.size == (res["width"], res["height"])


def test_show_sequence_picks_the_hand_and_refuses_an_ambiguous_name(store, two_hands, tmp_path):
    import zarr

    from pipelines.show import show_sequence

    s, split, name, rows, own = two_hands
    seq = zarr.open_group(str(s), mode="r")[f"{split}/frame/sequence"][:]
    for hand, row in rows.items():
        n = int((seq == row).sum())  # the row's frames, plain zarr read
        with pytest.raises(StoreError, match=rf"has frames 0\.\.{n - 1}; got 1000000$"):
            show_sequence(s, split=split, sequence=name, hand=hand, views=["clean"], out=tmp_path / "x.png",
                          frames=[10**6])
    # the left hand of the shared name draws what the left row drew under its own name
    res = show_sequence(s, split=split, sequence=name, hand="left", views=["clean"], out=tmp_path / "l.png",
                        width=96, height=72)
    ref = show_sequence(store, split=split, sequence=own, views=["clean"], out=tmp_path / "ref.png",
                        width=96, height=72)
    assert res["hand"] == ref["hand"] == "left" and res["frames"] == ref["frames"]
    with Image.open(tmp_path / "l.png") as a, Image.open(tmp_path / "ref.png") as b:
        assert np.array_equal(np.asarray(a.convert("RGB")), np.asarray(b.convert("RGB")))
    with pytest.raises(StoreError) as err:
        show_sequence(s, split=split, sequence=name, views=["clean"], out=tmp_path / "both.png")
    msg = str(err.value)
    listed = ", ".join(sorted(rows, key=rows.get))  # the hands in table order
    assert "\n" not in msg and f"sequence {name!r} has hands {listed}" in msg and "choose one" in msg, msg
    assert not (tmp_path / "both.png").exists()
    with pytest.raises(StoreError, match="has no right hand"):
        show_sequence(store, split=split, sequence=own, hand="right", views=["clean"], out=tmp_path / "x.png")
