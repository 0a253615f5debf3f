"""Dataset bridges: soundact store <-> LeRobot v3.0 (parquet, mp4 or PNG frames, WAV side files), -> Diffusion Policy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import synthetic_store
from soundact import SoundactError
from soundact.cli import main
from soundact.data.store import DatasetError, EpisodeStore

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from soundact.data.bridges import BridgeError  # noqa: E402
from soundact.data.bridges.diffusion_policy import export_diffusion_policy  # noqa: E402
from soundact.data.bridges.lerobot import export_lerobot, import_lerobot  # noqa: E402
from soundact.data.bridges.wav import write_wav  # noqa: E402

RATE = 16000


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Episodes of different lengths (so boundaries are tested), random images, audio running past the last step."""
    root = tmp_path_factory.mktemp("bridges")
    s = synthetic_store(root / "noise.zarr", episodes=2, steps=12, image=24, audio_rate=RATE)
    s = EpisodeStore.open(s.path, mode="a")
    rng = np.random.default_rng(5)
    t, per = 7, RATE // 20
    s.append_episode(image=rng.integers(0, 255, (t, 24, 24, 3), dtype=np.uint8),
                     state=rng.standard_normal((t, 4)).astype(np.float32),
                     action=rng.standard_normal((t, 3)).astype(np.float32), timestamp=np.arange(t) / 20.0,
                     audio=0.3 * rng.standard_normal((2, t * per + 123)).astype(np.float32),
                     audio_index=np.arange(t) * per + 17, info={"side": "odd", "seed": 3})
    return EpisodeStore.open(s.path)


@pytest.fixture(scope="module")
def smooth_store(tmp_path_factory):
    """Natural-looking frames (smooth gradients moving over time): what a codec is made for."""
    path = tmp_path_factory.mktemp("smooth") / "smooth.zarr"
    s = EpisodeStore.create(path, {"control_rate": 20.0, "audio_rate": RATE, "state_names": ["x", "y", "z", "g"]})
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:32, 0:48]
    for e in range(2):
        t = 10 + 3 * e
        img = np.stack([np.stack([128 + 90 * np.sin((xx + 2 * k) / 8.0 + c + e) * np.cos((yy - k) / 11.0 + c)
                                  for c in range(3)], axis=-1) for k in range(t)])
        s.append_episode(image=img.astype(np.uint8), state=rng.standard_normal((t, 4)).astype(np.float32),
                         action=rng.standard_normal((t, 3)).astype(np.float32), timestamp=np.arange(t) / 20.0,
                         audio=0.1 * rng.standard_normal((2, t * 800)).astype(np.float32),
                         audio_index=(np.arange(t) + 1) * 800)
    return EpisodeStore.open(path)


def assert_same_except_images(a: EpisodeStore, b: EpisodeStore, audio_atol: float = 0.0) -> None:
    assert b.num_episodes == a.num_episodes
    assert np.array_equal(b.episode_ends, a.episode_ends)
    assert np.array_equal(b.audio_episode_ends, a.audio_episode_ends)
    assert (b.control_rate, b.audio_rate, b.audio_channels) == (a.control_rate, a.audio_rate, a.audio_channels)
    for i in range(a.num_episodes):
        x, y = a.episode(i), b.episode(i)
        assert np.array_equal(y.state, x.state) and np.array_equal(y.action, x.action)
        assert np.array_equal(y.audio_index, x.audio_index)
        np.testing.assert_allclose(y.timestamp, x.timestamp, atol=1e-6)
        if audio_atol:  # int16: what lies beyond full scale is clipped
            np.testing.assert_allclose(y.audio, np.clip(x.audio, -1, 32767 / 32768), atol=audio_atol, rtol=0)
        else:
            assert np.array_equal(y.audio, x.audio)
        assert x.info.items() <= y.info.items()  # the original info, plus where it came from


# -- LeRobot: round trips ------------------------------------------------------------------------------------------
def test_png_frames_round_trip_is_exact(store, tmp_path):
    out = export_lerobot(store, tmp_path / "lr", video=False)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.wrist"]["dtype"] == "image" and info["video_path"] is None
    back = import_lerobot(out, tmp_path / "back.zarr")  # the audio is found through info.json's audio entry
    assert_same_except_images(store, back)
    for i in range(store.num_episodes):
        assert np.array_equal(back.episode(i).image, store.episode(i).image)
    assert back.meta["source"] == store.meta["source"]


