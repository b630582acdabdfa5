# FastMap-VQVAE, the paper's tokenizer comparison: the default model with a learned codebook of
# 2^9 = 512 vectors (16-dim) in place of the BitVAE's 9 sign bits (fastmap_ros/vq_tokenizer.py);
# same encoder, decoder, transformer, data and schedules. Not shipped; trained with:
#   python -m fastmap_ros train --config params/fastmap_vqvae.yaml --run-dir runs/vqvae --threads 2
base: fastmap_default.yaml
name: fastmap-vqvae-4L256
tokenizer:
  kind: vq
  code_dim: 16
train:
  tokenizer:
    restart_every: 50   # unused codes restart as encoder outputs, in the first 75% of the steps
  transformer:
    snapshots: true
