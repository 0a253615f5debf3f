"""The plugin is found through its entry points, like any built-in, and behaves like a component."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from soundact.cli.components import describe_all
from soundact.encoders.audio.base import AudioEncoder
from soundact.registry import registry
from soundact.specs import ComponentParams
from soundact_binaural import BinauralCuesEncoder, GccPhatEncoder

EXPECTED = {"binaural_cues": BinauralCuesEncoder, "gcc_phat": GccPhatEncoder}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_entry_point_is_discovered(name):
    reg = registry("audio_encoder")
    assert name in reg.names()
    assert reg.get(name) is EXPECTED[name]
    (registration,) = [r for r in reg.registrations() if r.name == name]
    assert registration.origin.startswith("soundact-binaural=="), registration.origin
    assert registration.target == f"{EXPECTED[name].__module__}:{EXPECTED[name].__qualname__}"


@pytest.mark.parametrize("cls", list(EXPECTED.values()))
def test_follows_the_component_contract(cls):
    assert issubclass(cls, AudioEncoder)
    assert issubclass(cls.Params, ComponentParams)
    with pytest.raises(ValidationError, match="extra"):  # a typo in a spec must not pass silently
        cls.Params.model_validate({"mlp_hiden": 3})


def test_listed_by_soundact_components_with_params():
    entries = {e["name"]: e for e in describe_all(["audio_encoder"])}
    for name in EXPECTED:
        assert "error" not in entries[name], entries[name]
        assert entries[name]["origin"].startswith("soundact-binaural==")
    gcc_params = {p["name"] for p in entries["gcc_phat"]["params"]}
    assert {"mic_spacing_m", "max_lag", "backbone.channels", "mlp_hidden"} <= gcc_params


def test_injected_class_shadows_the_installed_one():
    class Shadow(BinauralCuesEncoder):
        """A stand-in, as a test of an unreleased version would inject it."""

    reg = registry("audio_encoder")
    with reg.injected("binaural_cues", Shadow, origin="test"):
        assert reg.get("binaural_cues") is Shadow
    assert reg.get("binaural_cues") is BinauralCuesEncoder
