"""Context decoder: a second decoding step after the patch table, for what a patch-local decoder
cannot see. The tokenizer decodes each 16 x 16 patch from its own 9 bits alone, so a masked patch
knows nothing of the observed cells beside it (a wall that runs into it, the rest of a half-seen
couch). This small residual CNN takes the patch decode of the completed token grid together with
the observed cells, their nearest-observed fill and the goal likelihood, and returns per-layer
logits for the whole window. It is trained with the tokenizer and transformer frozen
(`train --stage context`)."""
import torch
import torch.nn as nn
import torch.nn.functional as F

from fastmap_ros.model.config import build_kind
from fastmap_ros.model.layers import NUM_LAYERS
from fastmap_ros.model.tokenizer import ResBlock

STRIDE = 4  # the network works at 1/4 and 1/8 of the 5 cm grid


class ContextDecoder(nn.Module):
    """(patch decode, observed layers, observed, nearest fill, goal likelihood, goal) -> logits.

    A U-Net at 1/4 and 1/8 resolution sees the neighbourhood; its features come back to full
    resolution (pixel shuffle) and a per-cell 1 x 1 layer mixes them with the patch decode, the
    nearest fill, and on the goal's own layer the goal likelihood and the patch decode again, so
    cell-level detail does not have to pass the coarse features. That last layer starts as
    nearest fill with the goal layer's patch decode added (logits +-3), so training starts from
    what each of the two does best."""

    def __init__(self, width: int = 48, layers: int = NUM_LAYERS, fine: int = 8,
                 offsets=None, goal_offsets=None):
        """offsets, goal_offsets: per-layer logit offsets fitted after training on tuning cases
        (scripts/calibrate_offsets.py), each moving one layer's 0.5 threshold and nothing else.
        goal_offsets[c] replaces offsets[c] on layer c of a case whose goal is c: that is where a
        searching robot wants a guess, while elsewhere a wrong guess only costs IoU. Zeros (as
        trained) where not given. They are config, not weights: not in the state dict."""
        super().__init__()
        self.layers = layers
        self.offsets = torch.zeros(layers) if offsets is None else torch.tensor(offsets, dtype=torch.float32)
        self.goal_offsets = (torch.zeros(layers) if goal_offsets is None
                             else torch.tensor(goal_offsets, dtype=torch.float32))
        if self.offsets.shape != (layers,) or self.goal_offsets.shape != (layers,):
            raise ValueError(f'offsets and goal_offsets need {layers} values each')
        self.stem = nn.Conv2d(3 * layers + 2, width, STRIDE, stride=STRIDE)
        self.goal = nn.Embedding(layers, width)  # row 0 (floor, never a goal) stands for no goal
        self.enc = ResBlock(width)
        self.down = nn.Conv2d(width, 2 * width, 3, stride=2, padding=1)
        self.mid = nn.Sequential(ResBlock(2 * width), ResBlock(2 * width))
        self.up = nn.ConvTranspose2d(2 * width, width, 2, stride=2)
        self.dec = ResBlock(width)
        self.head = nn.Conv2d(width, fine * STRIDE * STRIDE, 1)
        # fine features, patch decode, nearest fill, on the goal layer: likelihood and patch decode; observed
        self.mix = nn.Conv2d(fine + 4 * layers + 1, layers, 1)
        with torch.no_grad():
            self.mix.weight.zero_()
            self.mix.bias.fill_(-3.0)
            for c in range(layers):
                self.mix.weight[c, fine + layers + c] = 6.0
                self.mix.weight[c, fine + 3 * layers + c] = 6.0

    def forward(self, decoded, layers, observed, nearest, likelihood, goals):
        """decoded, layers, nearest: (B, C, H, W) in [0, 1]; observed (B, H, W) bool;
        likelihood (B, H, W); goals (B,) 1..C-1 or -1. H and W multiples of 8."""
        obs = observed.unsqueeze(1).to(decoded.dtype)
        x = torch.cat([decoded, layers * obs, obs, nearest, likelihood.unsqueeze(1)], 1)
        x = self.stem(x)
        x = x + self.goal(goals.clamp_min(0)).unsqueeze(-1).unsqueeze(-1)
        skip = self.enc(x)
        y = self.dec(skip + self.up(self.mid(self.down(skip))))
        fine = F.gelu(F.pixel_shuffle(self.head(F.gelu(y)), STRIDE))
        return self._mix(fine, decoded, nearest, likelihood, obs, goals)

    def _mix(self, fine, decoded, nearest, likelihood, obs, goals):
        """self.mix over [fine, decoded, nearest, goal likelihood and patch decode on the goal layer,
        observed], as matrix products per part: the same sum without building the 73-channel input
        (4x faster on CPU than the 1 x 1 convolution on it)."""
        B, C, H, W = decoded.shape
        f, c = fine.shape[1], self.layers
        w = self.mix.weight.view(c, -1)
        parts = ((w[:, :f], fine), (w[:, f:f + c], decoded), (w[:, f + c:f + 2 * c], nearest),
                 (w[:, -1:], obs))
        out = sum(torch.matmul(wp, x.reshape(B, x.shape[1], H * W)) for wp, x in parts)
        out = out + (self.mix.bias + self.offsets).view(1, c, 1)
        rows = torch.nonzero(goals >= 1).flatten()
        if len(rows):
            g = goals[rows]
            w_like, w_dec = w[:, f + 2 * c:f + 3 * c], w[:, f + 3 * c:f + 4 * c]
            goal_maps = torch.stack([likelihood[rows], decoded[rows, g]], 1).view(len(rows), 2, H * W)
            weights = torch.stack([w_like[:, g].T, w_dec[:, g].T], 2)  # (rows, c, 2)
            out = out.index_add(0, rows, torch.bmm(weights, goal_maps))
            out[rows, g] += (self.goal_offsets - self.offsets)[g].view(-1, 1)
        return out.view(B, c, H, W)


