"""The house-scale goal prior: where each goal category lies in the unseen part of a home, from the
whole observed map at once (in the spirit of PONI's object potential and PEANUT's target map).

A U-Net over a coarse copy of the observed label grid (CELL_FACTOR x CELL_FACTOR model cells a
prior cell: 20 cm), predicting for every goal category at once the probability that a prior cell
lies within 0.5 m of that category. FastMap's transformer sees one 224 x 224 window (11 m) at a
time, so a window that is all unseen gets its prior; this network sees the whole home.

Input channels (all in 0..1, per prior cell): the observed share of its model cells, then for each
of the 16 layers the share of its model cells observed with that label (floor, then the 15 goal
categories); with distance_features, then exp(-d / DISTANCE_SCALE_M) of the distance d to the
nearest observed cell of each layer (0 where none is observed) and to the observed region: the
long-range evidence (a bed seen 6 m away) as an input rather than something the convolutions must
carry across the home. Output: logits (B, 15, h, w), goal category c at channel c - 1.
"""
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

CELL_FACTOR = 4  # model cells (5 cm) per prior cell a side: 20 cm prior cells
NEAR_GOAL_M = 0.5  # the target: a prior cell within this distance of a goal cell
DISTANCE_SCALE_M = 3.0


@dataclass
class GoalPriorConfig:
    in_channels: int = 34  # observed share + 16 layer shares (+ 17 distances with distance_features)
    distance_features: bool = True  # the distance channels (see the module's docstring)
    categories: int = 15  # goal categories (layers 1..15)
    widths: tuple = (16, 32, 64, 96, 128)  # channels per U-Net level; 4 halvings: 20 cm .. 3.2 m cells
    global_context: bool = True  # the bottleneck's mean over the home joins every bottleneck cell
    # >0: a fusion head of this width after the U-Net (the house completion's): from the U-Net's
    # logits, its input and nearest fill of the observed shares (categories more input channels),
    # a correction to the logits; 0: none
    fusion_width: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d['widths'] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> 'GoalPriorConfig':
        d = dict(d)
        if 'widths' in d:
            d['widths'] = tuple(d['widths'])
        return cls(**d)


def _block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GroupNorm(8, cout), nn.SiLU(),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(8, cout), nn.SiLU())