def test_mp4_round_trip_is_close_and_in_order(smooth_store, store, tmp_path):
    pytest.importorskip("av")
    out = export_lerobot(smooth_store, tmp_path / "lr")  # defaults: libx264, yuv420p, crf 18
    assert (out / "videos" / "observation.images.wrist" / "chunk-000" / "file-000.mp4").is_file()
    back = import_lerobot(out, tmp_path / "back.zarr")
    assert_same_except_images(smooth_store, back)
    for i in range(smooth_store.num_episodes):
        assert psnr(back.episode(i).image, smooth_store.episode(i).image) > 35.0
    # random frames, near-lossless settings: each frame must come back as itself, not as a neighbour
    out = export_lerobot(store, tmp_path / "lr_noise", pix_fmt="yuv444p", crf=0)
    back = import_lerobot(out, tmp_path / "back_noise.zarr")
    for i in range(store.num_episodes):
        a, b = store.episode(i).image, back.episode(i).image
        assert psnr(b, a) > 45.0
        assert psnr(b[1:], a[:-1]) < 20.0


def test_int16_audio_is_within_one_step(store, tmp_path, caplog):
    with caplog.at_level("WARNING", logger="soundact"):
        out = export_lerobot(store, tmp_path / "lr", video=False, audio_format="int16")
    assert "beyond full scale and are clipped" in caplog.text  # the synthetic tone peaks above 1
    from scipy.io import wavfile

    rate, data = wavfile.read(out / "audio" / "episode_000000.wav")
    assert (rate, data.dtype, data.shape[1]) == (RATE, np.int16, 2)
    assert_same_except_images(store, import_lerobot(out, tmp_path / "back.zarr"), audio_atol=1 / 32768)


def test_export_is_the_v3_layout(store, tmp_path):
    out = export_lerobot(store, tmp_path / "lr", video=False, task="ring off")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20 and isinstance(info["fps"], int)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, store.num_steps, 1)
    assert info["splits"] == {"train": "0:3"}
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert info["features"][key]["shape"] == [1]
    assert info["features"]["observation.state"] == {"dtype": "float32", "shape": [4], "names": None}
    assert info["audio"]["path"] == "audio/episode_{episode_index:06d}.wav" and info["audio"]["sample_rate"] == RATE
    assert "audio" not in info["features"]  # LeRobot would try to make a parquet column of it

    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    assert data.schema.field("observation.state").type == pa.list_(pa.float32(), 4)
    assert data.schema.field("observation.images.wrist").type == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    assert data.column("index").to_pylist() == list(range(store.num_steps))
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    starts = [0, *store.episode_ends[:-1].tolist()]
    assert [r["dataset_from_index"] for r in eps] == starts
    assert [r["dataset_to_index"] for r in eps] == store.episode_ends.tolist()
    assert [r["length"] for r in eps] == np.diff([0, *store.episode_ends]).tolist()
    assert all(r["tasks"] == ["ring off"] for r in eps)
    ep1 = data.filter(pa.compute.equal(data.column("episode_index"), 1))
    assert ep1.column("frame_index").to_pylist() == list(range(12))
    np.testing.assert_allclose(ep1.column("timestamp").to_numpy(), np.arange(12) / 20, atol=1e-6)
    tasks = pq.read_table(out / "meta" / "tasks.parquet")
    assert tasks.column("task").to_pylist() == ["ring off"] and tasks.column("task_index").to_pylist() == [0]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(stats["observation.state"]["max"], store.read_steps("state", 0, store.num_steps).max(0))
    assert np.asarray(stats["observation.images.wrist"]["mean"]).shape == (3, 1, 1)


def test_tasks_parquet_is_indexed_by_task_in_pandas(store, tmp_path):
    pd = pytest.importorskip("pandas")  # LeRobot reads tasks.parquet with pandas and looks tasks up by the index
    out = export_lerobot(store, tmp_path / "lr", video=False, task="ring off")
    tasks = pd.read_parquet(out / "meta" / "tasks.parquet")
    assert tasks.index.name == "task" and tasks.loc["ring off", "task_index"] == 0


