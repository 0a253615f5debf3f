"""Running a trained policy step by step: observation queues, a streaming audio buffer, action queues.

The same runner drives the simulator evaluation and a real robot; :class:`AsyncPolicyRunner` predicts the next
chunk in the background so a robot's control loop does not stall.
"""

from .async_runner import AsyncPolicyRunner
from .audio_buffer import StereoRingBuffer
from .errors import AudioInputError, ObservationError, UnsafeActionError
from .runner import ChunkRecord, PolicyRunner, RunnerStats

__all__ = ["AsyncPolicyRunner", "AudioInputError", "ChunkRecord", "ObservationError", "PolicyRunner",
           "RunnerStats", "StereoRingBuffer", "UnsafeActionError"]
