"""Heads turn the conditioning vector into an action trajectory."""
