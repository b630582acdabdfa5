# The shipped default with a context decoder: the tokenizer and transformer of the default model
# file, frozen, and a small residual CNN that refines the patch decode with the observed cells
# around each masked patch (fastmap_ros/context_decoder.py). Trained with:
#   python -m fastmap_ros train --config params/fastmap_context.yaml --stage context \
#       --init fastmap_ros/models/fastmap_default.safetensors --run-dir runs/context --threads 2
base: fastmap_default.yaml
context_decoder:
  width: 48
train:
  context:
    steps: 3000
    batch: 8
    lr: 0.001
    checkpoint_every: 100
    val_cases: 48
    p_object_mask: 0.75
    p_unconditional: 0.15