def masked_loss(logits: torch.Tensor, target: torch.Tensor, masked: torch.Tensor, goals: torch.Tensor):
    """BCE + soft IoU (weights 1.0, as the tokenizer) over unobserved cells only (observed cells
    are pasted back, so only the masked ones are the decoder's to get right), plus a soft Tversky
    term on each case's goal layer (weight 1.0; misses weigh 0.7, false alarms 0.3): the goal is
    the layer a searching robot needs, and an IoU alone taught the decoder to leave out goals it
    was unsure of. IoUs are smoothed by one cell so that a layer absent from the batch still
    pulls its false positives down. logits, target (B, C, H, W); masked (B, H, W) bool; goals (B,)
    1..C-1 or -1 (no goal term for that case). Returns (total, bce, iou_loss, goal_iou_loss)."""
    m = masked.unsqueeze(1).to(logits.dtype)
    cells = m.sum().clamp_min(1) * logits.shape[1]
    bce = (F.binary_cross_entropy_with_logits(logits, target, reduction='none') * m).sum() / cells
    prob = torch.sigmoid(logits)
    inter = prob * target * m
    union = (prob + target - prob * target) * m
    iou_loss = 1 - ((inter.sum((0, 2, 3)) + 1) / (union.sum((0, 2, 3)) + 1)).mean()
    rows = torch.nonzero(goals >= 1).flatten()
    if len(rows):
        p, t, mm = prob[rows, goals[rows]], target[rows, goals[rows]], m[rows, 0]
        hit = (p * t * mm).sum()
        goal_loss = 1 - (hit + 1) / (hit + 0.3 * (p * (1 - t) * mm).sum() + 0.7 * ((1 - p) * t * mm).sum() + 1)
    else:
        goal_loss = logits.new_zeros(())
    return bce + iou_loss + goal_loss, bce, iou_loss, goal_loss


DISTANCE_SCALE = 16.0  # cells: the distance input is min(d, 4 * 16) / 16, d to the nearest observed cell


