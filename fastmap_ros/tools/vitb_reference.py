"""The speed reference of the project's speed claims: an eager torch fp32 ViT-B forward pass.

torch.nn.TransformerEncoder with ViT-B's shape (12 layers, width 768, 12 heads, feed-forward 3072,
pre-norm, GELU) over 197 tokens, with a token embedding in front and a 512-way head behind, batch 1,
under torch.inference_mode(), which takes torch's native fast path: the fastest plain-torch ViT-B,
so a ratio against it is against the best eager ViT-B, not a slow one. Random weights (speed only).
"""
import statistics
import time

TOKENS = 197
VOCAB = 513  # 2^9 token indices + the mask index, as FastMap's transformer
HEAD = 512


def build(seed: int = 0):
    import torch
    import torch.nn as nn
    torch.manual_seed(seed)
    layer = nn.TransformerEncoderLayer(768, 12, 3072, dropout=0.0, activation='gelu', batch_first=True,
                                       norm_first=True)
    model = nn.ModuleDict({'embed': nn.Embedding(VOCAB, 768),
                           'encoder': nn.TransformerEncoder(layer, 12, enable_nested_tensor=False),
                           'head': nn.Linear(768, HEAD)})
    return model.eval()


def forward_ms(threads: int = 2, repeats: int = 20, warmup: int = 3, model=None) -> list:
    """Milliseconds of `repeats` forward passes (batch 1, 197 tokens) on `threads` threads."""
    import torch
    torch.set_num_threads(threads)
    model = model or build()
    tokens = torch.randint(0, VOCAB, (1, TOKENS))
    out = []
    with torch.inference_mode():
        for i in range(warmup + repeats):
            t0 = time.perf_counter()
            model['head'](model['encoder'](model['embed'](tokens)))
            if i >= warmup:
                out.append((time.perf_counter() - t0) * 1e3)
    return out


if __name__ == '__main__':
    ms = forward_ms()
    print(f'ViT-B eager fp32, batch 1, 2 threads: median {statistics.median(ms):.1f} ms over {len(ms)}')
