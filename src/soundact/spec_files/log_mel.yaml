# Table I (b) Log-Mel Spectrogram: per-channel log-mel (ManiWAV's n_fft 400, hop 160, 64 mels).
name: log_mel
description: Log-mel spectrogram
width: 768
observation: {n_obs_steps: 2, image_size: 224, audio_rate: 16000, audio_seconds: 2.0}
action: {horizon: 16, n_action_steps: 8}
audio_encoder:
  name: log_mel
  params: {mel: {n_fft: 400, hop_length: 160, n_mels: 64}}
vision_encoder:
  name: clip_vit
  params: {architecture: vit_base_patch16_clip_224, weights: null}
fusion:
  name: paper_attention
  params: {depth: 1, heads: 8}
head:
  name: diffusion_unet
  params: {down_dims: [256, 512, 1024], kernel_size: 5, n_groups: 8, scheduler: ddim}
augmentations:
  - name: spatial_noise
    params: {mode: complementary, p: 0.5}
  - name: random_crop
    params: {scale: 0.95}
  - name: color_jitter
    params: {}
training: {batch_size: 64, epochs: 50, lr: 1.0e-4}
