"""The registry: entry-point discovery, injection, conflicts, broken plugins, unknown names."""

from __future__ import annotations

import sys
import textwrap

import pytest

from helpers import write_distribution
from soundact.encoders.audio.stft_magnitude import StftMagnitudeEncoder
from soundact.registry import (
    KINDS,
    ComponentConflictError,
    ComponentImportError,
    UnknownComponentError,
    registry,
)

BUILT_INS = {
    "audio_encoder": {"stft_magnitude", "stft_mag_phase", "log_mel", "mono"},
    "vision_encoder": {"clip_vit", "resnet18", "small_vit"},
    "fusion": {"concat", "attention", "paper_attention"},
    "head": {"diffusion_unet", "mlp"},
    "augmentation": {"spatial_noise", "background_noise", "random_crop", "color_jitter"},
    "memory": {"none", "bearing_latch", "gru"},
}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_built_ins_come_from_the_packages_own_entry_points(kind):
    reg = registry(kind)
    assert BUILT_INS[kind] <= set(reg.names())
    for r in reg.registrations():
        if r.name in BUILT_INS[kind]:
            assert r.origin.startswith("soundact=="), r
            assert r.target.startswith("soundact.")
            assert reg.get(r.name).Params is not None


def test_an_injected_component_is_usable_by_name_and_removed_afterwards():
    reg = registry("audio_encoder")

    class Fake(StftMagnitudeEncoder):
        pass

    with reg.injected("fake_audio", Fake, origin="test"):
        assert reg.get("fake_audio") is Fake
        assert "fake_audio" in reg.names()
    assert "fake_audio" not in reg.names()
    with pytest.raises(UnknownComponentError):
        reg.get("fake_audio")


def test_an_injection_shadows_an_installed_name_only_while_active():
    reg = registry("fusion")
    original = reg.get("concat")

    class Other(original):
        pass

    with reg.injected("concat", Other):
        assert reg.get("concat") is Other
    assert reg.get("concat") is original


def test_unknown_name_lists_the_known_ones_and_suggests_the_closest():
    with pytest.raises(UnknownComponentError) as err:
        registry("audio_encoder").get("stft_magnitud")
    msg = str(err.value)
    assert "'stft_magnitude'" in msg and "Did you mean" in msg
    for name in BUILT_INS["audio_encoder"]:
        assert name in msg
    assert "soundact.audio_encoders" in msg


def test_two_distributions_claiming_one_name_is_an_error_naming_both(fake_site):
    (fake_site / "plug_a.py").write_text("from soundact.fusion.concat import ConcatFusion as A\n")
    (fake_site / "plug_b.py").write_text("from soundact.fusion.concat import ConcatFusion as B\n")
    write_distribution(fake_site, "plug-a", "1.0", {"soundact.fusions": {"twin": "plug_a:A"}})
    write_distribution(fake_site, "plug-b", "2.3", {"soundact.fusions": {"twin": "plug_b:B"}})
    with pytest.raises(ComponentConflictError) as err:
        registry("fusion").get("twin")
    msg = str(err.value)
    assert "plug-a==1.0" in msg and "plug-b==2.3" in msg
    assert "plug_a:A" in msg and "plug_b:B" in msg
    # the conflict is local to that name
    assert registry("fusion").get("attention").__name__ == "AttentionFusion"


def test_a_plugin_that_fails_to_import_is_reported_and_the_others_still_work(fake_site):
    (fake_site / "broken_plug.py").write_text("raise ImportError('needs libfoo')\n")
    (fake_site / "good_plug.py").write_text(textwrap.dedent("""
        from soundact.heads.mlp import MlpHead
        class GoodHead(MlpHead):
            pass
    """))
    write_distribution(fake_site, "broken-plug", "0.1", {"soundact.heads": {"broken": "broken_plug:Head"}})
    write_distribution(fake_site, "good-plug", "0.1", {"soundact.heads": {"good": "good_plug:GoodHead"}})
    reg = registry("head")
    with pytest.raises(ComponentImportError) as err:
        reg.get("broken")
    assert "broken-plug==0.1" in str(err.value) and "needs libfoo" in str(err.value)
    with pytest.warns(RuntimeWarning, match="needs libfoo"):
        loaded = reg.try_load_all()
    assert isinstance(loaded["broken"], ComponentImportError)
    assert loaded["good"].__name__ == "GoodHead"
    assert loaded["diffusion_unet"].__name__ == "DiffusionUnetHead"


def test_a_target_without_params_is_not_a_component(fake_site):
    (fake_site / "not_a_component.py").write_text("class Thing:\n    pass\n")
    write_distribution(fake_site, "odd-plug", "0.1", {"soundact.fusions": {"thing": "not_a_component:Thing"}})
    with pytest.raises(ComponentImportError, match="needs a `Params` attribute"):
        registry("fusion").get("thing")


