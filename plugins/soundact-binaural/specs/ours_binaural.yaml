# SoundAct "ours" (specs/ours.yaml) with one change: the audio encoder hears interaural level and phase
# differences (the soundact-binaural plugin's `binaural_cues`) instead of the 2-channel STFT magnitude.
# Everything else is the paper's configuration; a test checks that nothing else differs.
# CPU scale: soundact spec validate plugins/soundact-binaural/specs/ours_binaural.yaml --profile specs/profiles/cpu.yaml
name: ours_binaural
description: Stereo audio-visual with binaural cues (ILD, IPD) instead of STFT magnitude
width: 768
observation: {n_obs_steps: 2, image_size: 224, audio_rate: 16000, audio_seconds: 2.0}
action: {horizon: 16, n_action_steps: 8}
audio_encoder:
  name: binaural_cues
  params: {stft: {n_fft: 512, win_length: 400, hop_length: 160}, ild_clip_db: 20.0}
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
