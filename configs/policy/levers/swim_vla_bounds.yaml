# The shipped recipe (swim_vla.yaml) with the commands normalised by their minimum and maximum
# (OpenVLA-OFT's BOUNDS, as for ALOHA) instead of their 1st/99th percentiles (BOUNDS_Q99, as for
# LIBERO). Why: 71 of the 592 grasp demonstrations (12 %) re-wrap above the mirrored data's q99,
# 0.138 N m, up to the drive limit 0.15 N m; BOUNDS_Q99 clips every training target above it, so the
# shipped policy never commands more than 0.138 N m (its largest command over two test draws is
# exactly that), and 22 of those 71 demonstrations no longer grasp when replayed clipped. Everything
# else as swim_vla.yaml; trained on data/demos_canonical.
# Measured (52.1 min at 25.6 samples/s, 2 threads alone): packing 50/50, reaching 134/150, grasping
# 186/300 (fp32, draws 0-2; 302/500 over five) against 50, 133, 182 (306/500); boxes 27/111; held-out
# phrasings (draw 0) reaching 49/50, grasping 61/100. It sends the limit in 56 of 500 grasps, 51 of
# them failures (stalled wraps). Not adopted (docs/policy.md, twenty-third lever).
name: swim_vla_bounds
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
normalization:
  commands: bounds   # min/max instead of q01/q99: the drive limit 0.15 N m is reachable
  tendons: bounds_q99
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
