"""What :meth:`EpisodeStore.verify` checks: that a dataset on disk says what ``docs/dataset-format.md`` promises.

zarr reads whatever bytes are there: a deleted chunk as its fill value, a byte-swapped array as other numbers, a
wrong ``audio_rate`` as a stream three times too slow. Training would then fit the normaliser to nonsense or cut
silent windows without a word, so before a long job trusts a store every rule is checked, and a broken one is a
:class:`DatasetError` naming the store, the array, the episode and the index.

The rules, in the order they are checked:
1. metadata: ``control_rate`` in (0, 1000] Hz, ``audio_rate`` a whole number in [1000, 768000] Hz.
2. chunks: every chunk file the committed episodes need exists and (``decode``) decodes to its full shape.
3. audio (``decode``): finite, at a float scale (peak at most :data:`AUDIO_PEAK_LIMIT`), and, unless the caller
   says a silent stream is fine, not all zeros in any episode.
4. per episode: timestamps finite and strictly increasing, spaced about ``1 / control_rate`` apart (median within
   :data:`RATE_TOLERANCE`; episodes of :data:`MIN_RATE_STEPS` steps or more); ``audio_index`` inside the episode's
   own audio and non-decreasing, advancing about ``audio_rate / control_rate`` samples a step; states and actions
   finite and within :data:`VALUE_LIMIT`; and, in a store from before every chunk was written, a state that is not
   exactly zero throughout (what a lost chunk reads as there; where every chunk is written, a lost one is caught
   as missing).

5. checksums (``decode``): each episode's arrays against the digests written when it was appended
   (:mod:`soundact.data.checksums`): swapped chunks, a lost chunk read as zeros, edits that keep every value
   plausible. Stores written before the digests existed have none to compare.

Shifted episode boundaries show as timestamps that jump back; a changed rate as steps of the wrong length; a
byte-order flip as values out of range; whatever keeps every rule, as a checksum that no longer matches.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import DatasetError
from . import checksums
from .layout import AUDIO_ARRAY, REQUIRED_META, STEP_ARRAYS, chunks_over

if TYPE_CHECKING:
    from .store import EpisodeStore

VALUE_LIMIT = 1e6  # |state|, |action|: metres, radians, gripper widths; a million of any unit is damage
AUDIO_PEAK_LIMIT = 100.0  # float audio is at full scale 1; int16 samples stored unscaled read up to 32767
RATE_TOLERANCE = 0.25  # the median step may differ by this fraction from what the rates say (jitter, drift)
MIN_RATE_STEPS = 10  # shorter episodes are not judged on their rate: one dropped frame moves a short median
CONTROL_RATE_RANGE = (0.0, 1000.0)
AUDIO_RATE_RANGE = (1000, 768000)


def verify_store(store: EpisodeStore, *, decode: bool = True, silent_audio: bool = False) -> None:
    meta = store.meta  # also checked on open; the attributes may have been edited since
    check_rates(store.path, meta["control_rate"], meta["audio_rate"], DatasetError)
    if not store.num_episodes:
        return
    _check_chunks(store, decode, silent_audio, DatasetError)
    _check_steps(store, DatasetError)
    if decode:
        _check_checksums(store, DatasetError)


def check_meta_rates(p: object, meta: dict) -> None:
    """A store's meta gives both rates, as positive numbers, the audio rate in whole Hz, both in range."""
    for key in REQUIRED_META:
        if key not in meta:
            raise DatasetError(f"{p}: meta needs {key!r} (required: {', '.join(REQUIRED_META)})")
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise DatasetError(f"{p}: meta[{key!r}] must be a positive number, got {v!r}")
    if float(meta["audio_rate"]) != int(meta["audio_rate"]):
        raise DatasetError(f"{p}: meta['audio_rate'] must be a whole number of Hz, got {meta['audio_rate']!r}")
    check_rates(p, meta["control_rate"], meta["audio_rate"], DatasetError)


def check_rates(where: object, control_rate: float, audio_rate: float, error: type[Exception]) -> None:
    """The rates in a store's meta, against :data:`CONTROL_RATE_RANGE` and :data:`AUDIO_RATE_RANGE`."""
    lo, hi = CONTROL_RATE_RANGE
    if not lo < control_rate <= hi:
        raise error(f"{where}: meta['control_rate'] is {control_rate!r} Hz, expected in ({lo:g}, {hi:g}]")
    lo_a, hi_a = AUDIO_RATE_RANGE
    if not lo_a <= audio_rate <= hi_a:
        raise error(f"{where}: meta['audio_rate'] is {audio_rate!r} Hz, expected {lo_a}..{hi_a}")


