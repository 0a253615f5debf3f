"""Vision encoders: one token per observed frame."""
