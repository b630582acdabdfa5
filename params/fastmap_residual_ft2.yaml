# Third run of the residual decoder: from the second run's decoder (params/fastmap_residual_ft.yaml,
# runs/resC), another fresh cosine schedule:
#   python -m fastmap_ros train --config params/fastmap_residual_ft2.yaml --stage context \
#       --init runs/resC/fastmap_context.safetensors --run-dir runs/resD --threads 2
base: fastmap_residual_ft.yaml
train:
  context:
    steps: 1000
    lr: 0.0003
    checkpoint_every: 500
