"""BitVAE tokenizer: a patch-wise CNN encoder, sign binarization to b bits, a residual CNN decoder.

Encoder and decoder are both patch-local (stride-16 encoder, per-patch decoder), so a map's tokens
depend only on their own 16 x 16 patch and decoding is exact as a lookup table of 2^b patches.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from fastmap_ros.model.layers import NUM_LAYERS, PATCH


def bits_to_index(bits: torch.Tensor) -> torch.Tensor:
    """(..., b) tensor of +-1 (or 0/1) bits -> (...,) int64 token index, bit k has weight 2^k."""
    b = bits.shape[-1]
    weights = 2 ** torch.arange(b, device=bits.device)
    return ((bits > 0).long() * weights).sum(-1)


def index_to_bits(index: torch.Tensor, num_bits: int) -> torch.Tensor:
    """(...,) token index -> (..., b) float tensor of +-1 bits; inverse of bits_to_index."""
    weights = 2 ** torch.arange(num_bits, device=index.device)
    return ((index.unsqueeze(-1) & weights) > 0).float() * 2 - 1


def binarize(x: torch.Tensor) -> torch.Tensor:
    """Sign binarization, 1 where x > 0 else -1, with a straight-through gradient."""
    hard = torch.where(x > 0, torch.ones_like(x), -torch.ones_like(x))
    return x + (hard - x).detach()


class ResBlock(nn.Module):
    def __init__(self, ch: int):
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1)

    def forward(self, x):
        return x + self.conv2(F.gelu(self.conv1(F.gelu(x))))


class PatchEncoder(nn.Module):
    """(B, C, H, W) map -> (B, b, H/16, W/16) pre-binarization features; each patch independently."""

    def __init__(self, num_bits: int, width: int, layers: int = NUM_LAYERS):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(layers, width // 2, 4, stride=4), nn.GELU(),
            nn.Conv2d(width // 2, width, 4, stride=4), nn.GELU(),
            nn.Conv2d(width, width, 1), nn.GELU(),
            nn.Conv2d(width, num_bits, 1),
        )

    def forward(self, maps):
        return self.net(maps)


class PatchDecoder(nn.Module):
    """(N, b) bits -> (N, C, 16, 16) logits of one patch each: 4x4 -> 8x8 -> 16x16 with residual blocks."""

    def __init__(self, num_bits: int, width: int, layers: int = NUM_LAYERS):
        super().__init__()
        self.width = width
        self.stem = nn.Linear(num_bits, width * 16)
        self.body = nn.Sequential(
            ResBlock(width),
            nn.ConvTranspose2d(width, width // 2, 2, stride=2), ResBlock(width // 2),
            nn.ConvTranspose2d(width // 2, width // 4, 2, stride=2), ResBlock(width // 4),
            nn.GELU(), nn.Conv2d(width // 4, layers, 1),
        )

    def forward(self, bits):
        x = self.stem(bits).view(-1, self.width, 4, 4)
        return self.body(x)


class BitVAE(nn.Module):
    def __init__(self, num_bits: int = 9, enc_width: int = 128, dec_width: int = 128):
        super().__init__()
        self.num_bits = num_bits
        self.encoder = PatchEncoder(num_bits, enc_width)
        self.decoder = PatchDecoder(num_bits, dec_width)

    @property
    def vocab_size(self) -> int:
        return 2 ** self.num_bits

    def encode_bits(self, maps: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, h, w, b) binarized features (straight-through)."""
        return binarize(self.encoder(maps).permute(0, 2, 3, 1))

    def encode(self, maps: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, h*w) token indices, row-major over the patch grid."""
        bits = self.encode_bits(maps)
        return bits_to_index(bits).flatten(1)

    def decode_patches(self, bits: torch.Tensor) -> torch.Tensor:
        """(N, b) bits -> (N, C, 16, 16) logits."""
        return self.decoder(bits)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        """Reconstruction logits (B, C, H, W) of maps whose sides are multiples of 16."""
        B, C, H, W = maps.shape
        bits = self.encode_bits(maps)  # B, h, w, b
        h, w = bits.shape[1:3]
        logits = self.decode_patches(bits.reshape(-1, self.num_bits))
        return patches_to_map(logits.view(B, h, w, C, PATCH, PATCH))

    @torch.no_grad()
    def patch_table(self) -> torch.Tensor:
        """Decoded probability of every token: (2^b, C, 16, 16). The exact decoder as a lookup table."""
        index = torch.arange(self.vocab_size)
        return torch.sigmoid(self.decode_patches(index_to_bits(index, self.num_bits)))


def map_to_patches(maps: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, h, w, C, 16, 16)."""
    B, C, H, W = maps.shape
    x = maps.view(B, C, H // PATCH, PATCH, W // PATCH, PATCH)
    return x.permute(0, 2, 4, 1, 3, 5)


def patches_to_map(patches: torch.Tensor) -> torch.Tensor:
    """(B, h, w, C, 16, 16) -> (B, C, H, W); inverse of map_to_patches."""
    B, h, w, C, p, q = patches.shape
    return patches.permute(0, 3, 1, 4, 2, 5).reshape(B, C, h * p, w * q)


def code_entropy_loss(features: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
    """Lookup-free quantization entropy term (as in LFQ / MaskBit): with a soft assignment of each
    token to all 2^b sign codes, each token should be confident (low per-sample entropy) while the
    batch uses many codes (high entropy of the mean assignment). Without it the sign codes collapse
    onto a handful of tokens. features: (N, b) pre-binarization values."""
    b = features.shape[-1]
    codes = index_to_bits(torch.arange(2 ** b, device=features.device), b)  # (2^b, b)
    logp = torch.log_softmax(features @ codes.T / temperature, -1)
    p = logp.exp()
    per_sample = -(p * logp).sum(-1).mean()
    mean = p.mean(0)
    batch = -(mean * mean.clamp_min(1e-9).log()).sum()
    return per_sample - batch


def reconstruction_loss(logits: torch.Tensor, target: torch.Tensor):
    """BCE + soft IoU (weights 1.0 each); the IoU term averages the layers present in the batch.

    logits and target: (N, C, ...). Returns (total, bce, iou_loss)."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    prob = torch.sigmoid(logits)
    dims = [0] + list(range(2, logits.dim()))
    inter = (prob * target).sum(dims)
    union = (prob + target - prob * target).sum(dims)
    present = target.sum(dims) > 0
    iou = inter[present] / union[present].clamp_min(1e-6)
    iou_loss = 1 - iou.mean() if present.any() else logits.new_zeros(())
    return bce + iou_loss, bce, iou_loss
