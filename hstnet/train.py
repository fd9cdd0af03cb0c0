"""A thin trainer for HST-Net (or any registered model): a config dataclass and a plain loop.

    hoi train STORE --view perturbed/balanced --out runs/hst --preset tiny --steps 200
    torchrun --nproc_per_node 2 -m hstnet.train STORE --view perturbed/balanced --out runs/hst

Writes ``RUN/config.json`` (everything that made the run: options, model config, store
and MANO hashes), ``RUN/log.jsonl`` (one JSON object per logged step: step, loss, lr,
windows_per_s; validation lines add val_mpjpe_mm and val_mpvpe_mm), ``RUN/last.pt``
and ``RUN/best.pt`` (lowest validation MPJPE). ``--resume`` continues from ``last.pt``
with the optimiser state, step counter, position in the epoch and RNG state.
Loss: the squared L2 distance to the clean vertices (the paper's L_recons), in the
network's normalised units (see :class:`hstnet.model.HSTNet`).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from hoidata import store as st
from hoidata.errors import HoiError, StoreError
from hoidata.torchdata import ChunkAwareSampler, WindowDataset

from .checkpoint import load_checkpoint
from .model import run_model
from .registry import build_model


@dataclass
class TrainConfig:
    """Every option of a training run (saved as RUN/config.json)."""

    store: str
    view: str = "perturbed/balanced"
    out: str = "runs/hstnet"
    model: str = "hstnet"
    preset: str = "paper"
    model_overrides: dict = field(default_factory=dict)
    anchor: str = "closest-vertex"
    steps: int | None = None
    epochs: int | None = None
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-6
    device: str = "auto"
    amp: bool = False
    workers: int = 0
    seed: int = 0
    log_every: int = 10
    val_every: int = 200
    val_windows: int | None = 256
    grad_clip: float | None = 1.0
    train_split: str = "train"
    val_split: str = "val"

    def __post_init__(self):
        # NaN passes every `> 0` test and would train to NaN weights and NaN in config.json
        from hoidata.checks import LR_MAX, WEIGHT_DECAY_MAX, check_number

        self.lr = check_number(self.lr, "--lr", lo=0, hi=LR_MAX, lo_open=True)
        self.weight_decay = check_number(self.weight_decay, "--weight-decay", lo=0, hi=WEIGHT_DECAY_MAX)
        if self.grad_clip is not None:
            self.grad_clip = check_number(self.grad_clip, "grad_clip", lo=0, lo_open=True)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise HoiError("--device cuda: no CUDA device is available")
    return torch.device(name)


def joint_regressor(store_path: str, mano: str | None = None) -> torch.Tensor:
    """(16, 778) dense MANO joint regressor of the store's model (for validation MPJPE)."""
    from hoidata.mano import store_joint_regressor

    return torch.from_numpy(store_joint_regressor(st.open_group(store_path), mano, store_path))


def joints_from_verts(verts: torch.Tensor, regressor: torch.Tensor) -> torch.Tensor:
    """(..., 778, 3) -> (..., 21, 3): regressed MANO joints, then the 5 tip vertices."""
    from hoidata.mano import TIP_VERTEX_IDS

    j = torch.einsum("jv,...vc->...jc", regressor.to(verts), verts)
    return torch.cat([j, verts[..., list(TIP_VERTEX_IDS), :]], dim=-2)


def mean_template(store_path: str, split: str) -> np.ndarray:
    """The mean MANO template of a split's sequences (778, 3), metres: the rest hand for grouping."""
    g = st.open_group(store_path)
    t = g[split]["sequences/v_template"][:]
    if not len(t):
        raise StoreError(f"{store_path}: split {split!r} has no sequences")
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


