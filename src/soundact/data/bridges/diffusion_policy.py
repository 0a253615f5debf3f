"""Export to Diffusion Policy's zarr replay buffer (``diffusion_policy.common.replay_buffer.ReplayBuffer``).

Diffusion Policy reads zarr *v2* (its environment pins zarr 2.x), so this writes ``zarr_format=2`` through zarr 3's
library, compressed with Blosc-LZ4 as Diffusion Policy's own buffers are::

    out.zarr/
      data/img        uint8   [N, H, W, 3]   (the key is configurable: ManiWAV / UMI use camera0_rgb)
      data/state      float32 [N, D]
      data/action     float32 [N, A]
      data/timestamp  float64 [N]
      data/mic_0 ...  float32 [N, K]         one array per audio channel, K samples per step (see below)
      meta/episode_ends int64 [E]            cumulative step count at each episode's end (no compressor)

``ReplayBuffer`` requires every ``data/`` array to have one row per step, so the continuous audio stream cannot go
there as it is. ManiWAV's layout is used instead (``umi_maniwav_dataset.py`` and ``common/sampler.py``): one array per
microphone, ``mic_<c>``, whose row t holds the audio of step t, and a window of h steps is the h rows ending at t
flattened. Row t here is the K = audio_rate / control_rate samples that end at ``audio_index[t]`` (what step t has
heard), zeros before the episode's first sample; with the stored rates in a whole ratio and the usual regular
``audio_index`` the rows tile the stream exactly. The store's meta, the audio layout and the episodes' info go in the
root group's attributes under ``soundact``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ...staging import recover
from ..store import EpisodeStore
from . import BridgeError, staged_folder

log = logging.getLogger(__name__)

_IMAGE_CHUNK_BYTES = 1 << 20
_LOWDIM_CHUNK = 4096


def _compressor():
    import numcodecs

    return numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)


def audio_blocks(audio: np.ndarray, audio_index: np.ndarray, k: int) -> np.ndarray:
    """[C, T, k]: for each step t and channel c the k samples ``audio[c, audio_index[t] - k : audio_index[t]]``,
    zeros where that reaches before the episode's first sample."""
    c, _ = audio.shape
    padded = np.concatenate([np.zeros((c, k), audio.dtype), audio], axis=1)
    idx = np.asarray(audio_index, dtype=np.int64)[:, None] + np.arange(k)[None, :]  # in padded coordinates
    return padded[:, idx]