class ResidualDecoder(nn.Module):
    """Nearest fill plus a learned correction: logits = a_c * nearest_c + b_c (+ on the goal layer
    of a goal case: g_c * patch decode + h_c * goal likelihood) + delta, where delta comes from a
    small U-Net at 1/4 and 1/8 resolution whose last layer starts at zero. Untrained (a = 6, b = -3,
    g = 6, h = 0, delta = 0) it is exactly nearest fill, with the goal layer's patch decode OR-ed in
    on goal cases, so training starts from that score and learns only what improves on it.

    Inputs (35 channels, all at full resolution, read once by a 4 x 4 stride-4 stem): nearest fill
    (16), observed (1), distance to the nearest observed cell (1, scaled by DISTANCE_SCALE), patch
    decode of the completed tokens (16), goal likelihood (1); the goal enters as an embedding added
    to the stem's features. delta is produced at 1/4 resolution as 16 x 16 values per cell (one per
    layer and sub-cell) and pixel-shuffled to full resolution, so the full-resolution work is a
    few element-wise operations.

    After training, per layer (ContextDecoder's offsets and goal_offsets, fitted on validation
    cases) each threshold moves, and `nearest_layers` (16 bools) replaces a layer by plain nearest
    fill outside goal cases of that layer, where the model measured worse than nearest fill.
    goal_output: 'transformer' (the goal likelihood is the transformer's, as the patch decoder
    gives it), 'decoder' (the decoder's probability of the goal layer on masked cells) or 'mean'
    (the mean of the two). goal_source: where the goal layer of a goal case comes from: 'decoder'
    (the logits above) or 'likelihood' (the logit of the transformer's goal likelihood plus that
    layer's goal offset, a per-layer threshold on it: measured to find more goals at the same
    precision than the decoder trained for IoU)."""

    needs_distance = True
    GOAL_OUTPUTS = ('transformer', 'decoder', 'mean')
    GOAL_SOURCES = ('decoder', 'likelihood')

    def __init__(self, width: int = 32, deep: int = 64, blocks: int = 2, layers: int = NUM_LAYERS,
                 offsets=None, goal_offsets=None, nearest_layers=None, goal_output: str = 'transformer',
                 goal_source: str = 'decoder', kind: str = 'residual'):
        super().__init__()
        if goal_output not in self.GOAL_OUTPUTS or goal_source not in self.GOAL_SOURCES:
            raise ValueError(f'goal_output must be one of {self.GOAL_OUTPUTS}, goal_source one of {self.GOAL_SOURCES}')
        self.layers, self.goal_output, self.goal_source = layers, goal_output, goal_source

        def vec(v, default):
            t = torch.full((layers,), float(default)) if v is None else torch.tensor(v, dtype=torch.float32)
            if t.shape != (layers,):
                raise ValueError(f'offsets, goal_offsets and nearest_layers need {layers} values each')
            return t
        self.offsets, self.goal_offsets = vec(offsets, 0.0), vec(goal_offsets, 0.0)
        self.nearest_layers = vec(nearest_layers, 0.0) > 0.5
        self.stem = nn.Conv2d(2 * layers + 3, width, STRIDE, stride=STRIDE)
        self.goal = nn.Embedding(layers, width)  # row 0 (floor, never a goal) stands for no goal
        self.enc = ResBlock(width)
        self.down = nn.Conv2d(width, deep, 3, stride=2, padding=1)
        self.mid = nn.Sequential(*[ResBlock(deep) for _ in range(blocks)])
        self.up = nn.ConvTranspose2d(deep, width, 2, stride=2)
        self.dec = ResBlock(width)
        self.head = nn.Conv2d(width, layers * STRIDE * STRIDE, 1)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.near_w = nn.Parameter(torch.full((layers,), 6.0))
        self.bias = nn.Parameter(torch.full((layers,), -3.0))
        self.goal_dec_w = nn.Parameter(torch.full((layers,), 6.0))
        self.goal_like_w = nn.Parameter(torch.zeros(layers))

    def forward(self, decoded, layers, observed, nearest, likelihood, goals, distance=None):
        """decoded, nearest: (B, C, H, W) in [0, 1]; layers unused (nearest holds the observed
        cells); observed (B, H, W) bool; likelihood (B, H, W); goals (B,) 1..C-1 or -1;
        distance (B, H, W) cells to the nearest observed cell (None: 0). H, W multiples of 8."""
        B, C, H, W = decoded.shape
        obs = observed.unsqueeze(1).to(decoded.dtype)
        dist = (torch.zeros_like(obs) if distance is None
                else distance.unsqueeze(1).to(decoded.dtype).clamp(max=4 * DISTANCE_SCALE) / DISTANCE_SCALE)
        x = self.stem(torch.cat([nearest, obs, dist, decoded, likelihood.unsqueeze(1)], 1))
        x = x + self.goal(goals.clamp_min(0)).unsqueeze(-1).unsqueeze(-1)
        skip = self.enc(x)
        y = self.dec(skip + self.up(self.mid(self.down(skip))))
        delta = F.pixel_shuffle(self.head(F.gelu(y)), STRIDE)
        base = self.near_w.view(1, C, 1, 1) * nearest + (self.bias + self.offsets).view(1, C, 1, 1)
        out = delta + base
        rows = torch.nonzero(goals >= 1).flatten()
        if self.nearest_layers.any():
            plain = 3.0 * (2 * nearest - 1)
            out = torch.where(self.nearest_layers.view(1, C, 1, 1), plain, out)
        if len(rows) and self.goal_source == 'likelihood':
            g = goals[rows]
            like = likelihood[rows].clamp(1e-4, 1 - 1e-4)
            out = out.index_put((rows, g), torch.log(like / (1 - like)) + self.goal_offsets[g].view(-1, 1, 1))
        elif len(rows):
            g = goals[rows]
            goal_logit = (delta[rows, g] + self.near_w[g].view(-1, 1, 1) * nearest[rows, g]
                          + (self.bias + self.goal_offsets)[g].view(-1, 1, 1)
                          + self.goal_dec_w[g].view(-1, 1, 1) * decoded[rows, g]
                          + self.goal_like_w[g].view(-1, 1, 1) * likelihood[rows])
            out = out.index_put((rows, g), goal_logit)
        return out


def build_context_decoder(kw: dict):
    """The decoder a model file's `context_decoder` config names: kind 'residual' (ResidualDecoder)
    or, without a kind, the ContextDecoder."""
    return build_kind(kw, {'context': ContextDecoder, 'residual': ResidualDecoder}, 'context', 'context_decoder')
