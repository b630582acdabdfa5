# Second run of the residual decoder: from the first run's decoder (params/fastmap_residual.yaml,
# runs/resB) with a fresh cosine schedule, the same data:
#   python -m fastmap_ros train --config params/fastmap_residual_ft.yaml --stage context \
#       --init runs/resB/fastmap_context.safetensors --run-dir runs/resC --threads 2
base: fastmap_residual.yaml
train:
  context:
    from_init: true
    steps: 3000
    lr: 0.0005
    checkpoint_every: 500
