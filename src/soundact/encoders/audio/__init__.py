"""Audio encoders: a spectrogram front-end (part of the model, computed on its device for the whole batch)
followed by a ResNet-18 backbone and an MLP to the fusion width. One file per representation."""
