"""`hoi show --out FILE.html`: an offline page, checked in headless Chromium."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import zlib

import numpy as np
import pytest
import zarr
from click.testing import CliRunner

from cli import cli

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium() -> str:
    """Debian's chromium; installed here when missing (root + apt), else the test is skipped."""
    exe = shutil.which("chromium")
    if exe:
        return exe
    if os.geteuid() == 0 and shutil.which("apt-get"):
        subprocess.run(["apt-get", "update", "-qq"], capture_output=True, timeout=600)
        subprocess.run(["apt-get", "install", "-y", "-qq", "chromium"], capture_output=True, timeout=900)
        exe = shutil.which("chromium")
        if exe:
            return exe
    pytest.skip("headless Chromium is not installed and could not be installed with apt-get (needs root and "
                "Debian's package registry)")


def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def png_pixels(path) -> np.ndarray:
    """A minimal PNG decoder (8-bit RGB/RGBA, non-interlaced): enough to look at a screenshot."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, color = struct.unpack(">IIBB", body[:10])
            assert depth == 8 and color in (2, 6)
            ch = 3 if color == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * ch
    out = np.zeros((h, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    for y in range(h):  # PNG filters are defined byte by byte on the row above and to the left
        f = raw[y * (stride + 1)]
        row = np.frombuffer(raw, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        cur = np.zeros(stride, np.int32)
        for x in range(stride):
            a = cur[x - ch] if x >= ch else 0
            b, c = prev[x], (prev[x - ch] if x >= ch else 0)
            cur[x] = (row[x] + (0, a, b, (a + b) // 2, _paeth(a, b, c))[f]) & 255
        out[y], prev = cur, cur
    return out.reshape(h, w, ch)[..., :3].astype(np.uint8)


@pytest.fixture(scope="module")
def page(store, tmp_path_factory):
    d = tmp_path_factory.mktemp("show")
    s = d / "s.zarr"
    shutil.copytree(store, s)
    runner = CliRunner()
    r = runner.invoke(cli, ["baseline", str(s), "--view", "clean", "--method", "gaussian", "--splits", "test",
                            "--quiet"])
    assert r.exit_code == 0, r.output
    name = str(zarr.open_group(str(s), mode="r")["test/sequences/name"][0])
    out = d / "seq.html"
    r = runner.invoke(cli, ["show", str(s), "--split", "test", "--sequence", name, "--view",
                            "clean,predictions/gaussian", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def test_page_is_self_contained(page):
    html = page.read_text()
    assert "<script src" not in html and "http://" not in html and "https://" not in html
    assert 'id="slider"' in html and 'id="play"' in html and "MPJPE" in html


def test_page_runs_in_headless_chromium(page, tmp_path):
    exe = chromium()
    dom = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'ud'}", "--enable-logging=stderr",
                          "--v=0", "--dump-dom", f"file://{page}#slide=7"], capture_output=True, text=True, timeout=120)
    # an input event on the slider (the handler a user's drag fires) moved the view to frame 7
    assert "frame 7 /" in dom.stdout and "MPJPE" in dom.stdout, dom.stdout[-500:]
    url = f"file://{page}#frame=7"
    assert "Uncaught" not in dom.stderr and "CONSOLE" not in dom.stderr.replace("dbus", ""), dom.stderr[-2000:]
    shot = tmp_path / "shot.png"
    subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'ud2'}", "--window-size=800,500",
                    f"--screenshot={shot}", url], capture_output=True, timeout=120)
    px = png_pixels(shot)[120:480:2, :760:2]  # the canvases, subsampled
    coloured = (np.abs(px.astype(int) - px.mean(axis=-1, keepdims=True)).max(axis=-1) > 20).mean()
    assert coloured > 0.01, coloured  # hand and object drawn (skin and blue-grey pixels), not a blank page


def test_show_png_and_plot_through_the_cli(store, tmp_path):
    import json

    name = str(zarr.open_group(str(store), mode="r")["test/sequences/name"][0])
    runner = CliRunner()
    r = runner.invoke(cli, ["show", str(store), "--sequence", name, "--out", str(tmp_path / "s.png"), "--frames",
                            "0,5", "--width", "160", "--height", "120"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "s.png").stat().st_size > 2000 and "320" not in r.output.split("(")[0]
    r = runner.invoke(cli, ["show", str(store), "--sequence", "s9/nope_1", "--out", str(tmp_path / "x.png")])
    assert r.exit_code != 0 and "nope" in r.output and "Traceback" not in r.output
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "log.jsonl").write_text("".join(json.dumps(d) + "\n" for d in (
        {"step": 1, "loss": 1.0, "lr": 3e-4, "windows_per_s": 2.0}, {"step": 2, "loss": 0.5, "lr": 3e-4, "windows_per_s": 2.0},
        {"step": 2, "val_mpjpe_mm": 12.0, "val_mpvpe_mm": 11.0})))
    r = runner.invoke(cli, ["plot", str(tmp_path / "run"), "--out", str(tmp_path / "c.png")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(cli, ["plot", "--out", str(tmp_path / "c.png")])
    assert r.exit_code != 0 and "RUN" in r.output


def _payload(html: str) -> dict:
    import json

    return json.loads(html.split("const D = ", 1)[1].split(";\nfunction dec", 1)[0])


def test_page_picks_the_hand_and_refuses_an_ambiguous_name(two_hands, tmp_path):
    import base64

    from hoidata.errors import StoreError
    from pipelines.viewer import QUANTUM, build_html

    s, split, name, rows, _ = two_hands
    g = zarr.open_group(str(s), mode="r")
    seq = g[f"{split}/frame/sequence"][:]
    for hand, row in rows.items():
        out = tmp_path / f"{hand}.html"
        res = build_html(s, split=split, sequence=name, hand=hand, views=["clean"], out=out)
        html = out.read_text()
        d = _payload(html)
        sel = np.flatnonzero(seq == row)  # the row's frames, plain zarr reads
        assert res["hand"] == hand and res["frames"] == d["frames"] == len(sel)
        assert d["sourceFrames"] == g[f"{split}/frame/source_frame"][:][sel].tolist()
        assert f"<title>hoi show: {name}, {hand} hand ({split})</title>" in html
        q = np.frombuffer(base64.b64decode(d["views"][0]["verts"]), np.int16).reshape(len(sel), 778, 3)
        verts = g[f"{split}/hand/verts"][:][sel]
        np.testing.assert_allclose(q * QUANTUM + np.asarray(d["centre"], np.float32), verts,
                                   atol=QUANTUM / 2 + 1e-6)
        o = int(g[f"{split}/frame/object"][int(sel[0])])
        vo = g["objects/mesh_vertex_offsets"][:]
        ov = np.frombuffer(base64.b64decode(d["objV"]), np.float32).reshape(-1, 3)
        assert np.array_equal(ov, g["objects/mesh_vertices"][int(vo[o]):int(vo[o + 1])])
    out = tmp_path / "both.html"
    with pytest.raises(StoreError) as err:
        build_html(s, split=split, sequence=name, views=["clean"], out=out)
    msg = str(err.value)
    listed = ", ".join(sorted(rows, key=rows.get))  # the hands in table order
    assert "\n" not in msg and f"sequence {name!r} has hands {listed}" in msg and "choose one" in msg, msg
    assert not out.exists()
    single = [str(n) for n in g[f"{split}/sequences/name"][:]]
    lone = next(n for i, n in enumerate(single) if single.count(n) == 1)
    lone_hand = str(g[f"{split}/sequences/hand"][single.index(lone)])
    missing = "left" if lone_hand == "right" else "right"
    with pytest.raises(StoreError, match=f"has no {missing} hand"):
        build_html(s, split=split, sequence=lone, hand=missing, views=["clean"], out=out)
    # the only hand of a name needs no hand=, and the title stays as it was
    res = build_html(s, split=split, sequence=lone, views=["clean"], out=out)
    assert res["hand"] == lone_hand and f"<title>hoi show: {lone} ({split})</title>" in out.read_text()
