"""HST-Net (Hao et al., AAAI-24): Hierarchical Spatial-Temporal Network for hand motion refinement.

One class per block of the paper (its Fig. 2 and Sec. "Hierarchical Spatial-Temporal
Motion Reconstruction"):

- :class:`SpatialBlock` - anchors by farthest point sampling (rate 2), neighbours within
  radius gamma, a shared MLP on (neighbour feature, displacement), max-pool: the
  "continuous convolution" of Eq. 2.
- :class:`HierarchicalSpatialEncoder` - four identical blocks, then a max-pool over the
  last anchors (Eq. 3): one d = 256 feature per frame. :class:`PointNetSpatialEncoder`
  is the Tab. 4 ablation (four plain PointNet layers).
- :class:`TemporalTransformer` - a transformer encoder with fixed sine/cosine position
  encoding; :class:`HierarchicalTemporalEncoder` runs the long-term one over the T = 30
  frames, splits into B bins of T' = 5 and runs the short-term one inside each bin
  (Eqs. 4-5); ``short-long`` and ``long-only`` are the Tab. 4 ablations.
- :class:`ReconstructionDecoder` - the frame feature repeated per vertex, concatenated
  with R, four shared PointNet-style MLP blocks down to 16, a linear layer to 3.

What the decoder's output is added to (``base``) and the low-passed tracks it reads beside
R (``decoder_lowpass``) are not in the paper: :mod:`hstnet.bases`, docs/hstnet.md.

Input: the hand-centric representation R = (closest-point offset c_i, perturbed vertex
h_i) of each frame (Eq. 1), in a normalised frame: centred per window on the mean of
the object's posed centroid over the window, divided by ``scale`` (0.1 m). The output
is the refined vertex position; with ``base="input"`` (default, see docs/hstnet.md) the
last linear layer predicts the correction added to h_i.

Everything is batched over (batch x frames): no Python loop over points or frames. The
only loop is farthest point sampling's over the samples it picks, and with
``grouping="template"`` even that runs once, on the rest-pose template.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import torch
from torch import nn
from torch.nn import functional as F

from .bases import CorrectionBase


@dataclass
class HSTNetConfig:
    """Sizes and switches of HST-Net. ``paper`` and ``tiny`` presets below."""

    n_verts: int = 778
    feature_dim: int = 3                   # 3 (closest vertex, object centre) or 24 (bbox corners)
    spatial: str = "hierarchical"          # hierarchical | pointnet  (Tab. 4)
    temporal: str = "long-short"           # long-short | short-long | long-only  (Tab. 4)
    spatial_dims: tuple = (64, 128, 256, 256)
    radii: tuple = (0.015, 0.03, 0.06, 0.12)   # gamma per block, metres
    neighbours: int = 16
    fps_rate: int = 2
    grouping: str = "dynamic"              # dynamic: FPS + ball query per frame; template: once, on the rest hand
    d_model: int = 256                     # d = d' = d''
    heads: int = 8
    ff: int = 1024
    layers: int = 4
    window: int = 30                       # T
    bin_size: int = 5                      # T'
    dropout: float = 0.1
    decoder_dims: tuple = (256, 128, 64, 16)
    base: str = "input"                    # none | input | lowpass | mix: what the decoder's output is added to (bases.py)
    base_sigma: float | None = None        # frames; base="lowpass" only: the sigma of its Gaussian low-pass
    decoder_lowpass: tuple = ()            # frames; per sigma, the decoder also reads (low-passed h_i - h_i)
    gate: str = "window"                   # window | frame | temporal: base="mix" only, the gate's logits per window or per frame (bases.MixGate)
    scale: float = 0.1                     # metres per normalised unit
    frame: str = "window"                  # window: centred per window; object: each frame in the object's frame
    norm: bool = True                      # LayerNorm in the shared point MLPs

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "HSTNetConfig":
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown HST-Net config keys: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


PRESETS = {
    "paper": HSTNetConfig(),
    "tiny": HSTNetConfig(spatial_dims=(16, 32, 64, 64), neighbours=8, grouping="template", d_model=64, heads=4,
                         ff=128, layers=2, decoder_dims=(64, 32, 16, 16), dropout=0.0, norm=False, frame="object",
                         base="mix", decoder_lowpass=(1.0, 2.0, 4.0, 8.0)),
    "small": HSTNetConfig(spatial_dims=(32, 64, 128, 128), neighbours=12, grouping="template", d_model=128,
                          heads=8, ff=512, layers=3, decoder_dims=(128, 64, 32, 16), dropout=0.05, norm=False,
                          frame="object", base="mix", decoder_lowpass=(1.0, 2.0, 4.0, 8.0)),
}


def preset(name: str, **overrides) -> HSTNetConfig:
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return replace(PRESETS[name], **overrides)


# --------------------------------------------------------------------------- point ops


def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Farthest point sampling: ``xyz (B, N, 3)`` -> indices ``(B, m)`` (starting at point 0).

    Batched over B; the loop runs over the m picks (FPS is sequential by definition).
    """
    b, n, _ = xyz.shape
    idx = torch.zeros(b, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), device=xyz.device, dtype=xyz.dtype)
    far = torch.zeros(b, dtype=torch.long, device=xyz.device)
    ar = torch.arange(b, device=xyz.device)
    for i in range(m):
        idx[:, i] = far
        d = ((xyz - xyz[ar, far][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        far = dist.argmax(-1)
    return idx


def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """The k nearest points of ``xyz (B,N,3)`` within ``radius`` of each centre ``(B,M,3)``.

    Returns ``(B, M, k)`` indices into N; where fewer than k lie within the radius, the
    nearest one is repeated (the centre itself when centres are points of xyz).
    """
    d2 = torch.cdist(centres, xyz) ** 2  # (B, M, N)
    k = min(k, xyz.shape[1])
    dk, ik = d2.topk(k, dim=-1, largest=False)
    outside = dk > radius * radius
    return torch.where(outside, ik[..., :1].expand_as(ik), ik)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x (B, N, C)``, ``idx (B, ...)`` -> ``(B, ..., C)``."""
    b, n, c = x.shape
    offset = (torch.arange(b, device=x.device) * n).view(b, *([1] * (idx.dim() - 1)))
    out = x.reshape(b * n, c).index_select(0, (idx + offset).reshape(-1))
    return out.reshape(*idx.shape, c)


def mlp(dims: list[int], norm: bool = True) -> nn.Sequential:
    """Shared per-point MLP: Linear -> (LayerNorm) -> ReLU for each step.

    On CPU the normalisation of millions of short rows costs more than the matmuls, so the
    CPU presets switch it off (``HSTNetConfig.norm``).
    """
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        # not in place: ReLU_ on the view a Linear returns for (B, T, V, C) inputs makes
        # autograd copy the whole tensor back in the backward pass (CopySlices)
        layers += [nn.Linear(a, b)] + ([nn.LayerNorm(b)] if norm else []) + [nn.ReLU()]
    return nn.Sequential(*layers)


# --------------------------------------------------------------------------- spatial


class SpatialBlock(nn.Module):
    """Eq. 2: f(x) = MAX_{||delta|| <= gamma} MLP(r(x + delta), delta) over FPS anchors x."""

    def __init__(self, in_dim: int, out_dim: int, radius: float, k: int, rate: int = 2, norm: bool = True):
        super().__init__()
        self.radius, self.k, self.rate = radius, k, rate
        self.mlp = mlp([in_dim + 3, out_dim, out_dim], norm)

    def group(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Anchors (FPS) and their neighbourhoods (ball query) for ``xyz (B, N, 3)``."""
        m = max(1, xyz.shape[1] // self.rate)
        anchors = farthest_point_sample(xyz, m)
        neigh = ball_query(xyz, gather_points(xyz, anchors), self.radius, self.k)
        return anchors, neigh

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor, anchors: torch.Tensor | None = None,
                neigh: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        if anchors is None:
            anchors, neigh = self.group(xyz)
        centre = gather_points(xyz, anchors)                      # (B, M, 3)
        delta = gather_points(xyz, neigh) - centre[:, :, None]    # (B, M, k, 3)
        h = self.mlp(torch.cat([gather_points(feat, neigh), delta / self.radius], dim=-1))
        return centre, h.amax(dim=2)                              # (B, M, 3), (B, M, out)


class HierarchicalSpatialEncoder(nn.Module):
    """Four identical sampling-and-aggregation blocks, then a max-pool (Eq. 3): (B, N, C) -> (B, d)."""

    def __init__(self, cfg: HSTNetConfig, in_dim: int, template: torch.Tensor | None = None):
        super().__init__()
        dims = [in_dim] + list(cfg.spatial_dims)
        radii = [r / cfg.scale for r in cfg.radii]
        self.blocks = nn.ModuleList(SpatialBlock(a, b, r, cfg.neighbours, cfg.fps_rate, cfg.norm)
                                    for a, b, r in zip(dims[:-1], dims[1:], radii))
        self.out = nn.Linear(dims[-1], cfg.d_model)
        self.grouping = cfg.grouping
        if cfg.grouping == "template":
            if template is None:
                raise ValueError("grouping='template' needs the rest-pose template (778, 3)")
            self._precompute(template / cfg.scale)

    @torch.no_grad()
    def _precompute(self, template: torch.Tensor) -> None:
        xyz = template[None].float()
        for i, blk in enumerate(self.blocks):
            anchors, neigh = blk.group(xyz)
            self.register_buffer(f"anchors{i}", anchors[0], persistent=True)
            self.register_buffer(f"neigh{i}", neigh[0], persistent=True)
            xyz = gather_points(xyz, anchors)

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        b = xyz.shape[0]
        for i, blk in enumerate(self.blocks):
            if self.grouping == "template":
                a = getattr(self, f"anchors{i}")[None].expand(b, -1)
                n = getattr(self, f"neigh{i}")[None].expand(b, -1, -1)
                xyz, feat = blk(xyz, feat, a, n)
            else:
                xyz, feat = blk(xyz, feat)
        return self.out(feat.amax(dim=1))


class PointNetSpatialEncoder(nn.Module):
    """Tab. 4 'w/o hierarchical-spatial': four shared PointNet layers and a global max-pool."""

    def __init__(self, cfg: HSTNetConfig, in_dim: int, template: torch.Tensor | None = None):
        super().__init__()
        self.mlp = mlp([in_dim + 3] + list(cfg.spatial_dims), cfg.norm)
        self.out = nn.Linear(cfg.spatial_dims[-1], cfg.d_model)

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        return self.out(self.mlp(torch.cat([feat, xyz], dim=-1)).amax(dim=1))


# --------------------------------------------------------------------------- temporal


def sinusoidal_encoding(length: int, d: int) -> torch.Tensor:
    """Fixed sine/cosine position encoding ``(length, d)`` (Vaswani et al.)."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(length, d)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div[: d // 2])
    return pe


class TemporalTransformer(nn.Module):
    """Self-attention over a sequence of frame features with fixed sine/cosine positions."""

    def __init__(self, cfg: HSTNetConfig, length: int):
        super().__init__()
        layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.heads, cfg.ff, cfg.dropout, batch_first=True,
                                           norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.register_buffer("pe", sinusoidal_encoding(length, cfg.d_model), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, L, d)
        return self.encoder(x + self.pe[: x.shape[1]])


class HierarchicalTemporalEncoder(nn.Module):
    """Long-term attention over T frames, then short-term attention inside bins of T' frames."""

    def __init__(self, cfg: HSTNetConfig):
        super().__init__()
        if cfg.window % cfg.bin_size:
            raise ValueError(f"window {cfg.window} is not a multiple of bin_size {cfg.bin_size}")
        self.order = cfg.temporal
        self.bin = cfg.bin_size
        self.long = TemporalTransformer(cfg, cfg.window)
        if cfg.temporal == "long-only":  # Tab. 4: the short-term stage replaced by a long-term one
            self.second = TemporalTransformer(cfg, cfg.window)
        elif cfg.temporal in ("long-short", "short-long"):
            self.short = TemporalTransformer(cfg, cfg.bin_size)
        else:
            raise ValueError(f"temporal must be long-short, short-long or long-only, got {cfg.temporal!r}")

    def _short(self, x: torch.Tensor) -> torch.Tensor:
        b, t, d = x.shape
        bins = x.reshape(b * (t // self.bin), self.bin, d)
        return self.short(bins).reshape(b, t, d)

    def forward(self, s: torch.Tensor) -> torch.Tensor:  # (B, T, d)
        if self.order == "long-short":
            return self._short(self.long(s))
        if self.order == "short-long":
            return self.long(self._short(s))
        return self.second(self.long(s))


# --------------------------------------------------------------------------- decoder and model


class ReconstructionDecoder(nn.Module):
    """Concat(frame feature repeated per vertex, R) -> shared MLP blocks down to 16 -> linear to 3."""

    def __init__(self, cfg: HSTNetConfig, in_dim: int, out_dim: int = 3):
        super().__init__()
        self.mlp = mlp([cfg.d_model + in_dim] + list(cfg.decoder_dims), cfg.norm)
        self.head = nn.Linear(cfg.decoder_dims[-1], out_dim)
        nn.init.zeros_(self.head.weight)  # start as the identity refinement when residual
        nn.init.zeros_(self.head.bias)

    def forward(self, s: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        # s (B, T, d), r (B, T, V, C) -> (B, T, V, out_dim)
        # The first layer applied to concat(s repeated per vertex, r) equals W_s s + W_r r + b:
        # computed that way the (B, T, V, d + C) concatenation is never built (same weights).
        first, rest = self.mlp[0], self.mlp[1:]
        d = s.shape[-1]
        h = F.linear(r, first.weight[:, d:]) + F.linear(s, first.weight[:, :d], first.bias)[:, :, None, :]
        return self.head(rest(h))


class HSTNet(nn.Module):
    """The whole network: hand-centric R -> spatial -> temporal -> decoder -> coarse vertices."""

    def __init__(self, cfg: HSTNetConfig, template: torch.Tensor | None = None):
        super().__init__()
        self.cfg = cfg
        in_dim = 3 + cfg.feature_dim
        if template is not None:
            template = torch.as_tensor(template, dtype=torch.float32)
            template = template - template.mean(dim=0)
        enc = HierarchicalSpatialEncoder if cfg.spatial == "hierarchical" else PointNetSpatialEncoder
        if cfg.spatial not in ("hierarchical", "pointnet"):
            raise ValueError(f"spatial must be hierarchical or pointnet, got {cfg.spatial!r}")
        self.spatial = enc(cfg, in_dim, template)
        self.temporal = HierarchicalTemporalEncoder(cfg)
        self.base = CorrectionBase(cfg.base, cfg.base_sigma, cfg.decoder_lowpass, cfg.scale, cfg.gate)
        self.decoder = ReconstructionDecoder(cfg, in_dim + 3 * self.base.n_tracks, 3 + self.base.n_logits)
        self.mix_gate = self.base.gate()  # base="mix" only (None: no parameters)

    #: forward() also takes the object's per-frame pose (see :func:`run_model`)
    uses_object_pose = True

    def window_for(self, length: int) -> int | None:
        """The longest window of at most ``length`` frames the network takes: up to its
        ``window`` and a whole number of short-term bins (``hstnet.refine`` uses it for clips
        shorter than the training window); None when ``length`` is under one bin."""
        from .refine import longest_window

        return longest_window(length, self.cfg.window, self.cfg.bin_size)

    def normalise(self, verts: torch.Tensor, feat: torch.Tensor, centre: torch.Tensor,
                  rotation: torch.Tensor | None = None, translation: torch.Tensor | None = None):
        """Metres -> the network's frame, divided by ``scale``.

        ``frame="window"``: centred on ``centre (B, 3)``. ``frame="object"``: every frame in
        the object's own frame, ``local = (world - t) R^T`` (world = local @ R + t), so a hand
        holding the object is still even while both move; offsets rotate with ``R^T`` alone.
        """
        if self.cfg.frame == "object":
            if rotation is None or translation is None:
                raise ValueError("frame='object' needs the object's rotation (B,T,3,3) and translation (B,T,3)")
            rt = rotation.transpose(-1, -2)[:, :, None]                 # (B, T, 1, 3, 3)
            local = ((verts - translation[:, :, None, :])[..., None, :] @ rt)[..., 0, :]
            c = feat.shape[-1] // 3
            f = (feat.reshape(*feat.shape[:-1], c, 3) @ rt).reshape(feat.shape)
            return local / self.cfg.scale, f / self.cfg.scale
        return (verts - centre[:, None, None, :]) / self.cfg.scale, feat / self.cfg.scale

    def denormalise(self, out: torch.Tensor, centre: torch.Tensor, rotation: torch.Tensor | None,
                    translation: torch.Tensor | None) -> torch.Tensor:
        if self.cfg.frame == "object":
            return ((out * self.cfg.scale)[..., None, :] @ rotation[:, :, None])[..., 0, :] + translation[:, :, None, :]
        return out * self.cfg.scale + centre[:, None, None, :]

    def forward(self, verts_in: torch.Tensor, feat_in: torch.Tensor, centre: torch.Tensor,
                rotation: torch.Tensor | None = None, translation: torch.Tensor | None = None) -> torch.Tensor:
        """``verts_in (B,T,V,3)`` m, ``feat_in (B,T,V,F)`` m, ``centre (B,3)`` m, the object's pose
        ``rotation (B,T,3,3)``, ``translation (B,T,3)`` (row convention) -> ``(B,T,V,3)`` m."""
        b, t, v, _ = verts_in.shape
        x, f = self.normalise(verts_in, feat_in, centre, rotation, translation)
        r = torch.cat([f, x], dim=-1)                                  # R (Eq. 1): (offset, vertex)
        s = self.spatial(x.reshape(b * t, v, 3), r.reshape(b * t, v, -1)).reshape(b, t, -1)  # Eqs. 2-3
        s = self.temporal(s)                                           # Eqs. 4-5
        # the decoder on (S, R) and the base its output is added to (not in the paper: hstnet.bases)
        tracks = self.base.tracks(x)
        out = self.decoder(s, self.base.decoder_input(r, x, tracks))
        out = self.base.add(out, tracks, self.mix_gate)
        return self.denormalise(out, centre, rotation, translation)


def run_model(model: nn.Module, verts_in: torch.Tensor, feat_in: torch.Tensor, centre: torch.Tensor,
              rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Call a refiner: the object's pose goes only to models that take it (``uses_object_pose``),
    so plugin models with the plain ``forward(verts_in, feat_in, centre)`` keep working."""
    inner = getattr(model, "module", model)  # DistributedDataParallel
    if getattr(inner, "uses_object_pose", False):
        return model(verts_in, feat_in, centre, rotation, translation)
    return model(verts_in, feat_in, centre)
