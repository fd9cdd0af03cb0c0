"""`hoi plot`: training curves of a run and bar charts of an evaluation, as PNG."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from hoidata.errors import InputError

from hoidata.outputs import check_file_out

EVAL_METRICS = [("mpjpe_mm", "MPJPE (mm)"), ("mpvpe_mm", "MPVPE (mm)"), ("iv_cm3", "IV (cm³)"),
                ("ciou_pct", "C-IoU (%)"), ("pd_mm", "PD (mm)"), ("accel_mm", "Accel (mm)")]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _num(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _save(fig, out) -> dict:
    out = os.fspath(out)
    fig.savefig(out, format="png", dpi=100)
    w, h = (int(round(v)) for v in fig.get_size_inches() * 100)
    _plt().close(fig)
    return {"path": out, "bytes": os.path.getsize(out), "width": w, "height": h}


def read_log(run_dir) -> tuple[list[dict], list[dict]]:
    """``(train_lines, val_lines)`` of ``RUN/log.jsonl``: a torn last line (a killed run) is left
    out, any other damaged line is an error naming the file and the line
    (:func:`hoidata.runlog.read_run_log`)."""
    from hoidata.runlog import read_run_log

    path = Path(run_dir) / "log.jsonl"
    if not path.is_file():
        raise InputError(path, None, "no training log (is this a run directory of hoi train?)")
    train, val = [], []
    for _, rec, _ in read_run_log(path):
        if _num(rec.get("step")) is None:
            continue
        if _num(rec.get("val_mpjpe_mm")) is not None or _num(rec.get("val_mpvpe_mm")) is not None:
            val.append(rec)
        if _num(rec.get("loss")) is not None:
            train.append(rec)
    return train, val


def plot_run(run_dir, out, *, overwrite: bool = False) -> dict:
    """Training loss (log y) and validation MPJPE/MPVPE against step, side by side, as PNG.

    Returns ``{"path", "bytes", "width", "height", "train_points", "val_points"}``. An existing
    ``out`` that is not a PNG needs ``overwrite`` (:func:`hoidata.outputs.check_file_out`).
    """
    check_file_out(out, overwrite=overwrite)
    train, val = read_log(run_dir)
    if not train and not val:
        raise InputError(Path(run_dir) / "log.jsonl", None, "no loss or validation lines to plot")
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    if train:
        steps = [r["step"] for r in train]
        loss = [_num(r["loss"]) for r in train]
        a1.plot(steps, loss, color="tab:blue", lw=1.2)
        if all(v is not None and v > 0 for v in loss):
            a1.set_yscale("log")
    else:
        a1.text(0.5, 0.5, "no training lines", ha="center", va="center", transform=a1.transAxes)
    a1.set_xlabel("step")
    a1.set_ylabel("training loss")
    a1.set_title("training loss")
    a1.grid(True, which="both", alpha=0.3)
    if val:
        for key, label, c in (("val_mpjpe_mm", "MPJPE", "tab:red"), ("val_mpvpe_mm", "MPVPE", "tab:green")):
            pts = [(r["step"], _num(r.get(key))) for r in val if _num(r.get(key)) is not None]
            if pts:
                a2.plot(*zip(*pts), marker="o", ms=3, color=c, label=label)
        a2.legend()
    else:
        a2.text(0.5, 0.5, "no validation lines", ha="center", va="center", transform=a2.transAxes)
    a2.set_xlabel("step")
    a2.set_ylabel("mm")
    a2.set_title("validation")
    a2.grid(True, alpha=0.3)
    fig.suptitle(str(run_dir))
    fig.tight_layout()
    res = _save(fig, out)
    res.update({"train_points": len(train), "val_points": len(val)})
    return res


def plot_eval(eval_json, out, *, overwrite: bool = False) -> dict:
    """Grouped bars (one panel per metric, one bar per view) of a ``hoi eval --json`` file.

    Metrics absent from every view are left out; a missing/NaN value has no bar.
    Returns ``{"path", "bytes", "width", "height", "views", "metrics"}``. An existing ``out``
    that is not a PNG needs ``overwrite`` (:func:`hoidata.outputs.check_file_out`).
    """
    check_file_out(out, overwrite=overwrite)
    path = Path(eval_json)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, None, "no such file") from None
    except json.JSONDecodeError as err:
        raise InputError(path, None, f"not JSON ({err.msg}, line {err.lineno})") from None
    views = data.get("views") if isinstance(data, dict) else None
    if not isinstance(views, dict) or not views:
        raise InputError(path, "views", "missing or empty: not the output of hoi eval --json")
    names = list(views)
    metrics = [(k, lab) for k, lab in EVAL_METRICS
               if any(_num((views[v] or {}).get(k)) is not None for v in names)]
    if not metrics:
        raise InputError(path, "views", f"no metric to plot ({', '.join(k for k, _ in EVAL_METRICS)})")
    plt = _plt()
    cols = min(3, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (key, label) in zip(axes.flat, metrics):
        vals = [_num((views[v] or {}).get(key)) for v in names]
        xs = list(range(len(names)))
        bars = ax.bar([x for x, v in zip(xs, vals) if v is not None], [v for v in vals if v is not None],
                      color=[colours[i % len(colours)] for i, v in enumerate(vals) if v is not None])
        ax.bar_label(bars, fmt="%.2f", fontsize=8)
        ax.set_xticks(xs, names, rotation=30, ha="right", fontsize=8)
        ax.set_title(label)
        ax.grid(True, axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    title = f"{path.name}"
    if isinstance(data, dict) and data.get("split"):
        title += f"  split {data['split']}, {data.get('frames', '?')} frames"
    fig.suptitle(title)
    fig.tight_layout()
    res = _save(fig, out)
    res.update({"views": names, "metrics": [k for k, _ in metrics]})
    return res