def _check_chunks(store: EpisodeStore, decode: bool, silent_audio: bool, error: type[Exception]) -> None:
    strict = store.every_chunk_written
    heard = np.zeros(store.num_episodes, dtype=bool)
    audio_ends = store.audio_episode_ends
    meta = store.group["meta"]
    todo: list[tuple[str, Any, int, str]] = [
        (f"meta/{n}", meta[n], store.num_episodes, "episodes") for n in ("episode_ends", "audio_episode_ends")
    ]
    todo += [(f"data/{n}", store.array(n), store.num_steps, "steps") for n in STEP_ARRAYS]
    todo.append(("data/audio", store.array(AUDIO_ARRAY), store.num_audio_samples, "audio"))
    for name, arr, extent, axis in todo:
        for index, coords, (lo, hi) in chunks_over(arr, extent, axis):
            key = arr.metadata.encode_chunk_key(coords)
            file = store.path / arr.path / key
            where = store.episodes_at(axis, lo, hi) if axis != "episodes" else f"episode ends {lo}-{hi - 1}"
            unit = {"steps": "rows", "audio": "samples", "episodes": "entries"}[axis]
            if not file.is_file() and (strict or name in ("data/image", "data/audio")):
                raise error(
                    f"{store.path}: {name}: chunk file {arr.path}/{key} ({unit} {lo}-{hi - 1}, {where}) is missing; "
                    f"zarr would read it as {arr.fill_value} everywhere. Restore it or re-record those episodes"
                )
            if not decode:
                continue
            try:
                block = np.asarray(arr[index])
            except Exception as exc:  # noqa: BLE001 - codec errors of every kind
                raise error(
                    f"{store.path}: {name}: chunk file {arr.path}/{key} ({unit} {lo}-{hi - 1}, {where}) cannot be "
                    f"decoded (truncated or corrupt): {type(exc).__name__}: {exc}"
                ) from None
            if axis == "audio":
                _check_audio_block(store, block, lo, error)
                loud = np.flatnonzero(np.any(block != 0, axis=0)) + lo
                if loud.size:
                    heard[np.unique(np.searchsorted(audio_ends, loud, side="right"))] = True
    if decode and not silent_audio and not heard.all():
        bad = np.flatnonzero(~heard).tolist()
        shown = ", ".join(map(str, bad[:10])) + (" ..." if len(bad) > 10 else "")
        which = f"{'episode' if len(bad) == 1 else 'episodes'} {shown}"
        raise error(
            f"{store.path}: data/audio is all zeros (or empty) in {len(bad)} of {store.num_episodes} episodes "
            f"({which}): microphones never record exact digital silence for a whole episode, so the audio was lost "
            "or never written. Re-record those episodes (or train a policy without audio)"
        )


def _check_checksums(store: EpisodeStore, error: type[Exception]) -> None:
    """Every episode's arrays against the digests written with it (rule 5): what no value rule can see. The
    low-dim arrays are read whole once (a chunk holds many episodes); images and audio episode by episode."""
    low_dim = {n: store.read_steps(n, 0, store.num_steps) for n in STEP_ARRAYS if n != "image"}
    for e in range(store.num_episodes):
        want = store.episode_checksums(e)
        if want is None:
            continue
        lo, hi = store.episode_bounds(e)
        a_lo, a_hi = store.audio_bounds(e)
        for name in [*STEP_ARRAYS, AUDIO_ARRAY]:
            if name not in want:
                continue
            if name in low_dim:
                values = low_dim[name][lo:hi]
            else:
                values = store.read_audio(a_lo, a_hi) if name == AUDIO_ARRAY else store.read_steps(name, lo, hi)
            if checksums.digest(values) != want[name]:
                span = f"samples {a_lo}-{a_hi - 1}" if name == AUDIO_ARRAY else f"steps {lo}-{hi - 1}"
                raise error(
                    f"{store.path}: data/{name}: episode {e} ({span}) does not match the checksum written with it: "
                    "its bytes changed after it was appended (chunks swapped, edited, lost or damaged). Restore "
                    "the store from a copy or re-record the episode"
                )


