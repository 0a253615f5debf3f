"""Source signals: every distractor kind, the clock's on/off pattern, and WAV folders (ESC-50 layout or plain)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.io import wavfile

import soundact.sim as sim
from soundact.audio import AudioFileError
from soundact.sim import sounds
from soundact.sim.scenarios import scenario_set

FS = 48_000
N = FS * 2


@pytest.mark.parametrize("kind", sounds.DISTRACTOR_KINDS)
def test_each_distractor_kind_is_deterministic_finite_and_normalised(kind):
    a = sounds.synthesise(kind, N, FS, np.random.default_rng(1))
    b = sounds.synthesise(kind, N, FS, np.random.default_rng(1))
    c = sounds.synthesise(kind, N, FS, np.random.default_rng(2))
    assert a.dtype == np.float32 and a.shape == (N,)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(np.isfinite(a)) and np.sqrt(np.mean(a.astype(np.float64) ** 2)) == pytest.approx(sounds.REFERENCE_RMS, rel=1e-3)


def test_distractor_kinds_sound_different():
    # crude timbre fingerprints: spectral centroid and how bursty the envelope is
    def centroid(x):
        p = np.abs(np.fft.rfft(x)) ** 2
        return float((np.fft.rfftfreq(len(x), 1 / FS) * p).sum() / p.sum())

    c = {k: centroid(sounds.synthesise(k, N, FS, np.random.default_rng(0))) for k in sounds.DISTRACTOR_KINDS}
    assert c["music"] < 1500 and c["conversation"] < 2000  # low, harmonic material
    assert c["alarm"] > 1500 and c["beep"] > 2000 and c["keyboard"] > 2000


def test_unknown_kind_is_rejected_by_name():
    with pytest.raises(ValueError, match="unknown distractor kind 'drums'; expected one of music"):
        sounds.synthesise("drums", N, FS, np.random.default_rng(0))


def test_clock_beeps_on_and_off_in_groups():
    c = sounds.ClockSound(freq=3000.0, beeps=4, beep_s=0.07, period_s=0.9, phase_s=0.0)
    x = c.render(FS)  # one second
    env = np.sqrt(np.convolve(x.astype(np.float64) ** 2, np.ones(96) / 96, "same"))  # 2 ms RMS
    on = env > 0.5 * env.max()
    onsets = np.flatnonzero(np.diff(on.astype(int)) == 1)
    assert len(onsets) >= 4  # four beeps in the first group (plus the start of the next)
    assert np.all(np.diff(onsets[:4]) == pytest.approx(0.14 * FS, abs=0.005 * FS))
    assert not on[int(0.60 * FS) : int(0.88 * FS)].any()  # the pause after the group
    spec = np.abs(np.fft.rfft(x))
    assert abs(np.fft.rfftfreq(len(x), 1 / FS)[np.argmax(spec)] - 3000.0) < 5


def _write(path, rate, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    wavfile.write(path, rate, data)


def test_esc50_folder_is_read_resampled_and_chosen_by_category(tmp_path):
    root = tmp_path / "ESC-50"
    t = np.arange(44_100) / 44_100
    _write(root / "audio" / "1-100-A-38.wav", 44_100, (0.3 * np.sin(2 * np.pi * 440 * t) * 32767).astype(np.int16))
    _write(root / "audio" / "1-200-A-0.wav", 44_100, (0.3 * np.sin(2 * np.pi * 880 * t) * 32767).astype(np.int16))
    (root / "meta").mkdir()
    (root / "meta" / "esc50.csv").write_text(
        "filename,fold,target,category,esc10,src_file,take\n"
        "1-100-A-38.wav,1,38,clock_alarm,False,100,A\n1-200-A-0.wav,1,0,dog,True,200,A\n"
    )
    lib = sounds.WavLibrary(root)
    assert [p.name for p in lib.candidates("alarm")] == ["1-100-A-38.wav"]  # its ESC-50 category
    assert len(lib.candidates("music")) == 2  # no category stands for music: any clip
    x = lib.load(lib.files[0])
    assert len(x) == FS  # one second at 44.1 kHz -> 48 000 samples, not played fast
    spec = np.abs(np.fft.rfft(x))
    assert abs(np.fft.rfftfreq(len(x), 1 / FS)[np.argmax(spec)] - 440.0) < 2
    clip = lib.clip("alarm", 3 * FS, np.random.default_rng(0))
    assert clip.shape == (3 * FS,) and np.isfinite(clip).all()


def test_env_uses_a_plain_wav_folder_for_distractors(tmp_path):
    rng = np.random.default_rng(0)
    _write(tmp_path / "noise.wav", 48_000, (rng.standard_normal((FS, 2)) * 0.1).astype(np.float32))  # stereo float
    s = scenario_set("unseen_distractors")[0]
    with_wav = sim.RingOffEnv(render_image=False, distractor_dir=str(tmp_path))
    synth = sim.RingOffEnv(render_image=False)
    a, _ = with_wav.reset(seed=s.seed, options={"scenario": s})
    b, _ = synth.reset(seed=s.seed, options={"scenario": s})
    assert not np.array_equal(a["audio"], b["audio"])


def test_bad_wav_folders_and_files_fail_with_the_reason(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        sounds.WavLibrary(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no .wav files"):
        sounds.WavLibrary(tmp_path / "empty")
    bad = tmp_path / "bad" / "broken.wav"
    bad.parent.mkdir()
    bad.write_bytes(b"RIFF....WAVEjunk")
    lib = sounds.WavLibrary(bad.parent)
    with pytest.raises(ValueError, match=r"broken\.wav: not a WAV or FLAC file that can be read") as info:
        lib.load(lib.files[0])
    assert isinstance(info.value, AudioFileError)  # the one error type of soundact.audio, as the noise folders
    _write(tmp_path / "silent" / "zero.wav", 16_000, np.zeros(1600, np.int16))
    with pytest.raises(AudioFileError, match="zero.wav: is silent"):
        sounds.read_wav(tmp_path / "silent" / "zero.wav")
    (tmp_path / "csv" / "audio").mkdir(parents=True)
    _write(tmp_path / "csv" / "audio" / "a.wav", 16_000, (np.ones(1600) * 1000).astype(np.int16))
    (tmp_path / "csv" / "meta").mkdir()
    (tmp_path / "csv" / "meta" / "esc50.csv").write_text("name,label\na.wav,dog\n")
    with pytest.raises(ValueError, match="expected ESC-50 columns 'filename' and 'category'"):
        sounds.WavLibrary(tmp_path / "csv")
