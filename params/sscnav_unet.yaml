# The SSCNav (CNN) comparison row of `python -m fastmap_ros eval`: a plain U-Net that completes the
# masked map on its own (fastmap_ros/model/sscnav_unet.py), trained from scratch on the windows and
# masks of the residual decoder's pools (params/fastmap_residual.yaml: same floors and houses, sizes,
# mask settings and seed, so the same windows), on a budget like that decoder's:
#   python -m fastmap_ros train --config params/sscnav_unet.yaml --stage sscnav --run-dir runs/sscnav --threads 1
# then copy runs/sscnav/sscnav_unet.safetensors (the checkpoint picked on validation) to
# fastmap_ros/model/weights/ablation/sscnav_unet.safetensors.
sscnav_unet:
  widths: [32, 64, 128]   # at 1/2, 1/4 and 1/8 of the 5 cm grid
  blocks: 1               # ResBlocks per encoder and decoder stage
  mid_blocks: 2           # at 1/8
train:
  seed: 0
  sscnav:
    steps: 1700         # run: 840 steps under a 1400-step schedule, resumed from step 840 under this one
    batch: 12
    crop: 128          # cells: random 128 x 128 crops on the patch grid of the 224 x 224 windows
    lr: 0.001
    checkpoint_every: 280
    val_cases: 150
    goal_loss: true    # masked_loss's goal term with each training case's goal (the net never sees it)
    p_object_mask: 0.75
    p_unconditional: 0.15
    mask_ratios: [0.3, 0.7]
    pool: {gibson: 5000, procthor: 3000}
    procthor_share: 0.3
