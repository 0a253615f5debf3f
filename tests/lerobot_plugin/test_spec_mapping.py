"""The LeRobot config <-> soundact spec mapping (lerobot_policy_soundact.spec_mapping), without LeRobot."""

from __future__ import annotations

import subprocess
import sys

import pytest

from helpers import SPECS
from lerobot_policy_soundact import spec_mapping as sm
from soundact.specs import dump_spec, load_spec

FEATURES_IN = {"observation.images.wrist": {"type": "VISUAL", "shape": [3, 24, 24]},
               "observation.state": {"type": "STATE", "shape": [4]}}
FEATURES_OUT = {"action": {"type": "ACTION", "shape": [3]}}


BLOCK_LEROBOT = """
import sys
class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name == "lerobot" or name.startswith("lerobot."):
            raise ModuleNotFoundError("No module named 'lerobot' (blocked by the test)")
sys.meta_path.insert(0, Refuse())
sys.path.insert(0, {src!r})
import lerobot_policy_soundact as p
from lerobot_policy_soundact import spec_mapping, dataset_audio, dataset_frames, audio_windows, batch
assert not hasattr(p, "SoundActConfig")
print("ok", sorted(m for m in sys.modules if m.startswith("lerobot.")))
"""


def test_the_lerobot_free_modules_import_without_lerobot(plugin_src):
    out = subprocess.run([sys.executable, "-c", BLOCK_LEROBOT.format(src=str(plugin_src))], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok []"


def test_compose_names_overlays_and_assignments():
    spec = sm.compose_spec("ours", ["cpu", "tiny", "training.lr=3e-4"])
    assert spec.name == "ours@cpu@tiny"
    assert spec.training.lr == 3e-4
    assert spec.observation.image_size == 32


def test_resolved_spec_wins_over_the_names():
    saved = sm.spec_text(sm.compose_spec("ours", ["cpu", "tiny"]))
    spec = sm.compose_spec("vision_only", [], resolved_spec=saved)  # the names are only a record then
    assert spec.name == "ours@cpu@tiny"
    assert dump_spec(spec) == saved


def test_bad_spec_names_the_config_fields():
    with pytest.raises(sm.PluginConfigError, match=r"policy\.spec 'nope'.*policy\.overlays"):
        sm.compose_spec("nope", [])
    with pytest.raises(sm.PluginConfigError, match=r"policy\.overlays.*string 'cpu'"):
        sm.compose_spec("ours", "cpu")  # type: ignore[arg-type]
    with pytest.raises(sm.PluginConfigError, match="policy.resolved_spec"):
        sm.compose_spec("ours", [], resolved_spec="- a list\n")


def test_unset_lerobot_fields_come_from_the_spec(spec):
    out = sm.reconcile(spec, n_obs_steps=None, chunk_size=None, n_action_steps=None)
    assert out == spec
    assert sm.delta_indices(out) == ([-1, 0], list(range(16)))


def test_chunk_size_that_is_not_the_horizon_is_refused(spec):
    with pytest.raises(sm.PluginConfigError, match=r"policy\.chunk_size: is 8, but the spec .* action\.horizon 16"):
        sm.reconcile(spec, n_obs_steps=None, chunk_size=8, n_action_steps=None)
    with pytest.raises(sm.PluginConfigError, match=r"policy\.n_obs_steps: is 3.*observation\.n_obs_steps 2"):
        sm.reconcile(spec, n_obs_steps=3, chunk_size=16, n_action_steps=None)


def test_n_action_steps_replaces_the_specs_within_the_horizon(spec):
    assert sm.reconcile(spec, n_obs_steps=2, chunk_size=16, n_action_steps=4).action.n_action_steps == 4
    with pytest.raises(sm.PluginConfigError, match=r"policy\.n_action_steps: must be between 1 and .* 16"):
        sm.reconcile(spec, n_obs_steps=None, chunk_size=None, n_action_steps=17)


def test_memory_specs_are_refused():
    spec = load_spec(SPECS / "memory" / "ours+bearing_latch.yaml", "cpu", "tiny")
    with pytest.raises(sm.PluginConfigError, match="audio memory.*not supported"):
        sm.check_supported(spec)


def test_normalization_must_be_identity():
    sm.check_normalization({"VISUAL": "IDENTITY", "STATE": "NormalizationMode.IDENTITY"})
    with pytest.raises(sm.PluginConfigError, match=r"normalization_mapping\['STATE'\]: is MIN_MAX; must be IDENTITY"):
        sm.check_normalization({"VISUAL": "IDENTITY", "STATE": "MIN_MAX"})


def test_presets_are_the_specs_training_section(spec):
    opt = sm.optimizer_settings(spec)
    assert (opt["lr"], opt["betas"], opt["weight_decay"], opt["grad_clip_norm"]) == (
        spec.training.lr, tuple(spec.training.betas), spec.training.weight_decay, spec.training.grad_clip)
    assert sm.scheduler_settings(spec) == {"name": "cosine", "num_warmup_steps": spec.training.warmup_steps}


def test_features_pick_the_camera(spec):
    assert sm.check_features(spec, FEATURES_IN, FEATURES_OUT) == "observation.images.wrist"
    audio_only = load_spec("audio_only", "cpu", "tiny")
    assert sm.check_features(audio_only, {"observation.state": {"type": "STATE", "shape": [6]}}, FEATURES_OUT) is None


@pytest.mark.parametrize(("inputs", "outputs", "image_key", "field", "says"), [
    (FEATURES_IN, {"action": {"type": "ACTION", "shape": [7]}}, None, "output_features['action']", "action.dim 3"),
    ({"observation.images.wrist": FEATURES_IN["observation.images.wrist"]}, FEATURES_OUT, None,
     "input_features['observation.state']", "missing"),
    ({**FEATURES_IN, "observation.state": {"type": "STATE", "shape": [2]}}, FEATURES_OUT, None,
     "input_features['observation.state']", "needs 4 dims"),
    ({"observation.state": {"type": "STATE", "shape": [4]}}, FEATURES_OUT, None, "policy.input_features",
     "no image or video"),
    ({**FEATURES_IN, "observation.images.top": {"type": "VISUAL", "shape": [3, 8, 8]}}, FEATURES_OUT, None,
     "policy.image_key", "2 cameras"),
    (FEATURES_IN, FEATURES_OUT, "observation.images.wirst", "policy.image_key", "Did you mean"),
])
def test_feature_problems_name_the_feature(spec, inputs, outputs, image_key, field, says):
    with pytest.raises(sm.PluginConfigError) as err:
        sm.check_features(spec, inputs, outputs, image_key)
    assert field in str(err.value) and says in str(err.value)


def test_control_rate_must_match(spec):
    sm.check_control_rate(spec, 20)
    with pytest.raises(sm.PluginConfigError, match=r"dataset fps .* 30 Hz.*control_rate 20.0"):
        sm.check_control_rate(spec, 30)
