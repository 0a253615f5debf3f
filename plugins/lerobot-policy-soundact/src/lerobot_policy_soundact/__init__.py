"""soundact policies inside LeRobot: ``lerobot-train --policy.type soundact`` (``pip install lerobot_policy_soundact``).

LeRobot imports every installed distribution whose name starts with ``lerobot_policy_``
(``lerobot.utils.import_utils.register_third_party_plugins``); importing this package registers
:class:`SoundActConfig` as the draccus choice ``soundact``. LeRobot then finds the policy class and the processor
factory from the config class's module: ``modeling_soundact.SoundActPolicy`` and
``processor_soundact.make_soundact_pre_post_processors``.

The modules without LeRobot (``spec_mapping``, ``dataset_audio``, ``dataset_frames``, ``audio_windows``, ``batch``)
hold the config <-> spec mapping and the audio layout; they import where LeRobot is absent (soundact's own test
suite), and then nothing is registered.
"""

from __future__ import annotations

import importlib.util

__version__ = "0.1.0"

try:
    _HAVE_LEROBOT = importlib.util.find_spec("lerobot") is not None
except (ImportError, ValueError):  # a finder that refuses it, or a module entry set to None
    _HAVE_LEROBOT = False
if _HAVE_LEROBOT:
    from .configuration_soundact import SoundActConfig  # noqa: F401  (registers --policy.type soundact)
