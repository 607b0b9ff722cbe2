# The shipped recipe (swim_vla.yaml: consistent-grasps data, data/demos_canonical) with grounding
# scenes for the target locator (`train.grounding_scenes`): 2,000 rendered first frames of fresh
# training-split reaching and grasping layouts, every one with a distractor of the target's colour and
# another shape (`swim-flow demos scenes --out data/grounding_scenes_c1 --n 2000 --confusers 1`), 4 of
# them beside every step's batch, supervising keypoint 0 alone. Why: half the shipped checkpoint's
# reaching misses put the target on a same-colour distractor on the other side, and confuser layouts
# in the demonstrations did not move one of the locator's picks (docs/policy.md, "A seventeenth
# lever"); in these scenes only the shape word tells the two objects apart.
# Measured (91.7 min, 14.5 samples/s, 2 threads): packing 50/50, reaching 135/150, grasping 186/300
# (fp32, draws 0-2; 311/500 over five) against 50, 133, 182 (306/500); same-colour-opposite reaches
# 38/48 (38/48); held-out phrasings 45 / 63 (45 / 60). Not adopted (docs/policy.md, "An eighteenth lever").
name: swim_vla_grounding_scenes
horizon: 15
action_dim: 2
proprio_dim: 2
image_shape:
- 256
- 256
- 3
vision:
  kind: vit
  image_size: 112
  patch_size: 16
  hidden_size: 192
  num_layers: 3
  num_heads: 3
  intermediate_size: 384
text:
  mode: minilm_frozen
  max_tokens: 32
  embed_dim: 128
  minilm_dir: null
trunk:
  hidden_size: 256
  num_layers: 4
  num_heads: 4
  intermediate_size: 512
  pretrained_dir: null
  lora_rank: 32
  lora_alpha: 16
  lora_dropout: 0.0
head:
  kind: diffusion
  hidden_size: 256
  num_blocks: 3
  time_embed_dim: 64
diffusion:
  num_train_steps: 50
  num_inference_steps: 10
  beta_schedule: squaredcos_cap_v2
  clip_sample: true
  clip_sample_range: 1.0
  set_alpha_to_one: true
  noise_samples: 8
  loss_weighting: min_snr
  min_snr_gamma: 5.0
vsp:
  weight: 0.15
  hidden_size: 512
  num_anchors: 4
train:
  steps: 20000
  batch_size: 4
  lr: 0.0003
  weight_decay: 0.0001
  betas:
  - 0.9
  - 0.999
  warmup_steps: 500
  min_lr_ratio: 0.0
  grad_clip: 1.0
  precision: auto
  checkpoint_every: 1000
  log_every: 10
  num_workers: 0
  seed: 0
  augment:
    mirror: true
    shift_px: 4
  start_weight: 5.0
  start_steps: 3
  start_tasks:
  - packing
  - reaching
  grounding_scenes:
    path: data/grounding_scenes_c1
    batch_size: 4
  task_shares:        # the shipped draws' shares (start weights included)
    packing: 0.1009
    reaching: 0.1431
    grasping: 0.7559
version: 1
grounding:
  weight: 0.5
  hidden_size: 512
locator:
  enabled: true
  image_size: 128
  channels: 24
  keypoints: 4
  fourier_bands: 8