def test_components_cli_lists_kinds_origins_and_defaults(capsys):
    from soundact.cli import main

    assert main(["components", "--kind", "audio_encoder"]) == 0
    out = capsys.readouterr().out
    assert "stft_magnitude  [soundact==" in out
    assert "stft.n_fft: int = 512" in out
    assert "soundact.audio_encoders" in out


def test_the_component_reference_page_is_up_to_date(capsys):
    from helpers import ROOT
    from soundact.cli import main

    assert main(["components", "--builtin", "--markdown"]) == 0
    generated = capsys.readouterr().out
    page = (ROOT / "docs" / "components.md").read_text()
    assert page == generated, "docs/components.md is stale: soundact components --builtin --markdown > docs/components.md"


# -- params entry points: a spec is validated without importing the component (nor torch) ----------------------


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_built_in_declares_its_params_and_it_is_the_components_own(kind):
    reg = registry(kind)
    declared = {r.name: r for regs in reg._params_entry_points().values() for r in regs}
    assert BUILT_INS[kind] <= set(declared), f"built-in {kind}s without a params entry point"
    for name in BUILT_INS[kind]:
        assert declared[name].origin.startswith("soundact==")
        assert reg.params(name) is reg.get(name).Params


def _params_plugin(fake_site, component_source: str, params_target: str = "heavy_params:HeavyParams",
                   params_dist: str = "heavy-plug"):
    for module in ("heavy_plug", "heavy_params"):  # each test writes its own
        sys.modules.pop(module, None)
    (fake_site / "heavy_params.py").write_text(textwrap.dedent("""
        from pydantic import Field
        from soundact.specs import ComponentParams
        class HeavyParams(ComponentParams):
            width: int = Field(8, ge=1)
        NotAModel = 3
    """))
    (fake_site / "heavy_plug.py").write_text(textwrap.dedent(component_source))
    eps = {"soundact.fusions": {"heavy": "heavy_plug:Heavy"}}
    if params_dist == "heavy-plug":
        eps["soundact.fusions.params"] = {"heavy": params_target}
    else:
        write_distribution(fake_site, params_dist, "9.9", {"soundact.fusions.params": {"heavy": params_target}})
    write_distribution(fake_site, "heavy-plug", "0.1", eps)


def test_the_declared_params_are_read_without_importing_the_component(fake_site):
    _params_plugin(fake_site, "raise ImportError('the component needs torch and a GPU driver')\n")
    reg = registry("fusion")
    model = reg.params("heavy")
    assert model.__name__ == "HeavyParams"
    assert model.model_validate({}).width == 8
    with pytest.raises(ComponentImportError, match="needs torch and a GPU driver"):
        reg.get("heavy")  # building it still needs the component


def test_a_component_whose_params_differ_from_its_declared_params_is_refused(fake_site):
    _params_plugin(fake_site, """
        from pydantic import Field
        from soundact.fusion.concat import ConcatFusion
        from soundact.specs import ComponentParams
        class OtherParams(ComponentParams):
            depth: int = 1
        class Heavy(ConcatFusion):
            Params = OtherParams
    """)
    with pytest.raises(ComponentImportError, match=r"heavy_params\.HeavyParams.*heavy_plug\.OtherParams.*same model"):
        registry("fusion").get("heavy")


def test_params_declared_by_another_distribution_are_a_conflict(fake_site):
    _params_plugin(fake_site, """
        from soundact.fusion.concat import ConcatFusion
        class Heavy(ConcatFusion):
            pass
    """, params_dist="squatter")
    with pytest.raises(ComponentConflictError) as err:
        registry("fusion").params("heavy")
    assert "heavy-plug==0.1" in str(err.value) and "squatter==9.9" in str(err.value)


def test_a_params_entry_point_that_is_not_a_model_is_refused(fake_site):
    _params_plugin(fake_site, "raise ImportError('not reached')\n", params_target="heavy_params:NotAModel")
    with pytest.raises(ComponentImportError, match="does not name a pydantic model"):
        registry("fusion").params("heavy")


def test_without_a_params_entry_point_the_component_gives_its_params(fake_site):
    (fake_site / "light_plug.py").write_text(textwrap.dedent("""
        from soundact.fusion.concat import ConcatFusion
        class Light(ConcatFusion):
            pass
    """))
    write_distribution(fake_site, "light-plug", "0.1", {"soundact.fusions": {"light": "light_plug:Light"}})
    reg = registry("fusion")
    assert reg.params("light") is reg.get("concat").Params


def test_an_injection_shadows_declared_params_too():
    reg = registry("fusion")
    declared = reg.params("concat")

    class OwnParams(declared):
        pass

    class Other(reg.get("concat")):
        Params = OwnParams

    with reg.injected("concat", Other):
        assert reg.params("concat") is OwnParams
    assert reg.params("concat") is declared
