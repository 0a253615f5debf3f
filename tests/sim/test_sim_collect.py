"""``soundact sim collect``: expert episodes in the dataset format, and resuming without duplicates or losses."""

from __future__ import annotations

import numpy as np
import pytest

from soundact.cli import main
from soundact.data.store import EpisodeStore
from soundact.sim.collect import CollectError, collect

SIZE = 32  # small images keep the test quick; the pipeline is the same


def _arrays(store):
    return [store.episode(i) for i in range(store.num_episodes)]


def test_collect_writes_aligned_episodes(tmp_path):
    store = collect(tmp_path / "ds", 2, image_size=SIZE, seed=5, progress=False)
    st = EpisodeStore.open(tmp_path / "ds")
    assert st.num_episodes == 2 and st.meta["audio_rate"] == 48_000 and st.meta["control_rate"] == 20.0
    assert st.meta["image_size"] == [SIZE, SIZE] and st.meta["mic_layout"]["left"][0] < 0 < st.meta["mic_layout"]["right"][0]
    for i, ep in enumerate(_arrays(st)):
        t = len(ep)
        assert ep.image.shape == (t, SIZE, SIZE, 3) and ep.state.shape == (t, 4) and ep.action.shape == (t, 3)
        assert ep.audio.shape == (2, t * 2400)
        np.testing.assert_array_equal(ep.audio_index, (np.arange(t) + 1) * 2400)
        np.testing.assert_allclose(ep.timestamp, np.arange(t) / 20.0)
        # the action recorded at t is the motion from state t to state t+1 (no contact on the way across)
        np.testing.assert_allclose(ep.state[1:6, :3] - ep.state[:5, :3], ep.action[:5], atol=1e-5)
        assert ep.info["success"] and ep.info["seed"] == 5 + i
    assert store.num_episodes == 2


def test_interrupted_collect_resumes_without_duplicates_or_losses(tmp_path):
    ref = collect(tmp_path / "ref", 3, image_size=SIZE, seed=0, progress=False)

    def crash(i):
        if i == 1:
            raise KeyboardInterrupt  # the user pressed Ctrl-C after the second episode was written

    with pytest.raises(KeyboardInterrupt):
        collect(tmp_path / "run", 3, image_size=SIZE, seed=0, progress=False, after_episode=crash)
    part = EpisodeStore.open(tmp_path / "run")
    assert part.num_episodes == 2  # what was written is readable
    resumed = collect(tmp_path / "run", 3, image_size=SIZE, seed=0, progress=False)
    assert resumed.num_episodes == 3
    for a, b in zip(_arrays(EpisodeStore.open(tmp_path / "ref")), _arrays(EpisodeStore.open(tmp_path / "run"))):
        for k in ("image", "state", "action", "timestamp", "audio", "audio_index"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        assert a.info == b.info
    again = collect(tmp_path / "run", 3, image_size=SIZE, seed=0, progress=False)  # already complete: no-op
    assert again.num_episodes == 3 and again.num_steps == ref.num_steps


def test_resume_with_other_options_is_refused(tmp_path):
    collect(tmp_path / "ds", 1, image_size=SIZE, seed=0, progress=False)
    with pytest.raises(CollectError, match="seed=0, this run asks for 7"):
        collect(tmp_path / "ds", 2, image_size=SIZE, seed=7, progress=False)
    with pytest.raises(CollectError, match="same --image-size"):
        collect(tmp_path / "ds", 2, image_size=48, seed=0, progress=False)


def test_sides_alternate_by_default_or_come_from_the_seed(tmp_path):
    from soundact.sim.scenarios import sample_scenario

    # seeds 4..7 draw right, right, left, right at random: the default balances them anyway
    seeds = range(4, 8)
    drawn = [sample_scenario("in_distribution", s).clock_side for s in seeds]
    assert drawn.count("left") != 2, "pick seeds whose random sides are unbalanced"
    balanced = EpisodeStore.open(collect(tmp_path / "a", 4, image_size=SIZE, seed=4, progress=False).path)
    assert [balanced.episode_info(i)["clock_side"] for i in range(4)] == ["left", "right", "left", "right"]
    assert balanced.meta["sim"]["sides"] == "alternate"
    rnd = EpisodeStore.open(collect(tmp_path / "r", 4, image_size=SIZE, seed=4, progress=False, sides="random").path)
    assert [rnd.episode_info(i)["clock_side"] for i in range(4)] == drawn
    with pytest.raises(CollectError, match="sides='random', this run asks for 'alternate'.*--sides random"):
        collect(tmp_path / "r", 5, image_size=SIZE, seed=4, progress=False)  # resumed with the other mode
    with pytest.raises(CollectError, match="sides must be one of alternate, random"):
        collect(tmp_path / "x", 1, image_size=SIZE, progress=False, sides="left")


def test_a_store_written_before_the_sides_option_resumes_as_random(tmp_path):
    import json

    import zarr

    collect(tmp_path / "old", 1, image_size=SIZE, seed=4, progress=False, sides="random")
    root = zarr.open(str(tmp_path / "old"), mode="r+")
    meta = root.attrs["meta"]
    meta = json.loads(meta) if isinstance(meta, str) else dict(meta)
    del meta["sim"]["sides"]  # as the older collector wrote it
    root.attrs["meta"] = meta if not isinstance(root.attrs["meta"], str) else json.dumps(meta)
    assert "sides" not in EpisodeStore.open(tmp_path / "old").meta["sim"]
    assert collect(tmp_path / "old", 2, image_size=SIZE, seed=4, progress=False, sides="random").num_episodes == 2
    with pytest.raises(CollectError, match="sides='random'"):
        collect(tmp_path / "old", 3, image_size=SIZE, seed=4, progress=False)


def test_cli_collect_and_its_errors(tmp_path, capsys):
    assert main(["sim", "collect", "--out", str(tmp_path / "c"), "--episodes", "1", "--image-size", str(SIZE), "--no-progress"]) == 0
    assert "1 episodes" in capsys.readouterr().out
    for flag, value, range_ in (("--image-size", "4", "in [16, 640]"), ("--episodes", "0", ">= 1")):
        with pytest.raises(SystemExit) as info:  # argparse: the flag's range, before anything runs
            main(["sim", "collect", "--out", str(tmp_path / "d"), "--episodes", "1", flag, value, "--no-progress"])
        assert info.value.code == 2 and f"argument {flag}: expected an integer {range_}" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # nothing written for a run that could not start
    from soundact.sim.collect import collect
    from soundact.sim.errors import SimError

    with pytest.raises(SimError, match="image_size must be an int in \\[16, 640\\]"):  # the API checks it too
        collect(tmp_path / "d", 1, image_size=4, progress=False)
    assert not (tmp_path / "d").exists()
    assert main(["sim", "collect", "--out", str(tmp_path / "c"), "--episodes", "2", "--seed", "3", "--image-size", str(SIZE), "--no-progress"]) == 2
    assert "resume with the same options" in capsys.readouterr().err
