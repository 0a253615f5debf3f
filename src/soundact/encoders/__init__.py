"""Encoders turn one modality's observation window into tokens of the policy's width."""
