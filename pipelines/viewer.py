"""`hoi show --out FILE.html`: one self-contained, offline HTML page to look at a sequence.

The page embeds everything (no CDN, no network): the object's mesh in its local frame and
its pose per frame, each view's hand vertices per frame (int16, 0.05 mm steps around the
sequence's mean, base64), the MANO faces, the contact flags (signed distance to the
object's mesh within +-2 mm, as C-IoU counts contact) and each view's
per-frame MPJPE against the clean view. A small canvas renderer (orthographic camera,
painter's algorithm, Lambert shading) draws the views side by side, with play/pause, a
frame slider and per-view toggles. ``#frame=N`` in the URL opens frame N; ``#slide=N``
moves the slider to N through its own input event (both used by the tests).
"""

from __future__ import annotations

import base64
import json
import os

import numpy as np
from hoidata import open_store
from hoidata.errors import StoreError
from hoidata.metrics import contact_masks

from hoidata.outputs import check_file_out

QUANTUM = 5e-5  # metres per int16 step: +-1.6 m around the sequence's mean


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def build_html(path: str | os.PathLike, *, split: str, sequence: str, views: list[str], out: str | os.PathLike,
               hand: str | None = None, contact_mm: float = 2.0, overwrite: bool = False) -> dict:
    """Write the page of sequence-hand ``(sequence, hand)`` of ``split`` (``hand`` ``right`` or
    ``left``; None: the sequence's only hand there, a one-line error when it has both); returns
    ``{"path", "bytes", "frames", "views", "sequence", "hand"}``. An existing ``out`` that is not
    a page of hoi show needs ``overwrite``; a link, a folder or a path in a store is refused
    (:func:`hoidata.outputs.check_file_out`)."""
    check_file_out(out, overwrite=overwrite)
    p = os.fspath(path)
    store = open_store(p)
    sp = store.split(split, needs="hoi show draws the clean hand beside the views")
    row = sp.row(sequence, hand)
    hand = str(sp.table["hand"][row])
    frames = np.flatnonzero(sp.frame_rows == row).astype(np.int64)
    if len(frames) == 0:
        raise StoreError(f"{p}: split {split!r}: sequence {sequence!r} has no stored frames")
    views = views or ["clean"]
    groups = {v: sp.view(v) for v in views}
    sg = sp.clean
    o = int(sg["frame/object"][int(frames[0])])
    mesh_v, mesh_f = store.object_mesh_arrays(o)
    ov, of = mesh_v.astype(np.float32), mesh_f.astype(np.int32)
    R = sg["object/rotation"].get_orthogonal_selection((frames,)).astype(np.float32)
    t = sg["object/translation"].get_orthogonal_selection((frames,)).astype(np.float32)
    faces = store.hand_faces.astype(np.int32)
    clean_j = sg["hand/joints"].get_orthogonal_selection((frames,))
    centre = sg["hand/verts"].get_orthogonal_selection((frames,)).reshape(-1, 3).mean(axis=0).astype(np.float32)
    # the title names the hand where the sequence has both in this split
    both = int((sp.table["name"] == sequence).sum()) > 1
    title = f"{sequence}, {hand} hand ({split})" if both else f"{sequence} ({split})"
    payload = {"views": [], "frames": int(len(frames)), "quantum": QUANTUM, "centre": centre.tolist(),
               "objV": _b64(ov), "objF": _b64(of), "R": _b64(R), "t": _b64(t - centre),
               "handF": _b64(faces), "sequence": sequence, "split": split,
               "sourceFrames": sg["frame/source_frame"].get_orthogonal_selection((frames,)).tolist()}
    for v in views:
        vg = groups[v]
        verts = vg["hand/verts"].get_orthogonal_selection((frames,)).astype(np.float64)
        q = np.clip(np.round((verts - centre) / QUANTUM), -32767, 32767).astype(np.int16)
        contact = contact_masks(verts, ov.astype(np.float64), of.astype(np.int64), contact_mm / 1000.0,
                                R.astype(np.float64), t.astype(np.float64)).astype(np.uint8)
        err = np.linalg.norm(vg["hand/joints"].get_orthogonal_selection((frames,)) - clean_j, axis=-1).mean(-1) * 1000
        payload["views"].append({"name": v, "verts": _b64(q), "contact": _b64(np.packbits(contact, axis=1)),
                                 "mpjpe": [round(float(e), 2) for e in err]})
    html = _TEMPLATE.replace("__DATA__", json.dumps(payload)).replace("__TITLE__", title)
    out = os.fspath(out)
    with open(out, "w") as fh:
        fh.write(html)
    return {"path": out, "bytes": os.path.getsize(out), "frames": int(len(frames)), "views": views,
            "sequence": sequence, "hand": hand}


