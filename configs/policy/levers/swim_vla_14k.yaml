# The shipped recipe (swim_vla.yaml) trained for 14,000 steps instead of 20,000 (the cosine schedule
# shortened to match; everything else, batch 4 included, as swim_vla.yaml). Why: 28,000 steps fitted
# the training batches more closely (VSP 2.1 -> 1.2 px) and grasped 38 fewer of 500 (swim_vla_28k),
# so the shipped 20,000 may already be past the best point; 14,000 is the same factor (1.4) the other
# way, and would also leave a third of the issue's hour free. Trained on data/demos_canonical.
# Measured (33.2 min at 28.1 samples/s, 2 threads alone): packing 50/50, reaching 133/150, grasping
# 181/300 (fp32, draws 0-2; 300/500 over five) against 50, 133, 182 (306/500); boxes 30/111; held-out
# phrasings (draw 0) reaching 45/50, grasping 49/100 (20k: 60). Not adopted (docs/policy.md,
# twenty-fourth lever).
name: swim_vla_14k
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
  steps: 14000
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
