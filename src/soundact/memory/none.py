"""``none``: no memory; the policy is exactly the one without a ``memory`` slot (same parameters, same outputs)."""

from __future__ import annotations

from .params import NoMemoryParams


class NoMemory:
    """No memory: the policy hears only its audio window, as the paper's."""

    Params = NoMemoryParams
    n_tokens = 0

    def __init__(self, params: NoMemoryParams, **context):
        self.params = params
