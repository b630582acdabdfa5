# Fine-tuning of the shipped default's transformer for a robot's partial maps: half of the cases
# get an exploration mask (one seen blob around a random start, the goal and 2 patches around it never seen:
# training/masking.py make_explore_mask), the other half the paper's masks as before. The tokenizer
# and the residual decoder stay those of the shipped model; a model file per checkpoint
# (runs/<run>/fastmap_objmask_step<N>.safetensors) is kept to pick one on the validation splits:
#   python -m fastmap_ros train --config params/fastmap_navtune.yaml --stage transformer \
#       --init fastmap_ros/model/weights/fastmap_default.safetensors --run-dir runs/navtune --threads 2
base: fastmap_default.yaml
train:
  checkpoint_every: 250
  transformer:
    steps: 1000
    lr: 0.0003
    p_explore_mask: 0.5
    snapshots: true