def train(cfg: TrainConfig, *, resume: bool = False, overwrite: bool = False, show_progress: bool | None = None,
          log=print, _stop_after: int | None = None) -> dict:
    """Run (or resume) a training run; returns the last logged metrics.

    ``cfg.out`` must be new, empty or a previous hoi run (:func:`pipelines.outputs.check_run_out`);
    a previous run is continued with ``resume`` or, with ``overwrite``, its files are replaced
    once the store and the model have been checked (a refused run leaves the old one whole).
    ``_stop_after`` (tests) stops after that many optimiser steps in this call, as a kill would.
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
    from pipelines.outputs import check_run_out, clear_run, write_run_config

    if resume and overwrite:
        raise HoiError(f"{cfg.out}: --resume and --overwrite exclude each other")
    out = Path(cfg.out)
    last = out / "last.pt"
    # a link, a file, a store, a folder of someone else's files: refused, whatever the flags
    replacing = check_run_out(out, resume=resume, overwrite=overwrite) == "run" and overwrite
    resume_state = None
    if resume and not last.exists():
        # killed before its first checkpoint: nothing to continue, so start at step 0
        log(f"{last}: no checkpoint yet; starting the run from step 0")
        resume = False
    if resume:
        resume_state = load_checkpoint(last)
        if not _same_run(resume_state.get("train_config", {}), cfg):
            raise HoiError(f"{last}: field 'train_config': this run was started with other options; "
                           "use the same options or another --out")
    elif last.exists() and not replacing:
        raise HoiError(f"{out}: a run already exists here; use --resume to continue it or another --out")
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        for tmp in out.glob("*.pt.tmp"):  # a checkpoint save a kill cut short (_atomic_save)
            tmp.unlink(missing_ok=True)

    torch.manual_seed(cfg.seed + rank)
    train_ds = WindowDataset(cfg.store, cfg.train_split, cfg.view, cfg.anchor)
    if not len(train_ds):
        raise StoreError(f"{cfg.store}: split {cfg.train_split!r} has no windows")
    val_ds = None
    g = st.open_group(cfg.store)
    if (cfg.val_split in g and g[cfg.val_split]["windows/start"].shape[0]
            and (st.view_path(cfg.view) == "" or cfg.view in g[cfg.val_split])):
        val_ds = WindowDataset(cfg.store, cfg.val_split, cfg.view, cfg.anchor)
        if cfg.val_windows:
            val_ds.starts = val_ds.starts[:cfg.val_windows]
    template = torch.tensor(mean_template(cfg.store, cfg.train_split), dtype=torch.float32)
    overrides = dict(cfg.model_overrides)
    overrides.setdefault("feature_dim", train_ds.feature_dim)
    overrides.setdefault("window", train_ds.length)
    model, model_config = build_model(cfg.model, {"preset": cfg.preset, **overrides}, template)
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    regressor = joint_regressor(cfg.store)

    sampler = ChunkAwareSampler(train_ds, shuffle=True, seed=cfg.seed, num_replicas=world, rank=rank)
    batches_per_epoch = max(1, len(sampler) // cfg.batch_size)
    total_steps = cfg.steps if cfg.steps else (cfg.epochs or 1) * batches_per_epoch
    step, epoch, batch_in_epoch, best = 0, 0, 0, math.inf
    if resume_state is not None:
        model.load_state_dict(resume_state["model"])
        opt.load_state_dict(resume_state["optimizer"])
        step, epoch, batch_in_epoch = resume_state["step"], resume_state["epoch"], resume_state["batch_in_epoch"]
        best = resume_state.get("best_val", math.inf)
        torch.set_rng_state(resume_state["rng_torch"])
        if rank == 0:
            _truncate_log(out / "log.jsonl", step)  # first: a damaged log is refused before "resuming"
            log(f"resuming {out} at step {step} (epoch {epoch}, batch {batch_in_epoch})")
    net = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    store_attrs = st.hoi_attrs(g)
    run_info = {"train": asdict(cfg), "model_name": cfg.model, "model_config": model_config,
                "store_params_hash": store_attrs.get("params_hash"), "mano": store_attrs.get("mano"),
                "world_size": world, "parameters": sum(p.numel() for p in model.parameters()),
                "hoi": store_attrs.get("created_by")}
    if rank == 0:
        if replacing:  # --overwrite: the previous run's files go only now that this run is set up
            kept = clear_run(out)
            if kept:
                log(f"{out}: replaced the previous run; kept files hoi train did not write: {', '.join(kept)}")
        write_run_config(out, json.dumps(st.json_safe(run_info), indent=2, sort_keys=True))

    def checkpoint(path: Path, extra: dict | None = None) -> None:
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step, "epoch": epoch,
                 "batch_in_epoch": batch_in_epoch, "best_val": best, "rng_torch": torch.get_rng_state(),
                 "model_name": cfg.model, "model_config": model_config, "template": template,
                 "train_config": st.json_safe(asdict(cfg)), "store_params_hash": store_attrs.get("params_hash"),
                 **(extra or {})}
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

    from hoidata.progress import progress_bar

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
    with progress_bar("train", total_steps, unit="steps", enabled=show_progress if rank == 0 else False) as advance:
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
                    v = validate(model, val_loader(), regressor, device, cfg.amp)
                    metrics = {"step": step, "epoch": epoch, **v}
                    logf.write(json.dumps(metrics) + "\n")
                    logf.flush()
                    if v["val_mpjpe_mm"] < best:
                        best = v["val_mpjpe_mm"]
                        checkpoint(out / "best.pt")
                stopped = _stop_after is not None and done_here >= _stop_after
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
    keys = ("store", "view", "model", "preset", "model_overrides", "anchor", "batch_size", "lr", "weight_decay", "seed")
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


def main(argv: list[str] | None = None) -> None:
    """``python -m hstnet.train`` / torchrun entry: the same options as ``hoi train``."""
    from cli import cli

    cli.main(args=["train"] + list(sys.argv[1:] if argv is None else argv), prog_name="hstnet.train")


if __name__ == "__main__":
    main()