def test_video_episodes_point_into_one_file(smooth_store, tmp_path):
    pytest.importorskip("av")
    out = export_lerobot(smooth_store, tmp_path / "lr")
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    key = "videos/observation.images.wrist"
    assert [(r[f"{key}/from_timestamp"], r[f"{key}/to_timestamp"]) for r in eps] == [(0.0, 0.5), (0.5, 0.5 + 13 / 20)]
    info = json.loads((out / "meta" / "info.json").read_text())
    vinfo = info["features"]["observation.images.wrist"]["info"]
    assert (vinfo["video.codec"], vinfo["video.pix_fmt"], vinfo["video.fps"]) == ("h264", "yuv420p", 20)


# -- LeRobot: a dataset as LeRobot writes it ---------------------------------------------------------------------
def _png(img):
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def make_lerobot(root, lengths=(5, 4, 6), fps=10, version="v3.0"):
    """A v3.0 dataset built by hand the way LeRobot's writer lays it out: image frames, list-typed state with a
    {"motors": [...]} names dict, tasks with pandas' unnamed index, and the episodes spread over two data files."""
    rng = np.random.default_rng(0)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    features = {
        "observation.images.front": {"dtype": "image", "shape": [8, 10, 3], "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": [2], "names": {"motors": ["a", "b"]}},
        "action": {"dtype": "float32", "shape": [3], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    truth, rows, offset = [], [], 0
    files = {0: [], 1: []}
    for e, t in enumerate(lengths):
        img = rng.integers(0, 255, (t, 8, 10, 3), dtype=np.uint8)
        state = rng.standard_normal((t, 2)).astype(np.float32)
        action = rng.standard_normal((t, 3)).astype(np.float32)
        truth.append((img, state, action))
        f = 0 if e == 0 else 1
        files[f].append(pa.table({
            "observation.images.front": pa.array([{"bytes": _png(x), "path": f"frame-{k:06d}.png"} for k, x in enumerate(img)]),
            "observation.state": pa.array(state.tolist(), pa.list_(pa.float32())),
            "action": pa.array(action.tolist(), pa.list_(pa.float32(), 3)),
            "timestamp": pa.array((np.arange(t) / fps).astype(np.float32)),
            "frame_index": pa.array(np.arange(t)), "episode_index": pa.array(np.full(t, e)),
            "index": pa.array(offset + np.arange(t)), "task_index": pa.array(np.full(t, e % 2)),
        }))
        rows.append({"episode_index": e, "tasks": [f"task {e % 2}"], "length": t, "data/chunk_index": 0,
                     "data/file_index": f, "dataset_from_index": offset, "dataset_to_index": offset + t,
                     "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                     "stats/action/max": action.max(0).tolist()})
        offset += t
    for f, tables in files.items():
        (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables), root / "data" / "chunk-000" / f"file-{f:03d}.parquet")
    pq.write_table(pa.Table.from_pylist(rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pq.write_table(pa.table({"task_index": [0, 1], "__index_level_0__": ["task 0", "task 1"]}), root / "meta" / "tasks.parquet")
    info = {"codebase_version": version, "robot_type": "so101", "total_episodes": len(lengths), "total_frames": offset,
            "total_tasks": 2, "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": fps,
            "splits": {"train": f"0:{len(lengths)}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": features}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return truth


def write_audio(folder, lengths, fps=10, rate=RATE, pattern="ep{episode_index}.wav"):
    audio = []
    for e, t in enumerate(lengths):
        a = (0.2 * np.random.default_rng(10 + e).standard_normal((2, int(t * rate / fps)))).astype(np.float32)
        write_wav(folder / pattern.format(episode_index=e), a, rate)
        audio.append(a)
    return audio


def test_import_a_lerobot_written_dataset(tmp_path):
    lengths = (5, 4, 6)
    truth = make_lerobot(tmp_path / "lr", lengths)
    audio = write_audio(tmp_path / "wav", lengths)
    store = import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path / "wav",
                           audio_pattern="ep{episode_index}.wav", audio_offset=-0.05)
    assert store.num_episodes == 3 and store.episode_ends.tolist() == np.cumsum(lengths).tolist()
    assert store.control_rate == 10.0 and store.audio_rate == RATE and store.image_shape == (8, 10)
    assert store.meta["state_names"] == ["a", "b"] and store.meta["imported_from"]["image_key"] == "observation.images.front"
    for e, (img, state, action) in enumerate(truth):
        ep = store.episode(e)
        assert np.array_equal(ep.image, img) and np.array_equal(ep.state, state) and np.array_equal(ep.action, action)
        assert np.array_equal(ep.audio, audio[e])
        # sample 0 is at -0.05 s: frame k (at k / 10 s) has heard the samples before (k / 10 + 0.05) * 16000
        assert ep.audio_index.tolist() == [800 + 1600 * k for k in range(lengths[e])]
        assert ep.info["tasks"] == [f"task {e % 2}"]


# -- bad input --------------------------------------------------------------------------------------------------
def test_missing_info_json(tmp_path):
    (tmp_path / "lr" / "meta").mkdir(parents=True)
    with pytest.raises(BridgeError, match=r"meta/info\.json: missing"):
        import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path)


def test_unsupported_codebase_version(tmp_path):
    make_lerobot(tmp_path / "lr", version="v2.1")
    with pytest.raises(BridgeError, match=r"codebase_version is 'v2\.1'.*'v3\.0'.*convert_dataset_v21_to_v30"):
        import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path)


def test_missing_audio_file_names_the_episode_and_leaves_no_store(tmp_path):
    make_lerobot(tmp_path / "lr")
    write_audio(tmp_path / "wav", (5, 4, 6))
    (tmp_path / "wav" / "ep1.wav").unlink()
    with pytest.raises(BridgeError, match=r"1 of 3 episodes have no audio file \(episode 1: .*ep1\.wav\)"):
        import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path / "wav", audio_pattern="ep{episode_index}.wav")
    assert not (tmp_path / "s.zarr").exists()


def test_audio_at_another_rate_fails_midway_and_leaves_no_store(tmp_path):
    make_lerobot(tmp_path / "lr")
    write_audio(tmp_path / "wav", (5, 4, 6))
    write_wav(tmp_path / "wav" / "ep2.wav", np.zeros((2, 100), np.float32) + 0.1, 48000)
    with pytest.raises(BridgeError, match=r"episode 2: audio file .*ep2\.wav is at 48000 Hz, the earlier ones at 16000 Hz"):
        import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path / "wav", audio_pattern="ep{episode_index}.wav")
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize("flag, key", [("image_key", "observation.images.top"), ("state_key", "observation.joints"),
                                       ("action_key", "act")])
def test_a_feature_that_does_not_exist(tmp_path, flag, key):
    make_lerobot(tmp_path / "lr")
    with pytest.raises(BridgeError, match=rf"info\.json: no feature '{key}' .*features: observation\.images\.front, "):
        import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path, **{flag: key})


