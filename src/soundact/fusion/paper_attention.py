"""The paper's fusion layout (after ManiWAV): one wide token per modality, one post-norm Transformer layer.

Each modality's tokens are joined into one vector. Where that vector is already ``2 * width`` wide (vision: the two
frames' [CLS] tokens side by side) it is used as it is; otherwise (audio: one ``width`` token) a linear layer maps
it to ``2 * width``. A post-norm Transformer encoder layer (``depth`` of them) attends over these modality tokens,
and their outputs, joined (``n_modalities_present * 2 * width``: 4 x width for audio + vision), are projected to
``width``. No position or modality embeddings: the order of the joined outputs already tells the modalities apart.

With one modality (vision-only, audio-only) the layer sees a single token. Self-attention over one token is a
learned linear map of it, so the layer becomes a residual feed-forward block, and the output projection is
``2 * width -> width``. That keeps these rows "ours without one encoder" rather than a different architecture.

The fusion has to know which tokens belong to which modality before it makes any parameter (the projection's
input width depends on it), so it sets ``wants_modality_ids`` and the policy builds it with ``modality_ids``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import Fusion
from .params import PaperAttentionParams


class PaperAttentionFusion(Fusion):
    """The paper's layout (the Table I specs): one 2 x width token per modality (vision: the frames' [CLS] joined; audio: projected), one post-norm layer, outputs joined -> width; `attention` (ours_tokens.yaml) keeps the per-token layout."""  # noqa: E501 (one line: `soundact components` shows a docstring's first line)

    Params = PaperAttentionParams
    wants_modality_ids = True

    def __init__(self, params: PaperAttentionParams, *, modality_ids: Sequence[int] | None = None, **context):
        super().__init__(params, **context)
        if modality_ids is None:
            raise ValueError("fusion paper_attention must be built with modality_ids (the modality of each token)")
        ids = [int(i) for i in modality_ids]
        if len(ids) != self.n_tokens or not ids:
            raise ValueError(f"fusion paper_attention: modality_ids has {len(ids)} entries, n_tokens is {self.n_tokens}")
        token = 2 * self.width
        if token % params.heads:
            raise ValueError(f"fusion.params.heads ({params.heads}) must divide 2 x the policy width ({token})")
        # modalities in the order they first appear (the policy: vision, then audio)
        self.groups = list(dict.fromkeys(ids))
        self._index = [[i for i, m in enumerate(ids) if m == g] for g in self.groups]
        self.project = nn.ModuleList(
            nn.Identity() if len(idx) * self.width == token else nn.Linear(len(idx) * self.width, token)
            for idx in self._index
        )
        layer = nn.TransformerEncoderLayer(
            d_model=token, nhead=params.heads, dim_feedforward=params.ff_mult * token, dropout=params.dropout,
            activation=params.activation, batch_first=True, norm_first=False,
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers=params.depth, enable_nested_tensor=False)
        self.out = nn.Linear(len(self.groups) * token, self.width)

    def forward(self, tokens, modality_ids):
        b = tokens.shape[0]
        x = torch.stack([proj(tokens[:, idx].reshape(b, -1)) for proj, idx in zip(self.project, self._index)], dim=1)
        return self.out(self.encoder(x).flatten(1))
