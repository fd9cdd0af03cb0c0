"""Post-optimisation (paper, "Post Optimization"): fit MANO to the coarse vertices of a clip.

One shape ``beta`` shared by the clip, per-frame pose, orientation and translation,
initialised from the view's parameters, minimising

    L = w_data * mean ||MANO(beta, theta_t) - H'_t||^2            (consistency, mm^2)
      + w_accel * mean ||J_{t+1} - 2 J_t + J_{t-1}||^2            (joint acceleration, mm^2)
      + w_pose_vel * mean ||theta_{t+1} - theta_t||^2             (pose velocity)
      + w_beta * ||beta||^2

batched over all frames of the clip with Adam, stopping when the loss has not improved
by ``tol`` (relative) over ``patience`` iterations or after ``iterations``. Mirrored
(left-hand) clips run MANO_LEFT and mirror its output, like the clean view.

The start matters on a budget of tens of iterations: the view's parameters carry the
very noise being removed, and 60 Adam steps from them left the fit jittery (balanced
task: accel 6.2 mm/frame^2 against 0.6 for the coarse target). So the hand pose is first
low-passed along the clip (``init_sigma`` frames) and each frame's translation shifted so
the initial mesh's centroid sits on the coarse one's (closed form).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from hoidata.mano import ManoLayer


@dataclass
class PostOptConfig:
    iterations: int = 200
    lr: float = 0.01             # hand pose (PCA units) and orientation (radians)
    lr_transl: float = 5e-4      # metres: Adam steps are ~lr, so metres need their own (0.01 = 1 cm jumps)
    w_data: float = 1.0
    w_accel: float = 1.0
    w_pose_vel: float = 10.0
    w_beta: float = 0.01
    tol: float = 1e-4
    patience: int = 10
    init_sigma: float = 2.0      # frames; Gaussian low-pass of the initial hand pose (0: as given)
    align_init: bool = True      # shift each frame's initial translation onto the coarse centroid

    def __post_init__(self):
        # recorded in the view's attrs (post_opt): NaN there would be invalid JSON, and a NaN
        # weight or step turns every fitted hand into NaN
        from hoidata.checks import POSTOPT_WEIGHT_MAX, check_number

        for name in ("lr", "lr_transl"):
            setattr(self, name, check_number(getattr(self, name), f"post_opt.{name}", lo=0, lo_open=True, hi=10.0))
        for name in ("w_data", "w_accel", "w_pose_vel", "w_beta"):
            flag = {"w_accel": "--w-accel", "w_pose_vel": "--w-pose-vel"}.get(name, f"post_opt.{name}")
            setattr(self, name, check_number(getattr(self, name), flag, lo=0, hi=POSTOPT_WEIGHT_MAX))
        self.tol = check_number(self.tol, "post_opt.tol", lo=0)
        self.init_sigma = check_number(self.init_sigma, "post_opt.init_sigma", lo=0, hi=1000.0)
        for name in ("iterations", "patience"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                from hoidata.errors import InputError

                raise InputError(None, f"post_opt.{name}", f"expected a whole number >= 1, got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)


_MIRROR = torch.tensor([-1.0, 1.0, 1.0])


def fit_clip(layer: ManoLayer, coarse: np.ndarray, init: dict[str, np.ndarray], *, is_left: bool,
             v_template: np.ndarray | None = None, betas: np.ndarray | None = None,
             cfg: PostOptConfig | None = None) -> dict:
    """Fit MANO to ``coarse (L, 778, 3)`` metres (right-hand convention) for one clip.

    ``init`` holds ``global_orient (L,3)``, ``hand_pose (L,D)``, ``transl (L,3)`` in the
    source convention (left-hand parameters for a left clip). Returns ``verts (L,778,3)``,
    ``joints (L,21,3)`` float32 metres (right-hand convention), the fitted ``params`` and
    ``info`` (iterations, final loss terms, seconds).
    """
    cfg = cfg or PostOptConfig()
    t0 = time.perf_counter()
    target = torch.as_tensor(np.asarray(coarse, np.float32))
    pose0 = np.asarray(init["hand_pose"], np.float64)
    if cfg.init_sigma > 0 and len(pose0) > 2:
        from scipy.ndimage import gaussian_filter1d

        pose0 = gaussian_filter1d(pose0, cfg.init_sigma, axis=0, mode="nearest")
    go = torch.tensor(np.asarray(init["global_orient"], np.float32), requires_grad=True)
    hp = torch.tensor(pose0.astype(np.float32), requires_grad=True)
    tr = torch.tensor(np.asarray(init["transl"], np.float32), requires_grad=True)
    beta = torch.tensor(np.zeros(10, np.float32) if betas is None else np.asarray(betas, np.float32),
                        requires_grad=True)
    tmpl = None if v_template is None else torch.as_tensor(np.asarray(v_template, np.float32))
    mirror = _MIRROR if is_left else None

    def forward():
        v, j = layer.forward_torch(go, hp, tr, beta[None].expand(len(go), -1), tmpl)
        if mirror is not None:
            v, j = v * mirror, j * mirror
        return v, j

    def terms(v, j):
        data = ((v - target) * 1000).pow(2).sum(-1).mean()
        acc = ((j[2:] - 2 * j[1:-1] + j[:-2]) * 1000).pow(2).sum(-1).mean() if len(j) > 2 else v.new_zeros(())
        pvel = ((hp[1:] - hp[:-1]).pow(2).sum(-1).mean() + (go[1:] - go[:-1]).pow(2).sum(-1).mean()
                if len(hp) > 1 else v.new_zeros(()))
        return data, acc, pvel

    if cfg.align_init:
        with torch.no_grad():
            v0, _ = forward()
            shift = (target - v0).mean(dim=1)              # (L, 3), output (right-hand) frame
            tr += shift * mirror if mirror is not None else shift  # M is its own inverse
    opt = torch.optim.Adam([{"params": [go, hp, beta]}, {"params": [tr], "lr": cfg.lr_transl}], lr=cfg.lr)
    best, since, it = float("inf"), 0, 0
    best_state = [p.detach().clone() for p in (go, hp, tr, beta)]
    history = []
    for it in range(1, cfg.iterations + 1):
        v, j = forward()
        data, acc, pvel = terms(v, j)
        loss = cfg.w_data * data + cfg.w_accel * acc + cfg.w_pose_vel * pvel + cfg.w_beta * beta.pow(2).sum()
        opt.zero_grad()
        loss.backward()
        val = float(loss.item())  # the loss of the current parameters, before this step
        history.append(val)
        if val < best:
            best_state = [p.detach().clone() for p in (go, hp, tr, beta)]
        opt.step()
        if val < best * (1 - cfg.tol):
            best, since = val, 0
        else:
            best = min(best, val)
            since += 1
            if since >= cfg.patience:
                break
    with torch.no_grad():
        for p, b in zip((go, hp, tr, beta), best_state):  # the best iterate seen, not the last
            p.copy_(b)
        v, j = forward()
        data, acc, pvel = terms(v, j)
    return {
        "verts": v.detach().numpy().astype(np.float32), "joints": j.detach().numpy().astype(np.float32),
        "params": {"global_orient": go.detach().numpy(), "hand_pose": hp.detach().numpy(),
                   "transl": tr.detach().numpy(), "betas": beta.detach().numpy()},
        "info": {"iterations": it, "data_mm2": float(data), "accel_mm2": float(acc), "pose_vel": float(pvel),
                 "seconds": time.perf_counter() - t0, "frames": int(len(go))},
    }
