"""What HST-Net's decoder output is added to, and the low-passed tracks it reads beside R.

Neither is in the paper (its decoder "reconstructs the position of each point"); the
reasons and measurements are in docs/hstnet.md, "What the decoder's output is added to".
:class:`hstnet.model.HSTNet` holds one :class:`CorrectionBase` built from its config:

- ``base="none"`` - the decoder's output is the refined vertex itself (the paper's reading).
- ``base="input"`` - the output is a correction added to the perturbed vertex h_i.
- ``base="lowpass"`` - added to a Gaussian low-pass of h_i over the window's frames
  (``base_sigma`` frames).
- ``base="mix"`` - added to a softmax-weighted mix of the ``decoder_lowpass`` tracks and the
  window mean; the weights come from :class:`MixGate` (per window, or per frame with
  ``gate="frame"`` or ``"temporal"``) plus one logit per candidate from the decoder's head (per vertex and frame).

Independently of the base, ``decoder_lowpass`` gives the decoder, per vertex and per sigma,
how far it is from its own low-passed track (in units of 1 cm); with ``base="mix"`` the
window mean is one more such track.

All tensors here are in the network's normalised frame: ``x (B, T, V, 3)``, metres divided
by ``scale``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

#: The values of ``HSTNetConfig.base``.
BASES = ("none", "input", "lowpass", "mix")
#: The values of ``HSTNetConfig.gate``: what one set of the mix's gate logits covers.
GATES = ("window", "frame", "temporal")


def gaussian_lowpass(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian filter along time of ``x (B, T, ...)``: sigma in frames, edges replicated,
    kernel cut at 4 sigma (as ``scipy.ndimage.gaussian_filter1d(mode="nearest")``)."""
    radius = max(1, int(4 * sigma + 0.5))
    k = torch.exp(-0.5 * (torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device) / sigma) ** 2)
    k = (k / k.sum()).view(1, 1, -1)
    b, t = x.shape[:2]
    flat = x.reshape(b, t, -1).transpose(1, 2).reshape(-1, 1, t)             # (B*rest, 1, T)
    out = F.conv1d(F.pad(flat, (radius, radius), mode="replicate"), k)
    return out.reshape(b, -1, t).transpose(1, 2).reshape(x.shape)


class MixGate(nn.Module):
    """How much to smooth: logits over the candidate tracks from how far each low-pass
    departs from the window mean (mean over vertices, in cm, and its log). A still hand's
    low-passes all sit on its mean (only noise is left), a moving hand's do not; a small MLP
    on these few numbers tells the two apart far sooner than the per-vertex decoder learns
    it (docs/hstnet.md).

    ``kind="window"``: one set of logits per window, from the departures averaged over its
    frames, ``(B, 1, K)``. ``kind="frame"``: one per frame, ``(B, T, K)``, from the frame's own
    departures beside the window's, so a window that holds both a reach and a still grasp
    can smooth each part as it needs. ``kind="temporal"``: one per frame, from those inputs
    and the speed of the mean vertex of the low-passes ``speed_of`` (indices into ``tracks``;
    mm/frame, and its log), read over the frame's neighbours (two convolutions of 9 frames
    along time, 17 frames seen): a frame's own departures are as noisy as the frame, its
    neighbours' say whether the hand is moving.
    """

    def __init__(self, n_lowpass: int, n_tracks: int, to_cm: float, hidden: int = 32, kind: str = "window",
                 speed_of: tuple = ()):
        super().__init__()
        if kind not in GATES:
            raise ValueError(f"gate must be one of {', '.join(GATES)}, got {kind!r}")
        self.to_cm = to_cm  # normalised units -> cm
        self.kind = kind
        if kind == "temporal":
            act = nn.SiLU  # smooth: a ReLU net on these unnormalised inputs died in some short runs
            conv = dict(kernel_size=9, padding=4, padding_mode="replicate")
            if not speed_of:
                raise ValueError("gate='temporal' needs the indices of the low-passes whose speed it reads")
            self.speed_of = tuple(speed_of)
            self.mlp = nn.Sequential(nn.Conv1d(4 * n_lowpass + 2 * len(self.speed_of), hidden, **conv), act(),
                                     nn.Conv1d(hidden, hidden, **conv), act(), nn.Conv1d(hidden, n_tracks, 1))
        else:
            n_in = (4 if kind == "frame" else 2) * n_lowpass
            self.mlp = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, n_tracks))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, tracks: list[torch.Tensor]) -> torch.Tensor:
        # tracks: the low-passes then the window mean, each (B, T, V, 3) in normalised units
        mean = tracks[-1]
        per_frame = torch.stack([(tr - mean).norm(dim=-1).mean(dim=2) for tr in tracks[:-1]], dim=-1) * self.to_cm
        spread = per_frame.mean(dim=1, keepdim=True)                           # (B, 1, n_lowpass)
        if self.kind != "window":
            spread = torch.cat([per_frame, spread.expand_as(per_frame)], dim=-1)  # (B, T, 2 n_lowpass)
        if self.kind != "temporal":
            return self.mlp(torch.cat([spread, spread.clamp_min(1e-4).log()], dim=-1))  # (B, 1 or T, K)
        centre = torch.stack([tracks[i].mean(dim=2) for i in self.speed_of], dim=-1)  # (B, T, 3, S)
        ends = torch.cat([centre[:, :1], centre, centre[:, -1:]], dim=1)      # edges replicated
        speed = (ends[:, 2:] - ends[:, :-2]).norm(dim=2) * (5 * self.to_cm)   # central difference, mm/frame
        f = torch.cat([spread, speed], dim=-1)                                 # (B, T, 2 n_lowpass + S)
        f = torch.cat([f, f.clamp_min(1e-2).log()], dim=-1)
        return self.mlp(f.transpose(1, 2)).transpose(1, 2)                     # (B, T, K)


