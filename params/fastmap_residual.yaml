# The default's decoder: nearest fill plus a learned correction (ResidualDecoder in
# fastmap_ros/context_decoder.py) on the frozen tokenizer and transformer of the default model
# file, trained on the Gibson training floors and ProcTHOR training houses of params/splits.yaml:
#   python -m fastmap_ros train --config params/fastmap_residual.yaml --stage context \
#       --init fastmap_ros/models/fastmap_default.safetensors --run-dir runs/residual --threads 2
base: fastmap_default.yaml
context_decoder:
  kind: residual
  width: 32
  deep: 64
  blocks: 2
train:
  context:
    steps: 1500       # run: 1000 steps under a 3500-step schedule, resumed from step 1000 under this one
    batch: 12
    crop: 128          # cells: random 128 x 128 crops on the patch grid of the 224 x 224 windows
    lr: 0.001
    checkpoint_every: 250
    val_cases: 150
    p_object_mask: 0.75
    p_unconditional: 0.15
    mask_ratios: [0.3, 0.7]
    pool: {gibson: 5000, procthor: 3000}
    procthor_share: 0.3
