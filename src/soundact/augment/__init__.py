"""Training-time augmentations of the observation windows (audio waveforms and frames)."""
