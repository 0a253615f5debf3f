"""soundact: audio-visual manipulation policies that hear in stereo (the SoundAct reference implementation).

Data flows one way: recording -> dataset -> observation windows -> encoders -> fusion -> head -> actions.
Each component kind has a folder (``encoders/audio``, ``encoders/vision``, ``fusion``, ``heads``, ``augment``)
and a registry (:mod:`soundact.registry`); policies are specs (:mod:`soundact.specs`).
Every error soundact raises on purpose is a :class:`SoundactError`.
"""

from .errors import SoundactError

__all__ = ["SoundactError", "__version__"]
__version__ = "0.1.0"
