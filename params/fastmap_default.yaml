# FastMap default: sized for real time on a 2-core laptop CPU and for training there in about 2 h.
name: fastmap-default-4L256
tokenizer:
  num_bits: 9        # bits per token: 2^9 = 512 token indices (+1 input-only mask index)
  enc_width: 128     # channels of the patch-wise encoder
  dec_width: 64      # channels of the per-patch residual decoder
transformer:
  dim: 256
  depth: 4
  heads: 4
  mlp_ratio: 4.0
train:
  seed: 0
  val_floors: [Forkland_0, Merom_0, Onaga_0]   # held-out training floors, never trained on
  checkpoint_every: 200
  tokenizer:
    steps: 2000
    batch_windows: 8   # 8 windows -> ~1100 non-empty (+10% of empty) 16x16 patches ...
    batch_patches: 1024  # ... resampled to a fixed 1024 per step
    empty_keep: 0.1
    entropy_weight: 0.1   # LFQ code-usage entropy term; without it the codes collapse
    entropy_temperature: 1.0
    commitment_weight: 0.25  # keeps features near +-1 (as MaskBit's lookup-free quantizer)
    lr: 0.002
  transformer:
    steps: 1200
    batch: 32
    lr: 0.0006
    weight_decay: 0.05
    dataset_windows: 30000
    p_object_mask: 0.75   # object-aware masking with the goal token
    p_unconditional: 0.15 # random masking, no goal token (unconditional use)
    p_explore_mask: 0.0   # exploration masks (masking.make_explore_mask); 0.5 made navbench worse (docs/EVALUATION.md)
