# The CPU profile: the same structure as any spec, sized to train on a 2-core CPU in minutes.
# Overlay it on a spec (`--profile cpu`). It adjusts components by name and touches only the components it
# names, so vision-only stays vision-only and a plugin's component keeps its own parameters (a plugin sizes
# itself with an overlay of its own). CLIP ViT-B/16 at 224 px becomes a narrow ResNet-18 at 64 px; the
# spectrogram is average-pooled 2x2 before a narrow ResNet-18. Both ResNets' 7x7 stems are as narrow as their first
# stage (16 channels rather than timm's fixed 64): an architecture change, made because the 64-wide stem and its
# max-pool were a quarter of the training step (bench/train_step.py measures it); runs before 2026-12-15 had the 64-wide stem.
name_suffix: "@cpu"
width: 128
observation: {image_size: 64}
replace:
  clip_vit: resnet18
components:
  resnet18: {backbone: {channels: [16, 32, 64, 128], stem_width: 16}}
  # the library's audio encoders (all share the spectrogram + ResNet-18 params)
  stft_magnitude: &audio {backbone: {channels: [16, 32, 64, 128], stem_width: 16}, mlp_hidden: 128, input_pool: [2, 2]}
  stft_mag_phase: *audio
  log_mel: *audio
  mono: *audio
  attention: &fusion {depth: 1, heads: 4}
  paper_attention: *fusion
  # predicting the clean trajectory ("sample") picked up the conditioning in fewer steps than predicting the
  # noise in early probes on the simulator (docs/results.md); the demo's 0.9 was measured with it
  # DPM-Solver++ in 4 steps samples the same trained model as DDIM in 16 (same DDPM training), 2.5x faster
  # per chunk; over three training seeds on 40 fresh episodes each it scored SR 0.83 (100/120) against DDIM 16's
  # 0.81 (97/120), PSR 0.62 against 0.49 (bench/sampler_steps_3seeds.md). The paper's spec keeps DDIM 16.
  diffusion_unet: {down_dims: [64, 128, 256], prediction_type: sample, scheduler: dpm_solver, num_inference_steps: 4}
  # the flow head's UNet sized as the diffusion head's, so the two are compared on the same network
  flow_unet: {down_dims: [64, 128, 256]}
  # milder distractor noise (SNR 5..20 dB rather than -5..15): with a few minutes of training the full level
  # drowns the level-difference cue before the policy has learned it
  spatial_noise: {level_range: [5.0, 20.0]}
  background_noise: {level_range: [5.0, 20.0]}
# 20 epochs is the matrix's recipe (its results over seeds: docs/results.md); the demo overrides it with 9 epochs
# to stay within its six minutes
training: {batch_size: 32, epochs: 20, lr: 1.0e-3, warmup_steps: 20, precision: auto}
