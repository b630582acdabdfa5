# Second run of the residual decoder: from the first run's decoder (params/fastmap_residual.yaml,
# runs/resB) with a fresh cosine schedule, the same data:
#   python -m fastmap_ros train --config params/fastmap_residual_ft.yaml --stage context \
#       --init runs/resB/fastmap_context.safetensors --run-dir runs/resC --threads 2
base: fastmap_residual.yaml
train:
  context:
    from_init: true
    steps: 1000       # run: 500 steps under a 3000-step schedule, resumed from step 500 under this one
    lr: 0.0005
    checkpoint_every: 250