def export_diffusion_policy(
    store: EpisodeStore | str | Path,
    out: str | Path,
    *,
    image_key: str = "img",
    state_key: str = "state",
    action_key: str = "action",
    audio_prefix: str = "mic_",
    samples_per_step: int | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the store as a Diffusion Policy replay buffer (zarr v2 folder) at ``out``; returns ``out``.

    ``samples_per_step`` (K) defaults to audio_rate / control_rate rounded; ``audio_prefix`` names the per-channel
    audio arrays (``mic_0``, ``mic_1``, ...). Written to a temporary folder beside ``out`` and renamed at the end.
    """
    import zarr

    if not isinstance(store, EpisodeStore):
        store = EpisodeStore.open(store)
    out = Path(out)
    if not store.num_episodes:
        raise BridgeError(f"{store.path}: the store has no episodes to export")
    channels = store.audio_channels
    assert channels is not None  # a store with episodes knows its shapes
    keys = [image_key, state_key, action_key, "timestamp"] + [f"{audio_prefix}{c}" for c in range(channels)]
    if len(set(keys)) != len(keys) or not all(keys) or any("/" in k for k in keys):
        raise BridgeError(f"array names must be distinct, non-empty and without '/': got {keys}")
    samples_per_step = _samples_per_step(store, samples_per_step)
    recover(out)  # a replacement killed half-way put back first, so the checks below see what the user has
    if out.exists() and not overwrite:
        raise BridgeError(f"{out}: already exists (pass overwrite=True / --overwrite to replace it)")
    if out.exists() and not ((out / ".zgroup").is_file() and (out / "meta" / "episode_ends").exists()):
        raise BridgeError(f"{out}: exists and is not a replay buffer (no .zgroup and meta/episode_ends); refusing to replace it")
    store.verify(decode=False)  # a missing chunk would read as black frames or silence
    k = samples_per_step
    with staged_folder(out) as tmp:
        root = zarr.open_group(str(tmp), mode="w", zarr_format=2)
        data, meta = root.create_group("data"), root.create_group("meta")
        specs = _array_specs(store, image_key, state_key, action_key, audio_prefix, k)
        arrays = {name: data.create_array(name, shape=shape, chunks=chunks, dtype=dtype, compressors=_compressor())
                  for name, (shape, chunks, dtype) in specs.items()}
        ends = []
        n = 0
        for e in range(store.num_episodes):
            ep = store.episode(e)
            t = len(ep)
            blocks = audio_blocks(ep.audio, ep.audio_index, k)
            values = {image_key: ep.image, state_key: ep.state, action_key: ep.action, "timestamp": ep.timestamp}
            values.update({f"{audio_prefix}{c}": blocks[c] for c in range(channels)})
            for name, arr in arrays.items():
                arr.resize((n + t,) + tuple(arr.shape[1:]))
                arr[n : n + t] = values[name]
            n += t
            ends.append(n)
        meta.create_array("episode_ends", data=np.asarray(ends, dtype=np.int64), chunks=(max(len(ends), 1),),
                          compressors=None)
        root.attrs["soundact"] = _soundact_attrs(store, image_key, state_key, action_key, audio_prefix, k)
    return out


def _soundact_attrs(store: EpisodeStore, image_key: str, state_key: str, action_key: str, audio_prefix: str,
                    k: int) -> dict:
    """The root's ``soundact`` attribute: what the replay buffer cannot say itself (meta, infos, the audio layout)."""
    return {
        "meta": store.meta,
        "episode_info": [store.episode_info(i) for i in range(store.num_episodes)],
        "keys": {"image": image_key, "state": state_key, "action": action_key},
        "audio": {
            "layout": "maniwav: one [N, K] array per channel; row t = the K samples ending at audio_index[t]",
            "keys": [f"{audio_prefix}{c}" for c in range(store.audio_channels or 0)],
            "sample_rate": store.audio_rate, "samples_per_step": k,
        },
    }


def _samples_per_step(store: EpisodeStore, given: int | None) -> int:
    """K, the samples of each step's mic row: ``given``, or the rates' ratio rounded (with a warning if not whole)."""
    ratio = store.audio_rate / store.control_rate
    if given is None:
        given = int(round(ratio))
        if abs(ratio - given) > 1e-9:
            log.warning("audio rate %d Hz / control rate %s Hz is not whole: mic rows of %d samples overlap or skip a "
                        "sample now and then", store.audio_rate, store.control_rate, given)
    if isinstance(given, bool) or not isinstance(given, int) or given < 1:
        raise BridgeError(f"samples_per_step must be a positive int, got {given!r}")
    return given


def _array_specs(store: EpisodeStore, image_key: str, state_key: str, action_key: str, audio_prefix: str,
                 k: int) -> dict[str, tuple[tuple[int, ...], tuple[int, ...], str]]:
    """(empty shape, chunks, dtype) of every array of the replay buffer's data group."""
    sd, ad = store.state_dim, store.action_dim
    assert store.image_shape is not None and store.audio_channels is not None and sd is not None and ad is not None
    h, w = store.image_shape  # (a store with episodes knows its shapes)
    frames = max(1, _IMAGE_CHUNK_BYTES // (h * w * 3))
    specs: dict[str, tuple[tuple[int, ...], tuple[int, ...], str]] = {
        image_key: ((0, h, w, 3), (frames, h, w, 3), "uint8"),
        state_key: ((0, sd), (_LOWDIM_CHUNK, sd), "float32"),
        action_key: ((0, ad), (_LOWDIM_CHUNK, ad), "float32"),
        "timestamp": ((0,), (_LOWDIM_CHUNK,), "float64"),
    }
    mic_chunk = max(1, _IMAGE_CHUNK_BYTES // (4 * k))
    for c in range(store.audio_channels):
        specs[f"{audio_prefix}{c}"] = ((0, k), (mic_chunk, k), "float32")
    return specs
