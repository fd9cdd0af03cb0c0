"""A thin trainer for HST-Net (or any registered model): a config dataclass and a plain loop.

    hoi train STORE --view perturbed/balanced --out runs/hst --preset tiny --steps 200
    python -m hstnet.train STORE --view perturbed/balanced --out runs/hst --preset tiny --steps 200
    torchrun --nproc_per_node 2 -m hstnet.train STORE --view perturbed/balanced --out runs/hst

``python -m hstnet.train`` takes the options of ``hoi train`` (its parser is built from
:class:`TrainConfig`'s fields, :func:`build_parser`); a bad option or a
:class:`hoidata.errors.HoiError` is one ``error: ...`` line on stderr, as with ``hoi``.
(One concept, a training run, in one file, as in nanoGPT's ``train.py``: the config, the
loop, validation, checkpoints and the torchrun entry point; a little over 500 lines.)

Writes ``RUN/config.json`` (everything that made the run: options, model config, store
and MANO hashes), ``RUN/log.jsonl`` (one JSON object per logged step: step, loss, lr,
windows_per_s; validation lines add val_mpjpe_mm and val_mpvpe_mm), ``RUN/last.pt``
and ``RUN/best.pt`` (lowest validation MPJPE). ``--resume`` continues from ``last.pt``
with the optimiser state, step counter, position in the epoch and RNG state. With ``--ema``
a moving average of the weights is what validates and what the checkpoints hand to
``hoi refine`` (docs/hstnet.md, "Weight averaging").
Loss: the squared L2 distance to the clean vertices (the paper's L_recons), in the
network's normalised units (see :class:`hstnet.model.HSTNet`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from hoidata import checks as B
from hoidata import open_store
from hoidata import store as st
from hoidata.errors import HoiError, StoreError
from hoidata.features import ANCHORS
from hoidata.mano import joints_from_verts
from hoidata.torchdata import ChunkAwareSampler
from hoidata.progress import log_lines, logger, progress_bar, set_progress

from .checkpoint import load_checkpoint
from .model import run_model
from .registry import build_model


def _int_in(lo: int, hi: int | None = None):
    """argparse type: an integer in ``[lo, hi]``."""
    def integer(text: str) -> int:
        try:
            x = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a valid integer") from None
        if x < lo or (hi is not None and x > hi):
            raise argparse.ArgumentTypeError(f"{x} is not in the range {B.describe_range(lo, hi)}")
        return x
    return integer


def _float_in(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False):
    """argparse type: a finite float in the range (NaN and infinities refused, as ``hoi``'s options)."""
    def number(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number (NaN and infinities are refused)")
        if x < lo or (lo_open and x == lo) or x > hi or (hi_open and x == hi):
            raise argparse.ArgumentTypeError(f"{x:g} is not in the range {B.describe_range(lo, hi, lo_open, hi_open)}")
        return x
    return number


def _option(default, help: str, **arg):
    """A :class:`TrainConfig` field that is also an option of ``python -m hstnet.train``
    (``--name-with-dashes``, or ``flags``; the rest goes to ``add_argument``)."""
    return field(default=default, metadata={"help": help, **arg})


@dataclass
class TrainConfig:
    """Every option of a training run (saved as RUN/config.json). The fields with a ``help``
    are the command-line options (:func:`build_parser`); ``workers`` is ``--loader-workers``."""

    store: str
    view: str = _option("perturbed/balanced", "Input view to refine (the paper trains on balanced).")
    out: str = _option("runs/hstnet", "Run folder: config.json, log.jsonl, last.pt, best.pt.", required=True)
    model: str = _option("hstnet", "A registered model (built-in: hstnet; plugins via the hoi.models entry points).")
    preset: str = _option("paper", "paper: the paper's sizes; small: a CPU-hour model; tiny: CPU smoke runs and "
                          "tests.", choices=["paper", "small", "tiny"])
    model_overrides: dict = field(default_factory=dict)
    anchor: str = _option("closest-vertex", "Tab. 3: which features array of the view to read.",
                          choices=list(ANCHORS))
    steps: int | None = _option(None, "Optimiser steps (default: --epochs).", type=_int_in(1))
    epochs: int | None = _option(None, "Epochs when --steps is not given (default 1).", type=_int_in(1))
    batch_size: int = _option(32, "Windows per optimiser step.", type=_int_in(1))
    lr: float = _option(3e-4, "Adam learning rate.", type=_float_in(0, B.LR_MAX, lo_open=True))
    weight_decay: float = _option(1e-6, "Adam weight decay.", type=_float_in(0, B.WEIGHT_DECAY_MAX))
    ema: float | None = _option(None, "Decay per step of an exponential moving average of the weights (e.g. "
                                "0.995): validation, best.pt and the model last.pt hands to hoi refine are the "
                                "average (docs/hstnet.md, \"Weight averaging\").",
                                type=_float_in(0, 1, lo_open=True, hi_open=True), metavar="DECAY")
    device: str = _option("auto", "Device to train on.", choices=["auto", "cpu", "cuda"])
    amp: bool = _option(False, "Mixed precision (bfloat16 on CPU, float16 on CUDA).", action="store_true")
    workers: int = _option(0, "torch DataLoader worker processes (0: load in this process).", type=_int_in(0, 64),
                           flags=["--loader-workers"])
    seed: int = _option(0, "Seed of the weights, the window order and the loader.", type=int)
    log_every: int = _option(10, "Steps between log lines.", type=_int_in(1))
    val_every: int = _option(200, "Steps between validations and checkpoints.", type=_int_in(1))
    val_windows: int | None = 256
    grad_clip: float | None = 1.0
    online_noise: str | None = _option(None, "Train on the clean hand with fresh noise every epoch instead of "
                                       "VIEW's fixed noise: a task (translation, pose, balanced) or a comma list "
                                       "that each window draws from per epoch; VIEW still validates.",
                                       metavar="TASKS")
    train_split: str = _option("train", "Split whose windows train the model.")
    val_split: str = _option("val", "Split that validates (skipped when the store lacks it or its view).")

    def __post_init__(self):
        # NaN passes every `> 0` test and would train to NaN weights and NaN in config.json
        from hoidata.checks import LR_MAX, WEIGHT_DECAY_MAX, check_number

        self.lr = check_number(self.lr, "--lr", lo=0, hi=LR_MAX, lo_open=True)
        self.weight_decay = check_number(self.weight_decay, "--weight-decay", lo=0, hi=WEIGHT_DECAY_MAX)
        if self.ema is not None:  # 1 would never move from the initial weights
            self.ema = check_number(self.ema, "--ema", lo=0, hi=1, lo_open=True, hi_open=True)
        if self.online_noise is not None:  # an unknown task is refused before anything is made
            from hoidata.online_noise import parse_tasks

            parse_tasks(self.online_noise)
        if self.grad_clip is not None:
            self.grad_clip = check_number(self.grad_clip, "grad_clip", lo=0, lo_open=True)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise HoiError("--device cuda: no CUDA device is available")
    return torch.device(name)


def mean_template(split) -> np.ndarray:
    """``(778, 3) float64``, metres: the mean MANO template of a :class:`hoidata.reader.Split`'s
    sequences (``sequences/v_template``), the rest hand the model groups vertices on."""
    t = np.asarray(split["sequences/v_template"][...])
    if not len(t):
        raise StoreError(f"{split.store.path}: split {split.name!r} has no sequences")
    return t.astype(np.float64).mean(axis=0)


def _to(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def _dist():
    """(rank, world, local_rank) from torchrun's environment; (0, 1, 0) otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _atomic_save(obj, path: Path) -> None:
    """Write ``path`` through ``PATH.tmp`` + rename: a kill leaves the old file or the new one
    (and perhaps the temp file, which the next run in the folder removes)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as fh:
        torch.save(obj, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


@torch.no_grad()
def validate(model, loader, regressor, device, amp: bool) -> dict:
    """Validation MPJPE (joints regressed from the predicted vertices) and MPVPE, mm."""
    model.eval()
    sj = sv = 0.0
    n = 0
    for batch in loader:
        b = _to(batch, device)
        with torch.autocast(device.type, enabled=amp, dtype=torch.bfloat16 if device.type == "cpu" else torch.float16):
            pred = run_model(model, b["verts_in"], b["feat_in"], b["object_centre"].mean(dim=1), b["rotation"],
                             b["translation"]).float()
        frames = pred.shape[0] * pred.shape[1]
        sv += (pred - b["verts_gt"]).norm(dim=-1).mean(dim=-1).sum().item()
        sj += (joints_from_verts(pred, regressor) - b["joints_gt"]).norm(dim=-1).mean(dim=-1).sum().item()
        n += frames
    model.train()
    return {"val_mpjpe_mm": 1000 * sj / max(n, 1), "val_mpvpe_mm": 1000 * sv / max(n, 1), "val_frames": n}


_STOP_AFTER: int | None = None


@contextlib.contextmanager
def stop_after(steps: int) -> Iterator[None]:
    """Within the block, :func:`train` stops after ``steps`` optimiser steps of a call, writing
    ``last.pt`` as at a checkpoint (the kill a resume starts from, for tests)."""
    global _STOP_AFTER
    old, _STOP_AFTER = _STOP_AFTER, int(steps)
    try:
        yield
    finally:
        _STOP_AFTER = old


def train(cfg: TrainConfig, *, resume: bool = False, overwrite: bool = False) -> dict:
    """Run (or resume) a training run; returns the last logged metrics.

    ``cfg.out`` must be new, empty or a previous hoi run (:func:`hoidata.outputs.check_run_out`);
    a previous run is continued with ``resume`` or, with ``overwrite``, its files are replaced
    once the store and the model have been checked (a refused run leaves the old one whole).
    Within :func:`stop_after` (tests), the run stops after that many optimiser steps, as a kill would.
    """
    rank, world, local_rank = _dist()
    device = _device(cfg.device)
    if world > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
            torch.cuda.set_device(device)
    from hoidata.outputs import check_run_out, clear_run, write_run_config

    if resume and overwrite:
        raise HoiError(f"{cfg.out}: --resume and --overwrite exclude each other")
    out = Path(cfg.out)
    last = out / "last.pt"
    # a link, a file, a store, a folder of someone else's files: refused, whatever the flags
    replacing = check_run_out(out, resume=resume, overwrite=overwrite) == "run" and overwrite
    resume_state = None
    if resume and not last.exists():
        # killed before its first checkpoint: nothing to continue, so start at step 0
        logger.info(f"{last}: no checkpoint yet; starting the run from step 0")
        resume = False
    if resume:
        resume_state = load_checkpoint(last)
        if not _same_run(resume_state.get("train_config", {}), cfg):
            raise HoiError(f"{last}: field 'train_config': this run was started with other options; "
                           "use the same options or another --out")
    elif last.exists() and not replacing:
        raise HoiError(f"{out}: a run already exists here; use --resume to continue it or another --out")
    torch.manual_seed(cfg.seed + rank)
    store = open_store(cfg.store)
    tsplit = store[cfg.train_split]
    if cfg.online_noise:
        from hoidata.online_noise import EpochIndexSampler, OnlineNoiseWindows, parse_tasks

        if cfg.anchor != "closest-vertex":
            raise HoiError(f"--online-noise computes the closest-vertex features; --anchor {cfg.anchor} "
                           "reads a stored view's (train on a view made with hoi features instead)")
        train_ds = OnlineNoiseWindows(cfg.store, cfg.train_split, parse_tasks(cfg.online_noise), seed=cfg.seed)
    else:
        train_ds = tsplit.windows(cfg.view, cfg.anchor)
    if not len(train_ds):
        raise StoreError(f"{cfg.store}: split {cfg.train_split!r} has no windows")
    val_ds = None
    if cfg.val_split in store:
        vsplit = store[cfg.val_split]
        if len(vsplit["windows/start"]) and (st.view_path(cfg.view) == "" or cfg.view in vsplit.views):
            val_ds = vsplit.windows(cfg.view, cfg.anchor)
            if cfg.val_windows:
                val_ds.starts = val_ds.starts[:cfg.val_windows]
    template = torch.tensor(mean_template(tsplit), dtype=torch.float32)
    overrides = dict(cfg.model_overrides)
    overrides.setdefault("feature_dim", train_ds.feature_dim)
    overrides.setdefault("window", train_ds.length)
    model, model_config = build_model(cfg.model, {"preset": cfg.preset, **overrides}, template)
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    # --ema: the running average of the weights is what validates, what best.pt holds and what
    # refine loads ("model" in a checkpoint); the trained weights go on as "train_model"
    averaged = None
    if cfg.ema:
        from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

        averaged = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema))  # buffers follow the model
    served = averaged.module if averaged is not None else model
    regressor = torch.from_numpy(tsplit.joint_regressor())  # validation MPJPE: joints of the predicted vertices
    if rank == 0:  # store, MANO files, windows and model are usable: the run folder is made only now
        out.mkdir(parents=True, exist_ok=True)
        for tmp in out.glob("*.pt.tmp"):  # a checkpoint save a kill cut short (_atomic_save)
            tmp.unlink(missing_ok=True)

    sampler = ChunkAwareSampler(train_ds, shuffle=True, seed=cfg.seed, num_replicas=world, rank=rank)
    if cfg.online_noise:  # each index carries its epoch: the noise drawn for it
        sampler = EpochIndexSampler(sampler, len(train_ds))
    batches_per_epoch = max(1, len(sampler) // cfg.batch_size)
    total_steps = cfg.steps if cfg.steps else (cfg.epochs or 1) * batches_per_epoch
    step, epoch, batch_in_epoch, best = 0, 0, 0, math.inf
    if resume_state is not None:
        model.load_state_dict(resume_state.get("train_model", resume_state["model"]))
        if averaged is not None:
            averaged.module.load_state_dict(resume_state["model"])
            averaged.n_averaged.fill_(resume_state["step"])  # one update per step since step 0
        opt.load_state_dict(resume_state["optimizer"])
        step, epoch, batch_in_epoch = resume_state["step"], resume_state["epoch"], resume_state["batch_in_epoch"]
        best = resume_state.get("best_val", math.inf)
        torch.set_rng_state(resume_state["rng_torch"])
        if rank == 0:
            _truncate_log(out / "log.jsonl", step)  # first: a damaged log is refused before "resuming"
            logger.info(f"resuming {out} at step {step} (epoch {epoch}, batch {batch_in_epoch})")
    net = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    store_attrs = store.attrs
    run_info = {"train": asdict(cfg), "model_name": cfg.model, "model_config": model_config,
                "store_params_hash": store_attrs.get("params_hash"), "mano": store_attrs.get("mano"),
                "world_size": world, "parameters": sum(p.numel() for p in model.parameters()),
                "hoi": store_attrs.get("created_by")}
    if rank == 0:
        if replacing:  # --overwrite: the previous run's files go only now that this run is set up
            kept = clear_run(out)
            if kept:
                logger.info(f"{out}: replaced the previous run; kept files hoi train did not write: {', '.join(kept)}")
        write_run_config(out, json.dumps(st.json_safe(run_info), indent=2, sort_keys=True))

    def checkpoint(path: Path, extra: dict | None = None) -> None:
        state = {"model": served.state_dict(), "optimizer": opt.state_dict(), "step": step, "epoch": epoch,
                 "batch_in_epoch": batch_in_epoch, "best_val": best, "rng_torch": torch.get_rng_state(),
                 "model_name": cfg.model, "model_config": model_config, "template": template,
                 "train_config": st.json_safe(asdict(cfg)), "store_params_hash": store_attrs.get("params_hash"),
                 **(extra or {})}
        if averaged is not None:
            state["train_model"] = model.state_dict()
        _atomic_save(state, path)

    def val_loader():
        from torch.utils.data import DataLoader

        return DataLoader(val_ds, batch_size=cfg.batch_size, shuffle=False, num_workers=0)

    scale = float(model_config.get("scale", 0.1))  # loss in the network's normalised units
    amp_dtype = torch.bfloat16 if device.type == "cpu" else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=cfg.amp and device.type == "cuda")
    # a run from step 0 replaces the log of a run killed before its first checkpoint
    logf = open(out / "log.jsonl", "a" if resume_state is not None else "w") if rank == 0 else None
    metrics: dict = {}
    done_here = 0
    t_log, seen = time.perf_counter(), 0
    from torch.utils.data import DataLoader


    drop_last = len(sampler) >= cfg.batch_size
    stopped = False
    # one loader for the run: with workers, persistent_workers keeps each worker's chunk
    # cache warm across epochs (a new loader per epoch would start every cache cold)
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler, num_workers=cfg.workers,
                        drop_last=drop_last, persistent_workers=cfg.workers > 0,
                        # its own generator: a loader must not draw from the global RNG, or a
                        # resumed run's RNG state would drift from an uninterrupted one's
                        generator=torch.Generator().manual_seed(cfg.seed),
                        multiprocessing_context="fork" if cfg.workers and sys.platform == "linux" else None)
    with progress_bar("train", total_steps, unit="steps", enabled=None if rank == 0 else False) as advance:
        advance(step)
        while step < total_steps and not stopped:
            sampler.set_epoch(epoch)
            sampler.skip = batch_in_epoch * cfg.batch_size
            for batch in loader:
                b = _to(batch, device)
                with torch.autocast(device.type, enabled=cfg.amp, dtype=amp_dtype):
                    pred = run_model(net, b["verts_in"], b["feat_in"], b["object_centre"].mean(dim=1),
                                     b["rotation"], b["translation"])
                loss = (((pred.float() - b["verts_gt"]) / scale) ** 2).sum(-1).mean()
                opt.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                if cfg.grad_clip:
                    scaler.unscale_(opt)
                    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                scaler.step(opt)
                scaler.update()
                if averaged is not None:
                    averaged.update_parameters(model)
                step += 1
                batch_in_epoch += 1
                done_here += 1
                seen += pred.shape[0] * world
                advance(1)
                if rank == 0 and (step % cfg.log_every == 0 or step == total_steps):
                    now = time.perf_counter()
                    metrics = {"step": step, "epoch": epoch, "loss": float(loss.item()),
                               "lr": opt.param_groups[0]["lr"], "windows_per_s": seen / max(now - t_log, 1e-9)}
                    logf.write(json.dumps(metrics) + "\n")
                    logf.flush()
                    t_log, seen = now, 0
                if rank == 0 and val_ds is not None and (step % cfg.val_every == 0 or step == total_steps):
                    v = validate(served, val_loader(), regressor, device, cfg.amp)
                    metrics = {"step": step, "epoch": epoch, **v}
                    logf.write(json.dumps(metrics) + "\n")
                    logf.flush()
                    if v["val_mpjpe_mm"] < best:
                        best = v["val_mpjpe_mm"]
                        checkpoint(out / "best.pt")
                stopped = _STOP_AFTER is not None and done_here >= _STOP_AFTER
                if rank == 0 and (step % cfg.val_every == 0 or step == total_steps or stopped):
                    checkpoint(last)
                if step >= total_steps or stopped:
                    break
            else:  # the epoch ran out
                epoch += 1
                batch_in_epoch = 0
    if rank == 0:
        if val_ds is None and not (out / "best.pt").exists():
            checkpoint(out / "best.pt")
        logf.close()
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return {"step": step, "epoch": epoch, "best_val_mpjpe_mm": best, "out": str(out), **metrics}


def _same_run(saved: dict, cfg: TrainConfig) -> bool:
    keys = ("store", "view", "model", "preset", "model_overrides", "anchor", "batch_size", "lr", "weight_decay", "seed",
            "online_noise", "ema")
    mine = st.json_safe(asdict(cfg))
    return all(saved.get(k) == mine.get(k) for k in keys)


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines past ``step`` (written after the checkpoint a resume starts from)."""
    if not path.exists():
        return
    from hoidata.runlog import read_run_log

    # a damaged line is a one-line error naming the file and the line (a torn last one is dropped)
    keep = [text for _, rec, text in read_run_log(path) if rec.get("step", 0) <= step]
    path.write_text("".join(ln + "\n" for ln in keep))


#: The options of ``hoi train`` that are not :class:`TrainConfig` fields: (flags, add_argument keywords).
_RUN_OPTIONS = (
    (("--config",), dict(dest="config_file", default=None, metavar="FILE",
                         help='JSON file of model config overrides (e.g. {"spatial": "pointnet"}).')),
    (("--spatial",), dict(default=None, choices=["hierarchical", "pointnet"], help="Tab. 4 ablation.")),
    (("--temporal",), dict(default=None, choices=["long-short", "short-long", "long-only"], help="Tab. 4 ablation.")),
    (("--resume",), dict(action="store_true", help="Continue RUN/last.pt (optimiser, step, epoch position, RNG).")),
    (("--overwrite",), dict(action="store_true", help="Replace the previous hoi run in RUN (its config.json, "
                                                       "log.jsonl, last.pt, best.pt); a folder hoi did not write "
                                                       "is refused even so.")),
    (("--quiet",), dict(action="store_true", help="No progress display.")),
    (("--debug",), dict(action="store_true", help="Show full tracebacks instead of one-line errors.")),
)

#: Old option names still taken, hidden, as in ``hoi train``: old -> new (a warning names the new one).
RENAMED = {"--workers": "--loader-workers"}

PROG = "python -m hstnet.train"


class _Parser(argparse.ArgumentParser):
    """argparse with ``hoi``'s one-line usage errors (exit 2) instead of the usage block."""

    def error(self, message: str):
        msg = " ".join(message.split())
        sys.stderr.write(f"error: {self.prog}: {msg} (see '{self.prog} --help')\n")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m hstnet.train``: STORE, one option per :class:`TrainConfig`
    field with a ``help`` (defaults from the dataclass), then ``--config``, ``--spatial``,
    ``--temporal`` (into ``model_overrides``), ``--resume``, ``--overwrite``, ``--quiet``,
    ``--debug``: the options of ``hoi train``."""
    ap = _Parser(prog=PROG, allow_abbrev=False,
                 description="Train a refiner on STORE: windows of VIEW (input) against the clean view (target).")
    ap.add_argument("store", metavar="STORE", help="A hoi store (docs/store.md).")
    for f in fields(TrainConfig):
        if "help" not in f.metadata:
            continue
        arg = dict(f.metadata)
        flags = arg.pop("flags", ["--" + f.name.replace("_", "-")])
        shown = "" if f.default is None or f.default is False or "required" in arg else f" (default: {f.default})"
        arg["help"] = arg["help"] + shown
        ap.add_argument(*flags, dest=f.name, default=f.default, **arg)
    for flags, arg in _RUN_OPTIONS:
        ap.add_argument(*flags, **arg)
    actions = {flag: a for a in ap._actions for flag in a.option_strings}
    for old, new in RENAMED.items():
        ap.add_argument(old, dest=_was(old), default=None, type=actions[new].type, help=argparse.SUPPRESS)
        actions[new].help += f" (was {old})"
    return ap


def _was(old: str) -> str:
    return "_was_" + old.lstrip("-").replace("-", "_")


def parse_args(argv: list[str]) -> argparse.Namespace:
    """``argv`` parsed by :func:`build_parser`; an old option name (:data:`RENAMED`) is taken as
    the new one with a one-line warning on stderr, both at once is a usage error (as ``hoi``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    actions = {flag: a for a in parser._actions for flag in a.option_strings}
    for old, new in RENAMED.items():
        value = getattr(args, _was(old))
        delattr(args, _was(old))
        if value is None:
            continue
        if any(a == new or a.startswith(new + "=") for a in argv):
            parser.error(f"{old} and {new} are one option ({old} is its old name): give {new} only")
        sys.stderr.write(f"warning: {PROG}: {old} is now {new} (the old name goes in the next release)\n")
        setattr(args, actions[new].dest, value)
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    return args


def model_overrides(config_file: str | None, spatial: str | None = None, temporal: str | None = None) -> dict:
    """The model config overrides of ``hoi train`` / ``python -m hstnet.train``: the ``--config``
    JSON object, then ``--spatial`` and ``--temporal``. A ``--config`` that cannot be read or is
    not a JSON object is a :class:`hoidata.errors.InputError` naming the file."""
    from hoidata.errors import InputError

    overrides = {}
    if config_file:
        try:
            with open(config_file) as fh:
                overrides = json.loads(fh.read())
        except OSError as err:
            raise InputError(config_file, None, f"--config: cannot read ({err.strerror or err})") from None
        except ValueError as err:
            raise InputError(config_file, None, f"--config: not JSON ({err})") from None
        if not isinstance(overrides, dict):
            raise InputError(config_file, None, f"--config: not a JSON object of model config overrides "
                                                f"(got {type(overrides).__name__})")
    if spatial:
        overrides["spatial"] = spatial
    if temporal:
        overrides["temporal"] = temporal
    return overrides


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed options (:func:`model_overrides` from ``--config``,
    ``--spatial`` and ``--temporal``)."""
    opts = {f.name: getattr(args, f.name) for f in fields(TrainConfig) if "help" in f.metadata}
    return TrainConfig(store=args.store, model_overrides=model_overrides(args.config_file, args.spatial,
                                                                         args.temporal), **opts)


def main(argv: list[str] | None = None) -> None:
    """``python -m hstnet.train`` / torchrun entry: the options of ``hoi train`` (argparse, from
    :class:`TrainConfig`). A :class:`hoidata.errors.HoiError` is one ``error: ...`` line on
    stderr and exits with its code; Ctrl-C one line, exit 130; ``--debug`` shows tracebacks."""
    args = parse_args([str(a) for a in (sys.argv[1:] if argv is None else argv)])
    try:
        cfg = config_from_args(args)
        set_progress(False if args.quiet else None)
        with log_lines("stderr"):
            res = train(cfg, resume=args.resume, overwrite=args.overwrite)
    except HoiError as err:
        if args.debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("interrupted: rerun with --resume to continue", file=sys.stderr)
        sys.exit(130)
    except Exception as err:  # an internal error: one line too, the traceback with --debug
        if args.debug:
            raise
        msg = " ".join(str(err).split()) or type(err).__name__
        print(f"internal error: {type(err).__name__}: {msg} (rerun with --debug for the traceback)", file=sys.stderr)
        sys.exit(1)
    if _dist()[0] == 0:
        print(f"run {res['out']}: step {res['step']}, best val MPJPE {res['best_val_mpjpe_mm']:.2f} mm")


if __name__ == "__main__":
    main()
