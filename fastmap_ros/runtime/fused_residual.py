"""The residual decoder's inference path, fused: the same numbers as ResidualDecoder.forward on the
patch decode (FastMap.context_logits, then sigmoid and paste-back), with less memory traffic.

What it leaves out, and why the result is the same:
- The full-resolution patch decode (16 x 224 x 224). The decoder reads it only through its stem, a
  4 x 4 stride-4 convolution whose windows lie inside one 16 x 16 patch, so the stem's share of the
  decoded channels is a function of the patch's token: one table (tokens x 32 x 4 x 4), one gather.
  Only the goal layer of goal cases needs the decoded cells themselves (one layer, by table).
- The 35-channel input: nearest fill, observed, distance and goal likelihood are written into one
  19-channel buffer, read by the stem's other weights.
- Separate pixel-shuffle, add, where and sigmoid passes over 16 x 224 x 224: the correction is added
  in place through a permuted view, then one in-place sigmoid and one paste-back.
Measured equal to the reference path (test/test_fused_residual.py)."""
import copy

import numpy as np
import torch
import torch.nn.functional as F

from fastmap_ros.model.context_decoder import DISTANCE_SCALE, ResidualDecoder, STRIDE
from fastmap_ros.model.layers import GRID, PATCH
from fastmap_ros.model.tokenizer import patches_to_map
from fastmap_ros.runtime.nearest import nearest_fill


def supports(decoder) -> bool:
    """Whether this path computes `decoder` (a ResidualDecoder; other decoders take the reference path)."""
    return isinstance(decoder, ResidualDecoder)


class FusedResidual:
    """Built once per (decoder, patch table); call it on the token step's outputs."""

    def __init__(self, decoder: ResidualDecoder, table: torch.Tensor, dtype: torch.dtype = torch.float32):
        """table: (2^b, C * 16 * 16) decoded probabilities of every token (FastMap.table); dtype: of the
        convolutions (bfloat16: their weights are a converted copy in channels-last layout, which
        oneDNN runs on AMX where the CPU has it); the full-resolution work stays float32."""
        self.d = decoder
        self.dtype = dtype
        self.layout = torch.channels_last if dtype != torch.float32 else torch.contiguous_format
        self.net = (copy.deepcopy(decoder).to(dtype).to(memory_format=self.layout) if dtype != torch.float32
                    else decoder)
        C = decoder.layers
        self.C = C
        w = decoder.stem.weight.detach()  # (width, 2C + 3, 4, 4): nearest C, obs, dist, decoded C, likelihood
        width = w.shape[0]
        V = table.shape[0]
        patches = table.view(V, C, PATCH, PATCH)
        # the stem on each token's decoded patch alone: (V, width, 4, 4), no bias
        with torch.no_grad():
            self.stem_table = F.conv2d(patches, w[:, C + 2:2 * C + 2], stride=STRIDE).to(dtype).contiguous()
        # nearest, obs, dist, likelihood
        self.stem_w = torch.cat([w[:, :C + 2], w[:, 2 * C + 2:]], 1).to(dtype).contiguous()
        self.stem_b = decoder.stem.bias.detach().to(dtype)
        self.goal_table = table.view(V, C, PATCH * PATCH)
        self.width = width

    @torch.no_grad()
    def __call__(self, layers, observed, goals, tokens, likelihood):
        """layers (B, C, 224, 224) float tensor, observed (B, 224, 224) bool tensor, goals (B,) int64
        (-1: none, or unconditional), tokens (B, 196) the completed token grid, likelihood (B, 224,
        224) the goal likelihood. -> (probs (B, C, H, W) with observed cells pasted back, likelihood
        with observed cells set), as FastMap.complete_windows before numpy."""
        d, C = self.d, self.C
        B, _, H, W = layers.shape
        # nearest fill, observed, distance, likelihood in one buffer: the stem's non-token inputs
        buf = np.empty((B, C + 3, H, W), np.float32)
        obs_np = observed.numpy()
        nearest_fill(layers.numpy(), obs_np, return_distance=True, out=buf[:, :C], dist_out=buf[:, C + 1])
        buf[:, C] = obs_np
        np.minimum(buf[:, C + 1], 4 * DISTANCE_SCALE, out=buf[:, C + 1])
        buf[:, C + 1] *= 1.0 / DISTANCE_SCALE
        inputs = torch.from_numpy(buf)
        inputs[:, C + 2] = likelihood
        nearest = inputs[:, :C]
        x = F.conv2d(inputs.to(self.dtype), self.stem_w, self.stem_b, stride=STRIDE)
        h, w = H // STRIDE, W // STRIDE
        q = PATCH // STRIDE  # stem cells per patch side
        x += self.stem_table[tokens].view(B, GRID, GRID, self.width, q, q).permute(0, 3, 1, 4, 2, 5).reshape(
            B, self.width, h, w)
        net = self.net
        x += net.goal(goals.clamp_min(0)).unsqueeze(-1).unsqueeze(-1)
        x = x.contiguous(memory_format=self.layout)
        skip = net.enc(x)
        y = net.dec(skip + net.up(net.mid(net.down(skip))))
        head = net.head(F.gelu(y))  # (B, C * 16, h, w): channel c * 16 + i * 4 + j is sub-cell (i, j) of layer c
        out = torch.addcmul((d.bias + d.offsets).view(1, C, 1, 1), d.near_w.view(1, C, 1, 1), nearest)
        out.view(B, C, h, STRIDE, w, STRIDE).add_(head.view(B, C, STRIDE, STRIDE, h, w).permute(0, 1, 4, 2, 5, 3))
        rows = torch.nonzero(goals >= 1).flatten()
        goal_logit = None
        if len(rows):
            g = goals[rows]
            if d.goal_source == 'likelihood':
                like = likelihood[rows].clamp(1e-4, 1 - 1e-4)
                goal_logit = torch.log(like / (1 - like)) + d.goal_offsets[g].view(-1, 1, 1)
            else:  # out holds delta + a * nearest + b + offset on the goal layer: swap in its goal terms
                decoded = patches_to_map(self.goal_table[tokens[rows], g.view(-1, 1)].view(
                    len(rows), GRID, GRID, 1, PATCH, PATCH))[:, 0]
                goal_logit = (out[rows, g] + (d.goal_offsets - d.offsets)[g].view(-1, 1, 1)
                              + d.goal_dec_w[g].view(-1, 1, 1) * decoded
                              + d.goal_like_w[g].view(-1, 1, 1) * likelihood[rows])
        plain = torch.nonzero(d.nearest_layers).flatten()
        if len(plain):
            out[:, plain] = 3.0 * (2 * nearest[:, plain] - 1)
        if goal_logit is not None:
            out[rows, goals[rows]] = goal_logit
        out.sigmoid_()
        torch.where(observed.unsqueeze(1), layers, out, out=out)
        return out