def _first_bad(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _check_audio_block(store: EpisodeStore, block: np.ndarray, lo: int, error: type[Exception]) -> None:
    bad = ~np.isfinite(block)
    if bad.any():
        ch, i = _first_bad(bad)
        raise error(f"{store.path}: data/audio: {int(bad.sum())} non-finite samples from channel {ch}, sample "
                    f"{lo + i} ({store.episodes_at('audio', lo + i, lo + i + 1)}): {float(block[ch, i])}")
    peak = float(np.abs(block).max()) if block.size else 0.0
    if peak > AUDIO_PEAK_LIMIT:
        ch, i = _first_bad(np.abs(block) == peak)
        raise error(
            f"{store.path}: data/audio: sample {lo + i} of channel {ch} "
            f"({store.episodes_at('audio', lo + i, lo + i + 1)}) is {block[ch, i]:.4g}; float audio is at full "
            f"scale 1 (at most {AUDIO_PEAK_LIMIT:g} allowed): rescale it (int16 samples: divide by 32768) or "
            "re-record"
        )


def _check_steps(store: EpisodeStore, error: type[Exception]) -> None:
    n = store.num_steps
    ts = store.read_steps("timestamp", 0, n)
    ai = store.read_steps("audio_index", 0, n)
    values = {name: store.read_steps(name, 0, n) for name in ("state", "action")}
    step_s, per_step = 1.0 / store.control_rate, store.audio_rate / store.control_rate
    for name, x in values.items():
        bad = ~np.isfinite(x) | (np.abs(x) > VALUE_LIMIT)
        if bad.any():
            row, col = _first_bad(bad)
            raise error(
                f"{store.path}: data/{name}[{row}, {col}] ({store.episodes_at('steps', row, row + 1)}, step "
                f"{row - _episode_start(store, row)}) is {float(x[row, col]):.6g}: expected finite and within "
                f"+-{VALUE_LIMIT:g} ({int(bad.sum())} such values in data/{name})"
            )
    for e in range(store.num_episodes):
        s0, s1 = store.episode_bounds(e)
        a0, a1 = store.audio_bounds(e)
        where = f"{store.path}: episode {e} (rows {s0}-{s1 - 1})"
        t, idx = ts[s0:s1], ai[s0:s1]
        if not np.isfinite(t).all():
            raise error(f"{where}: data/timestamp is not finite at step {int(np.flatnonzero(~np.isfinite(t))[0])}")
        if len(t) > 1 and not (np.diff(t) > 0).all():
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise error(
                f"{where}: data/timestamp goes from {t[k]:.6g} s at step {k} to {t[k + 1]:.6g} s at step {k + 1}; "
                "timestamps increase within an episode (episode boundaries shifted, or chunks swapped?)"
            )
        if (idx < a0).any() or (idx > a1).any():
            k = int(np.flatnonzero((idx < a0) | (idx > a1))[0])
            raise error(
                f"{where}: data/audio_index at step {k} is {int(idx[k])}, outside the episode's own audio "
                f"[{a0}, {a1}] (meta/audio_episode_ends); its windows would be silence or another episode's sound"
            )
        if len(idx) > 1 and (np.diff(idx) < 0).any():
            k = int(np.flatnonzero(np.diff(idx) < 0)[0])
            raise error(f"{where}: data/audio_index decreases from {int(idx[k])} at step {k} to {int(idx[k + 1])}")
        if len(t) >= MIN_RATE_STEPS:
            _check_rate(where, "data/timestamp", "s", float(np.median(np.diff(t))), step_s,
                        f"1 / meta['control_rate'] = {step_s:.4g}", error)
            # steps whose index is clipped to the episode's audio (a recording shorter than the episode) say
            # nothing about the rate
            inner = np.diff(idx)[(idx[:-1] > a0) & (idx[1:] < a1)]
            if len(inner) >= MIN_RATE_STEPS - 1:
                _check_rate(where, "data/audio_index", "samples", float(np.median(inner)), per_step,
                            f"meta['audio_rate'] / meta['control_rate'] = {per_step:.6g}", error)
        if not store.every_chunk_written and not values["state"][s0:s1].any():
            raise error(
                f"{where}: data/state is exactly 0 throughout, what a lost chunk reads as; restore the dataset's "
                "chunks (and its every_chunk_written attribute) or re-record the episode"
            )


def _check_rate(where: str, name: str, unit: str, got: float, want: float, why: str,
                error: type[Exception]) -> None:
    if not abs(got - want) <= RATE_TOLERANCE * want:
        raise error(
            f"{where}: {name} advances by {got:.6g} {unit} a step (median), expected about {why}; "
            "is a rate in the store's meta wrong?"
        )


def _episode_start(store: EpisodeStore, row: int) -> int:
    ends = store.episode_ends
    e = int(np.searchsorted(ends, row, side="right"))
    return int(ends[e - 1]) if e else 0
