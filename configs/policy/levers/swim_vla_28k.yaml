# The shipped recipe (swim_vla.yaml) trained for 28,000 steps instead of 20,000 (the cosine schedule
# stretched to match; everything else, batch 4 included, as swim_vla.yaml). Why: the issue's budget is
# a run of about an hour on this 2-core machine, and the shipped recipe now takes ~41 min for 20,000
# steps alone (~8 steps/s), so 28,000 is what the hour holds. The only measurement of a longer run
# (30k steps) was of the fourth run's recipe, before the locator; the head learns to use the locator
# late (between 6k and 10k steps, docs/policy.md "Seventh run"), so the current recipe may not be done
# at 20k. Trained on data/demos_canonical, as swim_vla.yaml.
# Measured (68.8 min at 27.1 samples/s, 2 threads, on a machine slower than the shipped run's): packing 50/50,
# reaching 134/150, grasping 157/300 (fp32, draws 0-2; 268/500 over five) against 50, 133, 182 (306/500);
# boxes 25/111 over five draws; held-out phrasings (draw 0)
# reaching 45/50, grasping 50/100. Not adopted (docs/policy.md, twenty-second lever).
name: swim_vla_28k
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
  steps: 28000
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
