"""Running a trained policy step by step: observation queues, a streaming audio buffer, action queues.

The same runner drives the simulator evaluation and a real robot.
"""
