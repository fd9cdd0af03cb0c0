"""`hoi report`: the layout of the paper's tables, regenerated on a prepared store.

Table 1: the five GRAB tasks (translation 0.01 / 0.02 m, pose 0.3 / 0.5, balanced
0.01 m & 0.3), rows Perturbation, the smoothing baselines and each checkpoint (refined
with post-optimisation), columns MPJPE, MPVPE, IV, C-IoU (plus PD and acceleration).
Tables 3 and 4: the balanced task, one row per checkpoint labelled by its config; Table 4
adds the "w/o post-optimization" row of each checkpoint. Table 5: the same rows on a
store prepared with ``--max-distance 0.30`` (the models trained at 0.15).

Views it needs are created (seeded) when missing and reused when present with the same
parameters, so a report can be rerun cheaply.
"""

from __future__ import annotations

import os
from dataclasses import asdict

from hoidata import store as st
from hoidata.perturb import Sigmas

from .baseline import run_baseline
from .evaluate import evaluate_store, format_table
from .perturb import perturb_store
from .refine import refine_store

TASKS = [
    ("GRAB-T (0.01)", "translation", Sigmas(trans=0.01), "t-0.01"),
    ("GRAB-T (0.02)", "translation", Sigmas(trans=0.02), "t-0.02"),
    ("GRAB-R (0.3)", "pose", Sigmas(pose=0.3), "r-0.3"),
    ("GRAB-R (0.5)", "pose", Sigmas(pose=0.5), "r-0.5"),
    ("GRAB-B (0.01 & 0.3)", "balanced", Sigmas(trans=0.01, rot=0.05, pose=0.3), "b-0.01-0.3"),
]
#: (view suffix, method, options, row label). The object-frame row shows how much of a
#: refiner's gain plain smoothing gets once it works relative to the object (docs/hstnet.md).
BASELINES = (("gaussian", "gaussian", {"sigma": 2.0}, "Gaussian smoothing (sigma 2 frames)"),
             ("savgol", "savgol", {"window": 9, "polyorder": 2}, "Savitzky-Golay (9, 2)"),
             ("gaussian-object", "gaussian", {"sigma": 6.0, "frame": "object"},
              "Gaussian smoothing in the object's frame (sigma 6)"))


def _ensure_perturbed(path: str, split: str, mode: str, sigmas: Sigmas, name: str, seed: int) -> str:
    g = st.open_group(path)
    view = f"perturbed/{name}"
    if view in g[split]:
        a = g[split][view].attrs
        if a.get("complete") and a.get("sigmas") == asdict(sigmas) and a.get("seed") == seed:
            return view
    perturb_store(path, mode=mode, sigmas=sigmas, name=name, seed=seed, splits=[split], workers=0,
                  overwrite=True, show_progress=False)
    return view


def _label(ckpt_path: str) -> str:
    from hstnet.checkpoint import load_checkpoint

    cfg = load_checkpoint(ckpt_path).get("model_config", {})
    bits = [cfg.get("preset", "?")]
    for key, default in (("spatial", "hierarchical"), ("temporal", "long-short")):
        if cfg.get(key, default) != default:
            bits.append(f"{key}={cfg[key]}")
    if cfg.get("feature_dim", 3) != 3:
        bits.append(f"features={cfg['feature_dim']}")
    return f"HST-Net [{', '.join(bits)}]"


def report(path: str | os.PathLike, *, table: int = 1, checkpoints: list[str] | None = None, split: str = "test",
           seed: int = 0, frames_sample: int | None = None, post_opt_iterations: int = 200,
           smoke: bool = False, log=print) -> dict:
    """Build one of the paper's tables; returns ``{"table", "tasks": [{title, labels, result}], "text"}``."""
    p = os.fspath(path)
    checkpoints = list(checkpoints or [])
    tasks = TASKS if table == 1 else [TASKS[-1]]
    g = st.open_group(p)
    if split in g:
        st.require_ground_truth(g[split], p, "hoi report evaluates against the clean hand")
    out = {"table": table, "store": p, "split": split, "tasks": []}
    texts = []
    if smoke:
        texts.append("SMOKE RUN: tiny model, short training, small synthetic data. Not a result.")
    from hstnet.postopt import PostOptConfig

    for title, mode, sig, name in tasks:
        log(f"{title}: views")
        view = _ensure_perturbed(p, split, mode, sig, name, seed)
        views, labels = [view], {view: "Perturbation"}
        if table == 1:
            for suffix, method, kw, label in BASELINES:
                bname = f"{name}-{suffix}"
                run_baseline(p, view=view, method=method, name=bname, splits=[split], overwrite=True,
                             show_progress=False, **kw)
                views.append(f"predictions/{bname}")
                labels[f"predictions/{bname}"] = label
        for k, ck in enumerate(checkpoints):
            rname = f"{name}-ckpt{k}"
            refine_store(p, checkpoint=ck, view=view, split=split, name=rname, overwrite=True,
                         postopt=PostOptConfig(iterations=post_opt_iterations), show_progress=False)
            lab = _label(ck)
            views.append(f"predictions/{rname}")
            labels[f"predictions/{rname}"] = lab
            if table == 4:
                views.append(f"predictions/{rname}-coarse")
                labels[f"predictions/{rname}-coarse"] = f"{lab} w/o post-optimization"
        res = evaluate_store(p, split=split, views=views, frames_sample=frames_sample, seed=seed, workers=0,
                             show_progress=False)
        out["tasks"].append({"title": title, "labels": labels, "result": res})
        texts.append(format_table(res, labels, title=f"Table {table}: {title}"))
    out["text"] = "\n\n".join(texts)
    return out
