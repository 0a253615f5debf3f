# The tiny profile: a test-size model that trains a few steps in seconds (the test suite, `soundact demo --quick`).
# It goes on top of the CPU profile (`--profile cpu --profile tiny`): it sizes the components the CPU profile
# leaves (resnet18 rather than clip_vit). Nothing trained with it is meant to be good.
name_suffix: "@tiny"
width: 32
observation: {image_size: 32, audio_seconds: 0.5}
components:
  resnet18: {backbone: {channels: [8, 8, 16, 16]}}
  stft_magnitude: &audio {backbone: {channels: [8, 8, 16, 16]}, mlp_hidden: 32}
  stft_mag_phase: *audio
  log_mel: *audio
  mono: *audio
  attention: &fusion {depth: 1, heads: 2}
  paper_attention: *fusion
  diffusion_unet: {down_dims: [16, 32], n_groups: 4}
  flow_unet: {down_dims: [16, 32], n_groups: 4}
# fp32: the same numbers on every machine (auto could pick bf16 on one CPU and not another)
training: {batch_size: 4, epochs: 1, warmup_steps: 2, checkpoint_every: 2, precision: fp32}
