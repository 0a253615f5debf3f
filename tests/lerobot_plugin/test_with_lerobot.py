"""The plugin inside LeRobot itself: found by LeRobot's factory, a batch through LeRobotDataset and the plugin's
preprocessor, the loss, the action queue, and checkpoints. Skipped where LeRobot is not installed (soundact's own
environment); run in LeRobot's environment (docs/lerobot.md): ``python -m pytest tests/lerobot_plugin``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("lerobot", reason="LeRobot is not installed here: it lives in its own environment "
                                      "(docs/lerobot.md); these tests run there")
pytest.importorskip("lerobot.policies.factory", reason="LeRobot is installed without what its policy factory imports")

from lerobot.datasets.factory import resolve_delta_timestamps  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata  # noqa: E402
from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors  # noqa: E402

from lerobot_policy_soundact.batch import soundact_batch  # noqa: E402
from lerobot_policy_soundact.configuration_soundact import SoundActConfig  # noqa: E402
from lerobot_policy_soundact.modeling_soundact import SoundActPolicy  # noqa: E402
from lerobot_policy_soundact.spec_mapping import PluginConfigError  # noqa: E402
from soundact.data.windows import ObservationWindows  # noqa: E402

OVERLAYS = ["cpu", "tiny"]


def _setup(root, **config):
    meta = LeRobotDatasetMetadata("local/tone", root=root)
    cfg = SoundActConfig(overlays=OVERLAYS, device="cpu", **config)
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset("local/tone", root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    return cfg, meta, policy, pre, post, ds


def test_lerobots_factory_finds_the_policy_and_its_processors():
    assert get_policy_class("soundact") is SoundActPolicy
    cfg = SoundActConfig(overlays=OVERLAYS, device="cpu")
    pre, post = make_pre_post_processors(cfg)
    names = [type(s).__name__ for s in pre.steps]
    assert names == ["RenameObservationsProcessorStep", "AddBatchDimensionProcessorStep", "DeviceProcessorStep",
                     "NormalizerProcessorStep"]
    assert (cfg.n_obs_steps, cfg.chunk_size, cfg.n_action_steps) == (2, 16, 8)
    assert cfg.observation_delta_indices == [-1, 0] and cfg.action_delta_indices == list(range(16))


def test_a_batch_through_lerobot_is_soundacts_window_bit_exact(exported):
    """soundact export -> LeRobotDataset -> DataLoader -> the plugin's preprocessor -> the policy's batch: the left-only
    tone arrives on the left channel only, and audio, frames, states and actions equal soundact's own windows."""
    store, root = exported()
    cfg, _, policy, pre, _, ds = _setup(root)
    spec = policy.model.spec
    ours = ObservationWindows(store, spec.observation, spec.action, in_memory=True)
    assert len(ds) == len(ours)
    loader = torch.utils.data.DataLoader(ds, batch_size=5, shuffle=False)
    seen = 0
    for raw in loader:
        batch = pre(raw)
        assert "audio_index" not in batch  # what LeRobot's preprocessor drops: the policy reads it by 'index'
        got = soundact_batch(batch, spec, image_key=cfg.image_key, audio=policy.audio, with_action=True)
        for j, i in enumerate(batch["index"].tolist()):
            want = ours[i]
            assert torch.equal(got["audio"][j], want["audio"]), f"frame {i}: audio differs"
            assert torch.count_nonzero(got["audio"][j, 1]) == 0, f"frame {i}: sound on the right channel"
            assert torch.count_nonzero(got["audio"][j, 0]) > 0
            assert torch.equal(got["image"][j], want["image"]), f"frame {i}: frames differ"
            assert torch.equal(got["state"][j], want["state"]), f"frame {i}: states differ"
            assert torch.equal(got["action"][j], want["action"]), f"frame {i}: actions differ"
            seen += 1
    assert seen == len(ours)


