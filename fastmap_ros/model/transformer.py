"""Mask transformer: BERT-style bidirectional encoder over the token grid, with an optional goal token.

Blocks use plain nn.Linear and F.scaled_dot_product_attention so that dynamic int8 quantization and
ONNX export cover every projection.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from fastmap_ros.model.layers import GRID, NUM_LAYERS


class Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.fc1 = nn.Linear(dim, int(dim * mlp_ratio))
        self.fc2 = nn.Linear(int(dim * mlp_ratio), dim)

    def forward(self, x, attn_mask=None):
        B, N, D = x.shape
        qkv = self.qkv(self.norm1(x)).view(B, N, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4)
        attn = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], attn_mask=attn_mask)
        x = x + self.proj(attn.transpose(1, 2).reshape(B, N, D))
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x))))


class MaskTransformer(nn.Module):
    """tokens (B, 196) in [0, 2^b] (2^b = mask) and goal (B,) layer index 1..15 or -1 -> logits (B, 196, 2^b)."""

    def __init__(self, num_bits: int = 9, dim: int = 256, depth: int = 4, heads: int = 4,
                 mlp_ratio: float = 4.0, num_goals: int = NUM_LAYERS - 1):
        super().__init__()
        self.vocab = 2 ** num_bits
        self.mask_index = self.vocab  # input-only index
        self.token_emb = nn.Embedding(self.vocab + 1, dim)
        self.row_emb = nn.Parameter(torch.zeros(GRID, 1, dim))
        self.col_emb = nn.Parameter(torch.zeros(1, GRID, dim))
        self.goal_emb = nn.Embedding(num_goals, dim)
        self.goal_pos = nn.Parameter(torch.zeros(1, 1, dim))
        self.blocks = nn.ModuleList(Block(dim, heads, mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)
        self.head = nn.Linear(dim, self.vocab)
        for p in (self.row_emb, self.col_emb, self.goal_pos):
            nn.init.trunc_normal_(p, std=0.02)
        nn.init.trunc_normal_(self.token_emb.weight, std=0.02)
        nn.init.trunc_normal_(self.goal_emb.weight, std=0.02)

    def forward(self, tokens: torch.Tensor, goal: torch.Tensor = None) -> torch.Tensor:
        """goal None: unconditional, no goal token. Otherwise (B,) layer indices; a row with -1 has its
        goal slot hidden from attention, which equals omitting the token, so mixed batches work."""
        pos = (self.row_emb + self.col_emb).view(1, GRID * GRID, -1)
        x = self.token_emb(tokens) + pos
        n = x.shape[1]
        keep = None
        if goal is not None:
            g = self.goal_emb((goal - 1).clamp_min(0)).unsqueeze(1) + self.goal_pos
            x = torch.cat([x, g], dim=1)
            has_goal = goal >= 1
            if not bool(has_goal.all()):
                keep = torch.ones(x.shape[0], 1, 1, n + 1, dtype=torch.bool, device=x.device)
                keep[:, 0, 0, n] = has_goal
        for blk in self.blocks:
            x = blk(x, keep)
        return self.head(self.norm(x[:, :n]))
