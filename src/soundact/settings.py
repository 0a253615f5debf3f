"""The paper's four evaluation settings, by name.

A constants module with no imports, so that the command line (``soundact --help``, argument choices) and the
simulator share one list without the command line loading torch or MuJoCo.
"""

SETTINGS = ("in_distribution", "unseen_distractors", "clutter_decoy", "random_init")