class Tracks(NamedTuple):
    """The smoothed versions of one batch of inputs ``x (B, T, V, 3)``.

    ``decoder``: what the decoder reads beside R, in order: one ``(B, T, V, 3)`` low-pass per
    ``decoder_lowpass`` sigma, then (``base="mix"``) the window mean expanded to ``(B, T, V, 3)``;
    these are also the mix's candidates. ``fixed``: the base of ``"input"`` (x itself) and
    ``"lowpass"`` (its low-pass), ``None`` for ``"none"`` and ``"mix"``.
    """

    decoder: list[torch.Tensor]
    fixed: torch.Tensor | None


class CorrectionBase:
    """The base of one config (``base``, ``base_sigma``, ``decoder_lowpass``, ``scale``): checks
    them, sizes the decoder, builds the gate and adds the decoder's output to the base.

    Holds no tensors: the learned part (:class:`MixGate`, ``base="mix"`` only) is made by
    :meth:`gate` and registered on the network, which passes it back to :meth:`add`.
    """

    def __init__(self, base: str, base_sigma: float | None, decoder_lowpass: tuple, scale: float,
                 gate: str = "window"):
        if base not in BASES:
            raise ValueError(f"base must be one of {', '.join(BASES)}, got {base!r}")
        if base == "lowpass" and not (isinstance(base_sigma, (int, float)) and base_sigma > 0):
            raise ValueError(f"base='lowpass' needs base_sigma > 0 (frames), got {base_sigma!r}")
        if base != "lowpass" and base_sigma is not None:
            raise ValueError(f"base_sigma is used only with base='lowpass', not base={base!r}")
        if any(not sg > 0 for sg in decoder_lowpass):
            raise ValueError(f"decoder_lowpass sigmas must be > 0 (frames), got {list(decoder_lowpass)}")
        if gate not in GATES:
            raise ValueError(f"gate must be one of {', '.join(GATES)}, got {gate!r}")
        if base == "mix" and not decoder_lowpass:
            raise ValueError("base='mix' needs at least one decoder_lowpass sigma (its candidates)")
        self.base, self.sigma, self.lowpass, self.gate_kind = base, base_sigma, tuple(decoder_lowpass), gate
        self.to_cm = scale / 0.01  # normalised units -> cm
        #: tracks the decoder reads beside R (3 channels each)
        self.n_tracks = len(self.lowpass) + (1 if base == "mix" else 0)
        #: outputs of the decoder's head beyond the 3 coordinates: one mixing logit per candidate
        self.n_logits = self.n_tracks if base == "mix" else 0

    def gate(self) -> MixGate | None:
        """The learned gate of ``base="mix"`` (zero-initialised: an even mix), else None."""
        if self.base != "mix":
            return None
        # the temporal gate reads the speed of the two widest low-passes: a narrower one's is mostly noise
        widest = tuple(sorted(range(len(self.lowpass)), key=lambda i: self.lowpass[i])[-2:])
        return MixGate(len(self.lowpass), self.n_tracks, self.to_cm, kind=self.gate_kind, speed_of=widest)

    def tracks(self, x: torch.Tensor) -> Tracks:
        """The low-passes of ``x (B, T, V, 3)``, each sigma computed once (``base_sigma`` is
        usually one of the decoder's scales too)."""
        fixed = {self.sigma} if self.base == "lowpass" else set()
        low = {sg: gaussian_lowpass(x, sg) for sg in {*self.lowpass, *fixed}}
        tracks = [low[sg] for sg in self.lowpass]
        if self.base == "mix":
            tracks.append(x.mean(dim=1, keepdim=True).expand_as(x))   # the window mean: a still hand's best estimate
        return Tracks(tracks, low[self.sigma] if self.base == "lowpass" else x if self.base == "input" else None)

    def decoder_input(self, r: torch.Tensor, x: torch.Tensor, tracks: Tracks) -> torch.Tensor:
        """R ``(B, T, V, C)`` followed by, per track, how far each vertex is from it, in units of
        1 cm (the size of the noise it has to undo): ``(B, T, V, C + 3 * n_tracks)``."""
        if not tracks.decoder:
            return r
        return torch.cat([r] + [(tr - x) * self.to_cm for tr in tracks.decoder], dim=-1)

    def add(self, out: torch.Tensor, tracks: Tracks, gate: MixGate | None) -> torch.Tensor:
        """The decoder's output ``(B, T, V, 3 + n_logits)`` on its base -> vertices ``(B, T, V, 3)``.

        ``"mix"``: a softmax over the candidate tracks of the gate's per-window logits plus the
        head's per-vertex, per-frame ones (both zero-initialised: an even mix to start).
        """
        if self.base == "mix":
            logits = out[..., 3:] + gate(tracks.decoder)[:, :, None, :]     # gate: (B, 1 or T, K)
            w = torch.softmax(logits, dim=-1)
            return out[..., :3] + (torch.stack(tracks.decoder, dim=-1) * w[..., None, :]).sum(dim=-1)
        if self.base == "none":
            return out
        return out + tracks.fixed
