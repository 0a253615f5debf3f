name: no_audio_aug@cpu
description: No audio augmentation
width: 128
observation:
  n_obs_steps: 2
  image_size: 64
  audio_rate: 16000
  audio_seconds: 2.0
  audio_channels: 2
  state_dim: 4
  control_rate: 20.0
action:
  dim: 3
  horizon: 16
  n_action_steps: 8
audio_encoder:
  name: stft_magnitude
  params:
    backbone:
      channels:
      - 16
      - 32
      - 64
      - 128
      norm: group
      groups: 8
      stem_width: 16
    mlp_hidden: 128
    input_pool:
    - 2
    - 2
    stft:
      n_fft: 512
      win_length: 400
      hop_length: 160
      compression: log1p
vision_encoder:
  name: resnet18
  params:
    backbone:
      channels:
      - 16
      - 32
      - 64
      - 128
      norm: group
      groups: 8
      stem_width: 16
    weights: null
    mlp_hidden: 0
fusion:
  name: paper_attention
  params:
    depth: 1
    heads: 4
    ff_mult: 4
    dropout: 0.0
    activation: relu
head:
  name: diffusion_unet
  params:
    down_dims:
    - 64
    - 128
    - 256
    kernel_size: 5
    n_groups: 8
    step_embed_dim: 128
    scheduler: dpm_solver
    num_train_timesteps: 50
    num_inference_steps: 4
    beta_schedule: squaredcos_cap_v2
    beta_start: 0.0001
    beta_end: 0.02
    clip_sample: true
    prediction_type: sample
augmentations:
- name: random_crop
  params:
    scale: 0.95
    same_for_frames: true
- name: color_jitter
  params:
    brightness: 0.3
    contrast: 0.4
    saturation: 0.5
    hue: 0.08
training:
  batch_size: 32
  epochs: 20
  lr: 0.001
  betas:
  - 0.95
  - 0.999
  weight_decay: 1.0e-06
  warmup_steps: 20
  grad_clip: 1.0
  ema_power: 0.75
  ema_max_decay: 0.9999
  precision: fp32
  seed: 1
  checkpoint_every: 500
  val_episodes: auto
  val_every: 100
composed_from:
- no_audio_aug
- cpu
- training.seed=1