class GoalPrior(nn.Module):
    """U-Net: (B, in_channels, h, w) -> logits (B, categories, h, w); h and w any size (padded to
    a multiple of 2^(levels - 1) inside)."""

    def __init__(self, cfg: GoalPriorConfig = GoalPriorConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.down = nn.ModuleList([_block(cfg.in_channels, w[0])] +
                                  [_block(w[i - 1], w[i]) for i in range(1, len(w))])
        self.mix = nn.Conv2d(2 * w[-1], w[-1], 1) if cfg.global_context else None
        self.up = nn.ModuleList([_block(w[i + 1] + w[i], w[i]) for i in range(len(w) - 1)])
        self.head = nn.Conv2d(w[0], cfg.categories, 1)
        self.fusion = _fusion_head(cfg) if cfg.fusion_width else None

    @property
    def multiple(self) -> int:
        return 2 ** (len(self.cfg.widths) - 1)

    @property
    def input_channels(self) -> int:
        """Channels of the module's input: the U-Net's, and nearest fill's with a fusion head."""
        return self.cfg.in_channels + (self.cfg.categories if self.fusion is not None else 0)

    def forward(self, x):
        logits = self.unet(x[:, :self.cfg.in_channels])
        if self.fusion is None:
            return logits
        return logits + self.fusion(torch.cat([logits, x], 1))

    def unet(self, x):
        h, w = x.shape[-2:]
        m = self.multiple
        x = F.pad(x, (0, (-w) % m, 0, (-h) % m))
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        if self.mix is not None:
            x = self.mix(torch.cat([x, x.mean((2, 3), keepdim=True).expand_as(x)], 1))
        for i in range(len(self.up) - 1, -1, -1):
            x = F.interpolate(x, size=skips[i].shape[-2:], mode='nearest')
            x = self.up[i](torch.cat([x, skips[i]], 1))
        return self.head(x)[..., :h, :w]


def _fusion_head(cfg: GoalPriorConfig) -> nn.Sequential:
    """3 x 3, 3 x 3, 1 x 1 convolutions; the last one zero so that a new head leaves the U-Net's
    logits as they are."""
    cin, fw = cfg.categories + cfg.in_channels + cfg.categories, cfg.fusion_width
    head = nn.Sequential(nn.Conv2d(cin, fw, 3, padding=1), nn.SiLU(), nn.Conv2d(fw, fw, 3, padding=1), nn.SiLU(),
                         nn.Conv2d(fw, cfg.categories, 1))
    nn.init.zeros_(head[-1].weight)
    nn.init.zeros_(head[-1].bias)
    return head


def prior_shape(shape) -> tuple:
    """The prior grid's (h, w) for a model grid of `shape` (H, W)."""
    return tuple(-(-int(n) // CELL_FACTOR) for n in shape)


def _blocks(a: np.ndarray) -> np.ndarray:
    """(..., H, W) -> (..., h, w, f * f) blocks of CELL_FACTOR, zero-padded at the far edges."""
    f = CELL_FACTOR
    H, W = a.shape[-2:]
    h, w = prior_shape((H, W))
    pad = [(0, 0)] * (a.ndim - 2) + [(0, h * f - H), (0, w * f - W)]
    a = np.pad(a, pad)
    a = a.reshape(a.shape[:-2] + (h, f, w, f))
    a = np.moveaxis(a, -3, -2)
    return a.reshape(a.shape[:-2] + (f * f,))


def _label_shares(labels: np.ndarray, num_layers: int) -> np.ndarray:
    """float64 (1 + num_layers, h, w): per prior cell, the share of its CELL_FACTOR^2 model cells that
    are observed, then observed with layer i (label 1 + i). One bincount over (cell, label) pairs;
    the cells past the far edges count as unobserved."""
    f = CELL_FACTOR
    H, W = labels.shape
    h, w = prior_shape((H, W))
    lab = np.full((h * f, w * f), -1, np.int64)
    lab[:H, :W] = np.clip(labels, -1, num_layers + 1)  # labels past the layers count as observed only
    cell = (np.arange(h * f)[:, None] // f) * w + np.arange(w * f)[None, :] // f
    width = num_layers + 3  # -1 unobserved, 0 observed with no layer, 1..num_layers, num_layers + 1 other
    counts = np.bincount((cell * width + lab + 1).ravel(), minlength=h * w * width).reshape(h, w, width)
    shares = np.moveaxis(counts, -1, 0) / float(f * f)
    return np.concatenate([shares[1:].sum(0, keepdims=True), shares[2:2 + num_layers]])


def prior_features(labels: np.ndarray, num_layers: int = 16, distances: bool = False) -> np.ndarray:
    """float32 (1 + num_layers (+ 1 + num_layers with distances), h, w) input of the prior from a
    model-resolution label grid (int, -1 unknown, 0 observed with no layer, 1 + i layer i)."""
    from scipy import ndimage
    shares = _label_shares(np.asarray(labels), num_layers)
    feats = list(shares)
    if distances:
        cell_m = 0.05 * CELL_FACTOR
        for share in feats[1:] + feats[:1]:
            present = share > 0
            if present.any():
                d = ndimage.distance_transform_edt(~present) * cell_m
                feats.append(np.exp(-d / DISTANCE_SCALE_M))
            else:
                feats.append(np.zeros_like(share))
    return np.stack(feats).astype(np.float32)


def nearest_shares(features: np.ndarray, num_layers: int = 16) -> np.ndarray:
    """float32 (num_layers, h, w): nearest fill at prior cells: every cell takes the layer shares of the
    nearest cell with anything observed, as shares of what was observed there (zeros where nothing
    is observed). From prior_features' first 1 + num_layers channels."""
    from scipy import ndimage
    observed = features[0] > 0
    out = np.zeros((num_layers,) + features.shape[1:], np.float32)
    if not observed.any():
        return out
    _, (iy, ix) = ndimage.distance_transform_edt(~observed, return_indices=True)
    shares = features[1:1 + num_layers] / np.maximum(features[:1], 1e-6)
    return np.ascontiguousarray(shares[:, iy, ix], np.float32)


def with_fusion_input(x: np.ndarray, cfg: GoalPriorConfig) -> np.ndarray:
    """prior_features' x, with nearest fill's shares after it where cfg has a fusion head."""
    return np.concatenate([x, nearest_shares(x, cfg.categories)]) if cfg.fusion_width else x


def features_for(module: 'GoalPrior', labels: np.ndarray) -> np.ndarray:
    """The input `module` takes for a model-resolution label grid."""
    return with_fusion_input(prior_features(labels, distances=module.cfg.distance_features), module.cfg)


def prior_targets(true_labels: np.ndarray, categories: int = 15, resolution: float = 0.05) -> np.ndarray:
    """bool (categories, h, w): the prior cells with a model cell within NEAR_GOAL_M of a cell of
    goal category c (label 2 + (c - 1)) in a true label grid."""
    from scipy import ndimage
    out = []
    for c in range(1, categories + 1):
        cells = true_labels == 1 + c
        if cells.any():
            near = ndimage.distance_transform_edt(~cells) * resolution <= NEAR_GOAL_M
        else:
            near = np.zeros(true_labels.shape, bool)
        out.append(_blocks(near).any(-1))
    return np.stack(out)


def upsample(prior: np.ndarray, shape) -> np.ndarray:
    """(..., h, w) prior cells -> (..., H, W) model cells (each model cell takes its prior cell)."""
    f = CELL_FACTOR
    up = np.repeat(np.repeat(prior, f, axis=-2), f, axis=-1)
    return up[..., :shape[0], :shape[1]]


def build_goal_prior(d: dict) -> GoalPrior:
    return GoalPrior(GoalPriorConfig.from_dict(d))
