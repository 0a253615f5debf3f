# Ours with a flow-matching head (beyond the paper): the same encoders, fusion and FiLM UNet, trained to predict
# the velocity of a straight noise-to-trajectory path and sampled in 2 Euler steps (a call or an overlay may ask
# for 1-100; `solver: midpoint` for a second-order step at two network evaluations a step). docs/heads.md.
name: ours_flow
description: Stereo audio-visual, flow-matching head (beyond the paper)
width: 768
observation: {n_obs_steps: 2, image_size: 224, audio_rate: 16000, audio_seconds: 2.0}
action: {horizon: 16, n_action_steps: 8}
audio_encoder:
  name: stft_magnitude
  params: {stft: {n_fft: 512, win_length: 400, hop_length: 160}}
vision_encoder:
  name: clip_vit
  params: {architecture: vit_base_patch16_clip_224, weights: null}
fusion:
  name: paper_attention
  params: {depth: 1, heads: 8}
head:
  name: flow_unet
  params: {down_dims: [256, 512, 1024], kernel_size: 5, n_groups: 8, num_inference_steps: 2}
augmentations:
  - name: spatial_noise
    params: {mode: complementary, p: 0.5}
  - name: random_crop
    params: {scale: 0.95}
  - name: color_jitter
    params: {}
training: {batch_size: 64, epochs: 50, lr: 1.0e-4}