def test_a_feature_of_the_wrong_kind(tmp_path):
    make_lerobot(tmp_path / "lr")
    with pytest.raises(BridgeError, match=r"feature 'observation\.state' \(the image\) has dtype 'float32'"):
        import_lerobot(tmp_path / "lr", tmp_path / "s.zarr", audio_dir=tmp_path, image_key="observation.state")


def test_bridge_errors_are_dataset_and_soundact_errors():
    assert issubclass(BridgeError, DatasetError) and issubclass(BridgeError, SoundactError)


def test_exports_refuse_to_replace_what_they_did_not_write(store, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("x")
    with pytest.raises(BridgeError, match="already exists"):
        export_lerobot(store, tmp_path / "mine", video=False)
    with pytest.raises(BridgeError, match="not a LeRobot dataset folder"):
        export_lerobot(store, tmp_path / "mine", video=False, overwrite=True)
    with pytest.raises(BridgeError, match="not a replay buffer"):
        export_diffusion_policy(store, tmp_path / "mine", overwrite=True)
    export_lerobot(store, tmp_path / "lr", video=False)
    with pytest.raises(BridgeError, match="not a soundact store"):
        import_lerobot(tmp_path / "lr", tmp_path / "mine", overwrite=True)
    assert (tmp_path / "mine" / "thesis.tex").is_file()


def _tree_bytes(root):
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()}