_TEMPLATE = r"""<!doctype html>
<html><head><meta charset="utf-8"><title>hoi show: __TITLE__</title>
<style>
body{font-family:sans-serif;margin:12px;background:#fafafa}
#views{display:flex;gap:8px;flex-wrap:wrap}
.cell{background:#fff;border:1px solid #ccc}
.cell h3{margin:4px 8px;font-size:14px}
canvas{display:block}
#bar{margin:8px 0;display:flex;gap:12px;align-items:center}
</style></head><body>
<h2>__TITLE__</h2>
<div id="bar"><button id="play">play</button>
<input id="slider" type="range" min="0" value="0" style="width:360px">
<span id="status">frame 0</span><span id="toggles"></span></div>
<div id="views"></div>
<script>
"use strict";
const D = __DATA__;
function dec(b64, T) { const s = atob(b64); const u = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i); return new T(u.buffer); }
const objV = dec(D.objV, Float32Array), objF = dec(D.objF, Int32Array);
const R = dec(D.R, Float32Array), t = dec(D.t, Float32Array), handF = dec(D.handF, Int32Array);
const V = D.views.map(v => ({name: v.name, verts: dec(v.verts, Int16Array), contact: dec(v.contact, Uint8Array),
  mpjpe: v.mpjpe, on: true}));
const NV = 778, NF = D.frames, W = 360, H = 360;
const light = [0.3, 0.5, 0.81];
// one orthographic camera for the whole sequence: the 5-95 % range of the clean hand's
// vertices over all frames (robust to a long approach), widened to hold the object
const lo = [0, 0, 0], hi = [0, 0, 0];
for (let k = 0; k < 3; k++) { const xs = [];
  for (let i = k; i < V[0].verts.length; i += 3 * 37) xs.push(V[0].verts[i] * D.quantum);
  xs.sort((a, b) => a - b); lo[k] = xs[Math.floor(0.05 * (xs.length - 1))]; hi[k] = xs[Math.floor(0.95 * (xs.length - 1))]; }
const mid = [0, 1, 2].map(k => (lo[k] + hi[k]) / 2);
const scale = 0.8 * Math.min(W, H) / Math.max(hi[0] - lo[0], hi[2] - lo[2], 0.15);
function project(p) { return [W / 2 + (p[0] - mid[0]) * scale, H / 2 - (p[2] - mid[2]) * scale, p[1] - mid[1]]; }
function objectVerts(f) { const out = new Float32Array(objV.length); const r = R.subarray(9 * f, 9 * f + 9);
  for (let i = 0; i < objV.length; i += 3) { for (let j = 0; j < 3; j++)
    out[i + j] = objV[i] * r[j] + objV[i + 1] * r[3 + j] + objV[i + 2] * r[6 + j] + t[3 * f + j]; } return out; }
function handVerts(v, f) { const out = new Float32Array(3 * NV); const base = 3 * NV * f;
  for (let i = 0; i < 3 * NV; i++) out[i] = v.verts[base + i] * D.quantum; return out; }
function isContact(v, f, i) { const row = Math.ceil(NV / 8) * f; return (v.contact[row + (i >> 3)] >> (7 - (i & 7))) & 1; }
function addTris(list, P, F, color, contactOf) {
  for (let i = 0; i < F.length; i += 3) {
    const a = F[i], b = F[i + 1], c = F[i + 2];
    const A = [P[3 * a], P[3 * a + 1], P[3 * a + 2]], B = [P[3 * b], P[3 * b + 1], P[3 * b + 2]], C = [P[3 * c], P[3 * c + 1], P[3 * c + 2]];
    const u = [B[0] - A[0], B[1] - A[1], B[2] - A[2]], w = [C[0] - A[0], C[1] - A[1], C[2] - A[2]];
    const n = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
    const len = Math.hypot(n[0], n[1], n[2]) || 1;
    const shade = 0.35 + 0.65 * Math.abs((n[0] * light[0] + n[1] * light[1] + n[2] * light[2]) / len);
    const pa = project(A), pb = project(B), pc = project(C);
    const col = contactOf && (contactOf(a) || contactOf(b) || contactOf(c)) ? [220, 40, 40] : color;
    list.push([(pa[2] + pb[2] + pc[2]) / 3, pa, pb, pc, col.map(x => Math.round(x * shade))]);
  }
}
const cells = V.map((v, k) => { const d = document.createElement("div"); d.className = "cell";
  const h = document.createElement("h3"); const c = document.createElement("canvas"); c.width = W; c.height = H;
  d.appendChild(h); d.appendChild(c); document.getElementById("views").appendChild(d); return {div: d, h, ctx: c.getContext("2d")}; });
let frame = 0, playing = null;
function draw() {
  const ov = objectVerts(frame);
  V.forEach((v, k) => { const cell = cells[k]; cell.div.style.display = v.on ? "" : "none"; if (!v.on) return;
    const tris = []; addTris(tris, ov, objF, [150, 160, 190], null);
    addTris(tris, handVerts(v, frame), handF, [230, 190, 160], i => isContact(v, frame, i));
    tris.sort((p, q) => p[0] - q[0]);  // far (small y) first: the camera sits at +y looking along -y
    const ctx = cell.ctx; ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, W, H);
    for (const [_, a, b, c, col] of tris) { ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
      ctx.lineTo(c[0], c[1]); ctx.closePath(); ctx.fillStyle = `rgb(${col[0]},${col[1]},${col[2]})`; ctx.fill(); }
    cell.h.textContent = `${v.name} - MPJPE ${v.mpjpe[frame].toFixed(1)} mm`;
  });
  document.getElementById("status").textContent = `frame ${frame} / ${NF - 1} (source frame ${D.sourceFrames[frame]})`;
}
const slider = document.getElementById("slider"); slider.max = NF - 1;
slider.oninput = () => { frame = +slider.value; draw(); };
document.getElementById("play").onclick = () => {
  if (playing) { clearInterval(playing); playing = null; document.getElementById("play").textContent = "play"; return; }
  document.getElementById("play").textContent = "pause";
  playing = setInterval(() => { frame = (frame + 1) % NF; slider.value = frame; draw(); }, 1000 / 30); };
const tg = document.getElementById("toggles");
V.forEach(v => { const l = document.createElement("label"); const c = document.createElement("input");
  c.type = "checkbox"; c.checked = true; c.onchange = () => { v.on = c.checked; draw(); };
  l.appendChild(c); l.appendChild(document.createTextNode(" " + v.name + " ")); tg.appendChild(l); });
const m = /frame=(\d+)/.exec(location.hash); if (m) { frame = Math.min(NF - 1, +m[1]); slider.value = frame; }
draw();
const sl = /slide=(\d+)/.exec(location.hash);
if (sl) { slider.value = sl[1]; slider.dispatchEvent(new Event("input")); }
</script></body></html>
"""
