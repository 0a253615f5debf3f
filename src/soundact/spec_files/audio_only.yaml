# Table I (a), (d), (e) Audio-Only (Stereo): ours without the vision encoder (and its augmentations).
# The fusion keeps ours' layout with the one audio token (a residual feed-forward block, then 2 x width -> width).
name: audio_only
description: Audio-only (stereo)
width: 768
observation: {n_obs_steps: 2, image_size: 224, audio_rate: 16000, audio_seconds: 2.0}
action: {horizon: 16, n_action_steps: 8}
audio_encoder:
  name: stft_magnitude
  params: {stft: {n_fft: 512, win_length: 400, hop_length: 160}}
fusion:
  name: paper_attention
  params: {depth: 1, heads: 8}
head:
  name: diffusion_unet
  params: {down_dims: [256, 512, 1024], kernel_size: 5, n_groups: 8, scheduler: ddim}
augmentations:
  - name: spatial_noise
    params: {mode: complementary, p: 0.5}
training: {batch_size: 64, epochs: 50, lr: 1.0e-4}
