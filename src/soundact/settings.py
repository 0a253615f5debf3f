"""The evaluation settings, by name: the paper's four, and the memory settings beyond it.

A constants module with no imports, so that the command line (``soundact --help``, argument choices) and the
simulator share one list without the command line loading torch or MuJoCo.

The memory settings test what the paper names as its limit, a sound that stops: the clock falls silent (or only
beeps once) and the arm is held still until the silence is longer than any audio window a policy keeps
(:data:`HOLD_SILENCE_S`), so a policy that hears only its window has nothing left to hear when it may move.
"""

SETTINGS = ("in_distribution", "unseen_distractors", "clutter_decoy", "random_init")
MEMORY_SETTINGS = ("sound_stops_0.5s", "sound_stops_1s", "sound_stops_2s", "single_beep", "stops_with_distractor")
ALL_SETTINGS = SETTINGS + MEMORY_SETTINGS

# How long the clock has been silent when the arm is released in the memory settings, seconds: longer than the
# paper's 2 s audio window, plus 0.5 s for the room's reverberant tail to fall below the microphones' noise.
HOLD_SILENCE_S = 2.5
