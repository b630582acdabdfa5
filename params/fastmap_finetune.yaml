# Fine-tuning of the shipped default: the same model, its transformer trained further from the
# shipped weights with the paper's mask schedule restarted, a model file kept per checkpoint
# (runs/<run>/fastmap_objmask_step<N>.safetensors) to pick one on the validation floors:
#   python -m fastmap_ros train --config params/fastmap_finetune.yaml --stage transformer \
#       --init fastmap_ros/models/fastmap_default.safetensors --run-dir runs/finetune --threads 2
base: fastmap_default.yaml
train:
  transformer:
    steps: 2000
    lr: 0.0003
    snapshots: true