@pytest.mark.parametrize("fault", ["first_wav", "last_wav"])
def test_a_failed_overwriting_import_leaves_the_existing_store_as_it_was(store, tmp_path, fault):
    lr, mine = tmp_path / "lr", tmp_path / "mine.zarr"
    export_lerobot(store, lr, video=False)
    import_lerobot(lr, mine)
    before = _tree_bytes(mine)
    wavs = sorted((lr / "audio").glob("*.wav"))
    (wavs[0] if fault == "first_wav" else wavs[-1]).write_bytes(b"RIFF not a wav at all")
    with pytest.raises(BridgeError):
        import_lerobot(lr, mine, overwrite=True)
    assert _tree_bytes(mine) == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no staged copy left behind


def test_an_overwriting_import_replaces_the_store_once_complete(store, tmp_path):
    lr, mine = tmp_path / "lr", tmp_path / "mine.zarr"
    export_lerobot(store, lr, video=False)
    synthetic_store(mine, episodes=1, steps=3)
    back = import_lerobot(lr, mine, overwrite=True)
    assert back.num_episodes == store.num_episodes
    assert_same_except_images(store, back)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_odd_image_size_with_yuv420p_is_refused(tmp_path):
    pytest.importorskip("av")
    s = synthetic_store(tmp_path / "odd.zarr", episodes=1, steps=3, image=15)
    with pytest.raises(BridgeError, match=r"even image size, the images are 15x15"):
        export_lerobot(s, tmp_path / "lr")
    assert not (tmp_path / "lr").exists() and not list(tmp_path.glob(".lr.partial-*"))


# -- Diffusion Policy ---------------------------------------------------------------------------------------------
def test_diffusion_policy_export(store, tmp_path):
    import zarr

    out = export_diffusion_policy(store, tmp_path / "dp.zarr")
    assert (out / ".zgroup").is_file() and not (out / "zarr.json").exists()  # zarr v2 on disk
    root = zarr.open_group(str(out), mode="r", zarr_format=2)
    assert root["meta/episode_ends"][:].tolist() == store.episode_ends.tolist()
    n = store.num_steps
    for name, arr in (("img", "image"), ("state", "state"), ("action", "action"), ("timestamp", "timestamp")):
        assert root[f"data/{name}"].shape[0] == n
        assert np.array_equal(root[f"data/{name}"][:], store.read_steps(arr, 0, n))
    k = RATE // 20
    for c in range(2):
        mic = root[f"data/mic_{c}"][:]
        assert mic.shape == (n, k) and mic.dtype == np.float32
        for e in range(store.num_episodes):
            s0, s1 = store.episode_bounds(e)
            ep = store.episode(e)
            for t in (0, 1, s1 - s0 - 1):
                end = int(ep.audio_index[t])
                want = np.concatenate([np.zeros(max(0, k - end), np.float32), ep.audio[c, max(0, end - k):end]])
                assert np.array_equal(mic[s0 + t], want), (c, e, t)
    attrs = root.attrs["soundact"]
    assert attrs["audio"]["samples_per_step"] == k and attrs["episode_info"][2] == {"side": "odd", "seed": 3}


# -- CLI --------------------------------------------------------------------------------------------------------
def test_cli_round_trip_and_errors(store, tmp_path, capsys):
    lr, back, dp = tmp_path / "lr", tmp_path / "back.zarr", tmp_path / "dp.zarr"
    assert main(["data", "export-lerobot", str(store.path), str(lr), "--images", "--audio-format", "int16"]) == 0
    assert "PNG frames" in capsys.readouterr().out
    assert main(["data", "import-lerobot", str(lr), "--out", str(back)]) == 0
    assert_same_except_images(store, EpisodeStore.open(back), audio_atol=1 / 32768)
    assert main(["data", "export-dp", str(store.path), str(dp)]) == 0
    assert main(["data", "import-lerobot", str(lr), "--out", str(back)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["data", "import-lerobot", str(lr), "--out", str(tmp_path / "x.zarr"), "--audio-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "3 of 3 episodes have no audio file" in err
