"""VQ-VAE tokenizer, for the paper's FastMap-VQVAE comparison: the BitVAE's patch-wise encoder and
per-patch decoder with a learned codebook of 2^b vectors in place of sign binarization. Tokens are
codebook indices, so the transformer, the masking and the decoding table are the same as with the
BitVAE (config `tokenizer: {kind: vq, ...}`)."""
import torch
import torch.nn as nn
import torch.nn.functional as F

from fastmap_ros.model.layers import PATCH
from fastmap_ros.model.tokenizer import PatchDecoder, PatchEncoder, patches_to_map


class VectorQuantizer(nn.Module):
    """Nearest-codebook-vector quantization with a straight-through gradient, the codebook and
    commitment losses of van den Oord et al., and a restart of unused codes (each set to a random
    encoder output of a recent batch): without it most codes of a 512-entry codebook go unused."""

    def __init__(self, codes: int, dim: int, commitment: float = 0.25):
        super().__init__()
        self.commitment = commitment
        self.codebook = nn.Embedding(codes, dim)
        nn.init.uniform_(self.codebook.weight, -1.0 / codes, 1.0 / codes)
        self.register_buffer('usage', torch.zeros(codes), persistent=False)

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """(N, d) -> (N,) index of the nearest code."""
        e = self.codebook.weight
        dist = z.pow(2).sum(1, keepdim=True) - 2 * z @ e.T + e.pow(2).sum(1)
        return dist.argmin(1)

    def forward(self, z: torch.Tensor):
        """(N, d) encoder outputs -> (quantized with straight-through gradient, loss, indices)."""
        index = self.nearest(z)
        q = self.codebook(index)
        loss = F.mse_loss(q, z.detach()) + self.commitment * F.mse_loss(z, q.detach())
        if self.training:
            self.usage += torch.bincount(index, minlength=len(self.usage)).float()
        return z + (q - z).detach(), loss, index

    @torch.no_grad()
    def restart_unused(self, z: torch.Tensor) -> int:
        """Codes unused since the last call take random rows of z (N, d); returns how many."""
        dead = torch.nonzero(self.usage == 0).flatten()
        if len(dead):
            pick = torch.randint(0, len(z), (len(dead),))
            self.codebook.weight[dead] = z[pick].detach()
        self.usage.zero_()
        return len(dead)


class VQVAE(nn.Module):
    """The BitVAE's interface (encode, patch_table, vocab_size, num_bits) on a VQ codebook."""

    def __init__(self, num_bits: int = 9, code_dim: int = 16, enc_width: int = 128, dec_width: int = 128):
        super().__init__()
        self.num_bits = num_bits
        self.code_dim = code_dim
        self.encoder = PatchEncoder(code_dim, enc_width)
        self.quantizer = VectorQuantizer(2 ** num_bits, code_dim)
        self.decoder = PatchDecoder(code_dim, dec_width)

    @property
    def vocab_size(self) -> int:
        return 2 ** self.num_bits

    def features(self, maps: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B * h * w, d) encoder outputs, row-major over the patch grid."""
        return self.encoder(maps).permute(0, 2, 3, 1).reshape(-1, self.code_dim)

    def encode(self, maps: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, h*w) token indices, row-major over the patch grid."""
        return self.quantizer.nearest(self.features(maps)).view(maps.shape[0], -1)

    def decode_patches(self, codes: torch.Tensor) -> torch.Tensor:
        """(N, d) code vectors -> (N, C, 16, 16) logits."""
        return self.decoder(codes)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        """Reconstruction logits (B, C, H, W) of maps whose sides are multiples of 16."""
        B, C, H, W = maps.shape
        q, _, _ = self.quantizer(self.features(maps))
        logits = self.decode_patches(q)
        return patches_to_map(logits.view(B, H // PATCH, W // PATCH, C, PATCH, PATCH))

    @torch.no_grad()
    def patch_table(self) -> torch.Tensor:
        """Decoded probability of every code: (2^b, C, 16, 16), as BitVAE.patch_table."""
        return torch.sigmoid(self.decode_patches(self.quantizer.codebook.weight))
