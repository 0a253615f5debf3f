"""Training-time augmentations of the observation windows (audio waveforms and frames).

- :mod:`.spatial_noise`: a distractor clip at a random left/right balance (the paper's Eq. 1 and variants)
- :mod:`.background_noise`: the same clip on every channel (ManiWAV's baseline)
- :mod:`.noise_sources`: where the clips come from (a WAV folder such as ESC-50, or synthesised)
- :mod:`.random_crop`, :mod:`.color_jitter`: the image augmentations

Modules are imported on demand (through the registry), so importing this package costs nothing.
"""
