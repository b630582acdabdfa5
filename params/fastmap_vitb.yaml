# The paper's configuration: ViT-B mask transformer (12 layers, 12 heads, dim 768), 9-bit BitVAE.
# Too slow to train on a 2-core CPU; kept for fidelity and for the speed benchmark.
name: fastmap-vitb
tokenizer:
  num_bits: 9
  enc_width: 128
  dec_width: 128
transformer:
  dim: 768
  depth: 12
  heads: 12
  mlp_ratio: 4.0
train:
  transformer:
    steps: 100000
    batch: 64
    lr: 0.0001
