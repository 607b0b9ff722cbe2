# The shipped recipe (swim_vla.yaml, eighth run) with a 4x wider, deeper diffusion head (hidden
# 1024, 4 FiLM blocks; shipped 256, 3). Why: grasping needs the diffusion head (the L1 heads grasp
# 12/100 against 50), and at 150 training steps the wider head's loss is 0.26 against 0.65 for the
# shipped one (512 x 6: 0.49), at 4.3 against 6.7 steps/s with two threads (docs/policy.md,
# "A ninth lever"). Everything else, data and seed as shipped. Measured (data/demos, 68.5 min):
# packing 50/50, reaching 132/150, grasping 158/300 (draws 0-2) against the shipped 50, 130, 156;
# held-out phrasings 45 / 44 (45 / 48). Within the noise: not adopted.
name: swim_vla_head1024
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
  hidden_size: 1024
  num_blocks: 4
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
