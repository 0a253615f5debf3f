"""Fusions turn the modality tokens into one conditioning vector."""
