# The CPU profile: the same structure as any spec, sized to train on a 2-core CPU in minutes.
# Overlay it on a spec (`--profile specs/profiles/cpu.yaml`): component slots are adjusted only where the spec
# has them, so vision-only stays vision-only. CLIP ViT-B/16 at 224 px becomes a narrow ResNet-18 at 64 px;
# the spectrogram is average-pooled 2x2 before a narrow ResNet-18.
name: "@cpu"
width: 128
observation: {image_size: 64}
vision_encoder:
  name: resnet18
  params: {backbone: {channels: [16, 32, 64, 128]}}
audio_encoder:
  params: {backbone: {channels: [16, 32, 64, 128]}, mlp_hidden: 128, input_pool: [2, 2]}
fusion:
  params: {depth: 1, heads: 4}
head:
  # predicting the clean trajectory ("sample") picked up the conditioning in fewer steps than predicting the
  # noise in early probes on the simulator (docs/results.md); the demo's 0.9 was measured with it
  params: {down_dims: [64, 128, 256], prediction_type: sample}
augmentations:
  # milder distractor noise (SNR 5..20 dB rather than -5..15): with a few minutes of training the full level
  # drowns the level-difference cue before the policy has learned it
  spatial_noise: {level_range: [5.0, 20.0]}
  background_noise: {level_range: [5.0, 20.0]}
training: {batch_size: 32, epochs: 20, lr: 1.0e-3, warmup_steps: 20, precision: auto}
