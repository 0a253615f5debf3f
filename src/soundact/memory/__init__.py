"""Audio memories: components that carry what was heard from one control step to the next.

The paper's policy hears only its audio window; a sound that stopped before the target came into view is lost.
A memory (a component kind of its own, registered through the ``soundact.memories`` entry points like every other
kind) keeps it: ``bearing_latch`` (classical: a latched direction estimate, in the world frame with the arm's own
motion) and ``gru`` (learned). A spec without a ``memory`` (or with ``memory: {name: none}``) is today's policy,
unchanged. See :mod:`.base` for the interface and docs/memory.md for how they are trained and evaluated.
"""
