# The shipped recipe (swim_vla.yaml) with 16 locator keypoints instead of 4: keypoint 0 on the named
# target as before, 15 free (Diffusion Policy's spatial-softmax keypoints number 32). Why: the free
# keypoints are the action head's only fine spatial input besides the 7 x 7 ViT patches, and binding
# one of the three to the target's corner (the twentieth lever) cost stars 78 and hexagons 82 of 142
# and 130 over five draws (81-88 and 92-100 in the runs before): where the body is against the target may be what
# they carry. Trained on data/demos_canonical, as swim_vla.yaml. Everything else as swim_vla.yaml.
# Measured (41.8 min at 31.9 samples/s, 2 threads): packing 50/50, reaching 132/150, grasping 153/300 (fp32,
# draws 0-2; 268/500 over five) against 50, 133, 182 (306/500); boxes 25/111, stars 63/142 over five draws;
# held-out phrasings 44 / 54 (45 / 60). Not adopted (docs/policy.md, "A twenty-first lever").
name: swim_vla_keypoints16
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
  keypoints: 16
  fourier_bands: 8
