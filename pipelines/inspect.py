"""`hoi inspect`: what a store holds, in numbers."""

from __future__ import annotations

import os

import numpy as np

from hoidata import store as st


def _du(path: str) -> int:
    total = 0
    for dirpath, _, files in os.walk(path):
        for f in files:
            try:
                total += os.path.getsize(os.path.join(dirpath, f))
            except OSError:
                pass
    return total


def inspect_store(path: str | os.PathLike) -> dict:
    """Summary of a store: attrs, objects, and per split frames/clips/windows/views/bytes."""
    p = os.fspath(path)
    group = st.open_group(p)  # a store being written (or killed) is refused: its arrays may hold fill values
    attrs = st.hoi_attrs(group)
    info: dict = {"store": p, "schema": attrs.get("schema"), "complete": bool(attrs.get("complete")),
                  "dataset": attrs.get("dataset"), "created_by": attrs.get("created_by"),
                  "source": attrs.get("source"), "fps": attrs.get("fps"), "mano": attrs.get("mano"),
                  "coordinate_frame": attrs.get("coordinate_frame"),
                  "prepare": attrs.get("prepare"), "skipped": attrs.get("skipped", []), "splits": {}}
    if "objects" in group:
        obj = group["objects"]
        names = list(obj["names"][:])
        info["objects"] = {"entries": len(names), "objects": sorted(set(names)),
                           "points_per_object": int(obj["points"].shape[1])}
    local = "://" not in p
    for split in st.split_groups(group):
        g = group[split]
        d: dict = {"ground_truth": st.has_ground_truth(g)}
        if "frame" in g and "source_frame" in g["frame"]:
            d["frames"] = int(g["frame/source_frame"].shape[0])
            d["left_frames"] = int(np.count_nonzero(g["frame/is_left"][:])) if d["frames"] else 0
        if "clips" in g and "start" in g["clips"]:
            lengths = g["clips/length"][:]
            d["clips"] = int(len(lengths))
            d["clip_length"] = {"min": int(lengths.min()), "mean": float(lengths.mean()),
                                "max": int(lengths.max())} if len(lengths) else None
        if "windows" in g and "start" in g["windows"]:
            d["windows"] = int(g["windows/start"].shape[0])
        if "sequences" in g and "name" in g["sequences"]:
            d["sequences"] = int(g["sequences/name"].shape[0])
            d["objects"] = sorted(set(g["sequences/object_name"][:].tolist()))
        d["views"] = {}
        for view in st.list_views(g)[1:]:
            vg = g[view]
            d["views"][view] = {"complete": bool(vg.attrs.get("complete", False)),
                                **{k: v for k, v in vg.attrs.items() if k in ("mode", "sigmas", "seed", "made_by")}}
        if local:
            d["bytes"] = _du(os.path.join(p, split))
            if d.get("frames"):
                d["bytes_per_frame"] = d["bytes"] / d["frames"]
        info["splits"][split] = d
    if local:
        info["bytes"] = _du(p)
    return info


def format_inspect(info: dict) -> str:
    """Human-readable lines for :func:`inspect_store`."""
    lines = [f"store {info['store']}  schema {info['schema']}  dataset {info['dataset']}  "
             f"{'complete' if info['complete'] else 'INCOMPLETE'}",
             f"  made by {info['created_by']} from {info['source']}  fps {info['fps']}"]
    if info.get("coordinate_frame"):
        lines.append(f"  world: {info['coordinate_frame']}")
    prep = info.get("prepare") or {}
    if prep:
        keys = ("step", "hands", "max_distance", "points", "window", "stride", "seed", "chunk", "include_evaluation")
        lines.append("  prepare: " + ", ".join(f"{k}={prep[k]}" for k in keys if k in prep))
    if info.get("mano"):
        lines.append("  MANO sha256: " + ", ".join(f"{k} {v[:12]}" for k, v in info["mano"].items()))
    if "objects" in info:
        o = info["objects"]
        lines.append(f"  objects: {len(o['objects'])} ({o['entries']} entries with mirrors), "
                     f"{o['points_per_object']} points each")
    w = max([6] + [len(s) for s in info["splits"]])
    lines.append(f"  {'split':<{w}} {'frames':>8} {'left':>7} {'seqs':>5} {'clips':>6} {'windows':>8} {'MB':>8} {'KB/frame':>9}")
    for split, d in info["splits"].items():
        mb = d.get("bytes", 0) / 1e6
        kbf = d.get("bytes_per_frame", 0) / 1e3
        lines.append(f"  {split:<{w}} {d.get('frames', 0):>8} {d.get('left_frames', 0):>7} {d.get('sequences', 0):>5} "
                     f"{d.get('clips', 0):>6} {d.get('windows', 0):>8} {mb:>8.1f} {kbf:>9.1f}"
                     + ("" if d.get("ground_truth", True) else "  no ground truth (object poses and root joint only)"))
        for view, v in d.get("views", {}).items():
            extra = ", ".join(f"{k}={v[k]}" for k in ("mode", "sigmas", "seed") if k in v)
            lines.append(f"      view {view}{'' if v['complete'] else ' (INCOMPLETE)'} {extra}")
    if info.get("skipped"):
        lines.append(f"  skipped {len(info['skipped'])} bad sequence(s):")
        lines += [f"    {s['file']}: {s['error']}" for s in info["skipped"]]
    if "bytes" in info:
        lines.append(f"  on disk: {info['bytes'] / 1e6:.1f} MB")
    return "\n".join(lines)