def test_normaliser_is_soundacts_fitted_once_from_the_stats(exported):
    store, root = exported()
    _, _, policy, pre, _, _ = _setup(root)
    norm = policy.model.normalizer
    state = store.read_steps("state", 0, store.num_steps)
    assert torch.equal(norm.state_min, torch.from_numpy(state.min(0)))
    assert torch.equal(norm.state_max, torch.from_numpy(state.max(0)))
    raw = {"observation.state": torch.ones(1, 2, 4), "action": torch.ones(1, 16, 3)}
    out = pre(dict(raw))
    assert torch.equal(out["observation.state"], raw["observation.state"])  # LeRobot's side leaves it as it is
    assert torch.equal(out["action"], raw["action"])


def test_forward_trains_and_the_queue_runs_chunks(exported, tmp_path):
    _, root = exported()
    cfg, _, policy, pre, post, ds = _setup(root)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True))))
    policy.train()
    loss, info = policy.forward(batch)
    assert loss.dim() == 0 and torch.isfinite(loss) and info == {"targets": 4}
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.get_optim_params())
    policy.update()  # the EMA's first step
    policy.eval()
    policy.reset()
    calls = []
    real = policy.predict_action_chunk
    policy.predict_action_chunk = lambda b, **kw: calls.append(1) or real(b, **kw)  # type: ignore[method-assign]
    obs = {k: batch[k][:1, -1] for k in ("observation.state", cfg.image_key)}
    obs["observation.audio"] = torch.zeros(1, 2, policy.model.spec.observation.audio_samples)
    actions = [post(policy.select_action(dict(obs))) for _ in range(cfg.n_action_steps + 1)]
    assert all(a.shape == (1, 3) for a in actions)
    assert len(calls) == 2  # one chunk per n_action_steps actions


def test_checkpoints_are_soundact_checkpoints(exported, tmp_path):
    from soundact.checkpoint import load_policy

    _, root = exported()
    cfg, meta, policy, *_ = _setup(root)
    policy.update()
    out = tmp_path / "pretrained_model"
    policy.save_pretrained(out)
    assert json.loads((out / "config.json").read_text())["type"] == "soundact"
    back = SoundActPolicy.from_pretrained(out)
    plain = load_policy(out)  # what `soundact eval` loads
    for a, b in ((policy.model, back.model), (policy.model, plain)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k].to(sa[k].device)) for k in sa)
    assert back.config.resolved_spec == cfg.resolved_spec
    (out / "model.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(Exception, match="not a readable safetensors file"):
        SoundActPolicy.from_pretrained(out)


def test_refusals_name_the_field(exported):
    with pytest.raises(PluginConfigError, match=r"policy\.chunk_size: is 8"):
        SoundActConfig(overlays=OVERLAYS, device="cpu", chunk_size=8)
    with pytest.raises(PluginConfigError, match=r"normalization_mapping\['STATE'\]"):
        SoundActConfig(overlays=OVERLAYS, device="cpu", normalization_mapping={"STATE": "MEAN_STD"})
    _, root = exported(channels=1, name="mono")
    with pytest.raises(PluginConfigError, match="mono recording"):
        _setup(root)
    _, root = exported(name="silent")
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.pop("audio")
    path.write_text(json.dumps(info))
    with pytest.raises(PluginConfigError, match="no 'audio' entry"):
        _setup(root)


def test_held_steps_leave_the_loss(exported):
    _, root = exported(hold_steps=3)
    cfg, _, policy, pre, _, ds = _setup(root)
    firsts = [i for i in range(len(ds)) if int(ds[i]["frame_index"]) < 3]
    batch = pre(torch.utils.data.default_collate([ds[i] for i in firsts[:4]]))
    loss, info = policy.forward(batch)
    assert info == {"targets": 0} and float(loss.detach()) == 0.0
    loss.backward()  # still connected to the parameters
    mixed = pre(torch.utils.data.default_collate([ds[i] for i in (firsts[0], 5, 6)]))
    assert policy.forward(mixed)[1] == {"targets": 2}
    assert np.isfinite(float(policy.forward(mixed)[0].detach()))
