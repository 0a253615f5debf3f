name: spatial_aug@cpu
description: Spatial audio augmentation, independent per-channel scales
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
- name: spatial_noise
  params:
    p: 0.5
    level: snr_db
    level_range:
    - 5.0
    - 20.0
    snr_floor_db: -50.0
    noise:
      kind: synth
      folder: null
      categories: null
      synth_kinds:
      - tone
      - beep
      - babble
      - clicks
      - chords
      synth_bank: 256
      synth_bank_seconds: 4.0
      normalize: rms
      cache_mb: 256.0
    mode: independent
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
  precision: bf16
  seed: 1
  checkpoint_every: 500
  val_episodes: auto
  val_every: 100
composed_from:
- spatial_aug
- cpu
- training.seed=1
