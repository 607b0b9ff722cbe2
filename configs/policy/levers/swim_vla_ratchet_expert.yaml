# The shipped recipe (swim_vla.yaml) trained on the ratchet-grasps dataset (`swim-flow demos generate
# --out data/demos_ratchet --expert grasping=ratchet`): every grasp a ramp and one to four cycles that
# ease the active drive and pull it on again, sampled round one canonical ratchet. Why: a canonical box
# grasp holds only for its one release's timing (perturbed by a policy-sized command error it grasps in
# 0.32 of replays); each ratchet cycle is another chance for a caught tip to spring past a corner, and on
# the draw-0 test conditions its grasps hold in 0.50 (boxes), 0.60 (hexagons), 0.61 (cylinders) of the
# replays against 0.32 / 0.42 / 0.54, its bound 84/100 against 81 (docs/tasks.md). Everything else as
# swim_vla.yaml.
# Measured (49.3 min, 27 samples/s, 2 threads): packing 50/50, reaching 138/150, grasping 287/500 (fp32,
# draws 0-4) against 50, 133, 306; stars 60/142 (88 for the refined lever), boxes 25/111 (25); held-out
# phrasings 47 / 57 (45 / 60). Not adopted (docs/policy.md, "A twenty-sixth lever").
name: swim_vla_ratchet_expert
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
