"""Test settings for the plugin; helpers live in binaural_helpers.py."""

import os

import torch

# the machine the tests run on is shared; one thread keeps them predictable
torch.set_num_threads(int(os.environ.get("SOUNDACT_TEST_THREADS", "1")))
