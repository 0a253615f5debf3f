"""Spec loading: clear errors for bad input, profiles, the resolved form, and the Table I files."""

from __future__ import annotations

import pytest
import yaml

from helpers import CPU_PROFILE, ROOT, SPECS
from soundact.specs import SpecError, apply_profile, dump_spec, load_spec, read_yaml, resolve_spec

SHIPPED = ["ours", "vision_only", "audio_only", "av_mono", "log_mel", "mag_phase_4ch",
           "no_audio_aug", "background_aug", "spatial_aug", "ours_tokens", "ours_flow"]


def write(tmp_path, data, name="spec.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def ours():
    return read_yaml(SPECS / "ours.yaml")


def problems(exc: SpecError) -> dict[str, str]:
    return dict(exc.problems)


def test_every_shipped_spec_resolves_with_and_without_the_cpu_profile():
    files = sorted(SPECS.glob("*.yaml"))
    assert {f.stem for f in files} == set(SHIPPED)
    for f in files:
        assert load_spec(f).name == f.stem
        assert load_spec(f, profile=CPU_PROFILE).name == f"{f.stem}@cpu"


def test_a_typo_in_a_component_param_names_file_path_and_suggests(tmp_path):
    data = ours()
    data["fusion"]["params"]["dpeth"] = 3
    path = write(tmp_path, data)
    with pytest.raises(SpecError) as err:
        load_spec(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "fusion.params.dpeth: unknown field. Did you mean 'depth'?" in msg
    assert "Expected one of: depth, heads" in msg


def test_a_typo_at_the_top_level_and_in_a_section(tmp_path):
    data = ours()
    data["trainig"] = {}
    data["observation"]["image_sise"] = 96
    with pytest.raises(SpecError) as err:
        resolve_spec(data, "x.yaml")
    found = problems(err.value)
    assert "Did you mean 'training'" in found["trainig"]
    assert "Did you mean 'image_size'" in found["observation.image_sise"]


def test_a_wrong_type_says_what_was_expected_and_what_was_given(tmp_path):
    data = ours()
    data["audio_encoder"]["params"]["stft"]["n_fft"] = "big"
    with pytest.raises(SpecError) as err:
        resolve_spec(data, "w.yaml")
    msg = problems(err.value)["audio_encoder.params.stft.n_fft"]
    assert "integer" in msg and "'big'" in msg


def test_a_cross_field_constraint_names_the_component(tmp_path):
    data = ours()
    data["audio_encoder"]["params"]["stft"]["win_length"] = 1024
    with pytest.raises(SpecError) as err:
        resolve_spec(data, "w.yaml")
    assert "win_length (1024) cannot exceed n_fft (512)" in str(err.value)
    assert "audio_encoder.params.stft" in str(err.value)


def test_an_unknown_component_lists_the_known_ones():
    data = ours()
    data["vision_encoder"]["name"] = "clip_vitt"
    with pytest.raises(SpecError) as err:
        resolve_spec(data, "u.yaml")
    msg = problems(err.value)["vision_encoder.name"]
    assert "Did you mean 'clip_vit'" in msg and "resnet18" in msg and "small_vit" in msg


def test_all_problems_are_reported_at_once():
    data = ours()
    data["fusion"]["name"] = "nope"
    data["head"]["params"]["kernel_sise"] = 5
    with pytest.raises(SpecError) as err:
        resolve_spec(data, "many.yaml")
    assert {"fusion.name", "head.params.kernel_sise"} <= set(problems(err.value))


def test_missing_file_empty_file_and_bad_yaml(tmp_path):
    with pytest.raises(SpecError, match="file not found"):
        load_spec(tmp_path / "absent.yaml")
    with pytest.raises(SpecError, match="empty"):
        load_spec(write(tmp_path, "", "empty.yaml"))
    with pytest.raises(SpecError, match=r"line 2.*not valid YAML"):
        load_spec(write(tmp_path, "name: x\n  fusion: [\n", "bad.yaml"))
    with pytest.raises(SpecError, match="expected a mapping"):
        load_spec(write(tmp_path, "- a\n- b\n", "list.yaml"))


def test_yaml_cannot_run_code(tmp_path):
    marker = tmp_path / "pwned"
    evil = f"name: !!python/object/apply:os.system ['touch {marker}']\n"
    with pytest.raises(SpecError, match="not valid YAML"):
        load_spec(write(tmp_path, evil, "evil.yaml"))
    assert not marker.exists()


def test_a_policy_needs_a_sense():
    data = ours()
    data["audio_encoder"] = None
    data["vision_encoder"] = None
    with pytest.raises(SpecError, match="at least one of audio_encoder and vision_encoder"):
        resolve_spec(data, "blind.yaml")


def test_show_fills_every_default_and_round_trips(tmp_path):
    spec = load_spec(SPECS / "ours.yaml")
    assert spec.audio_encoder.params["backbone"]["norm"] == "group"  # a default the file never states
    assert spec.audio_encoder.params["stft"]["compression"] == "log1p"
    again = load_spec(write(tmp_path, dump_spec(spec), "resolved.yaml"))
    assert again == spec


def test_profile_adjusts_only_the_slots_a_spec_has():
    profile = read_yaml(CPU_PROFILE)
    vision_only = apply_profile(read_yaml(SPECS / "vision_only.yaml"), profile)
    audio_only = apply_profile(read_yaml(SPECS / "audio_only.yaml"), profile)
    assert "audio_encoder" not in vision_only or vision_only["audio_encoder"] is None
    assert "vision_encoder" not in audio_only or audio_only["vision_encoder"] is None
    assert vision_only["vision_encoder"]["name"] == "resnet18"  # a named component replaces
    merged = apply_profile(ours(), profile)["audio_encoder"]
    assert merged["name"] == "stft_magnitude"  # params-only overlays adjust
    assert merged["params"]["stft"]["n_fft"] == 512
    assert merged["params"]["backbone"]["channels"] == [16, 32, 64, 128]


def _flat(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
    elif isinstance(d, list) and d and all(isinstance(x, dict) and "name" in x for x in d):
        for x in d:  # augmentation lists compare by component name
            out.update(_flat(x.get("params", {}), f"{prefix}{x['name']}."))
            out[f"{prefix}{x['name']}"] = "present"
    else:
        out[prefix.rstrip(".")] = d
    return out


# what each Table I row changes relative to ours (path prefixes of the resolved spec)
ROW_DIFFERENCES = {
    "vision_only": {"audio_encoder", "augmentations.spatial_noise"},
    "audio_only": {"vision_encoder", "augmentations.random_crop", "augmentations.color_jitter"},
    "av_mono": {"audio_encoder"},
    "log_mel": {"audio_encoder"},
    "mag_phase_4ch": {"audio_encoder"},
    "no_audio_aug": {"augmentations.spatial_noise"},
    "background_aug": {"augmentations.spatial_noise", "augmentations.background_noise"},
    "spatial_aug": {"augmentations.spatial_noise.mode"},
    "ours_tokens": {"fusion"},
}


@pytest.mark.parametrize("row", sorted(ROW_DIFFERENCES))
def test_table_i_specs_differ_from_ours_only_where_the_paper_rows_differ(row):
    base = _flat(load_spec(SPECS / "ours.yaml").model_dump(mode="json"))
    other = _flat(load_spec(SPECS / f"{row}.yaml").model_dump(mode="json"))
    changed = {k for k in base.keys() | other.keys() if base.get(k) != other.get(k)}
    changed -= {"name", "description", "composed_from"}
    allowed = ROW_DIFFERENCES[row]
    stray = {k for k in changed if not any(k == a or k.startswith(a + ".") for a in allowed)}
    assert not stray, f"{row} differs from ours outside its row: {sorted(stray)}"
    for a in allowed:  # and it does differ where it should
        assert any(k == a or k.startswith(a + ".") for k in changed), f"{row} does not change {a}"


def test_spec_cli_validate_and_show(capsys, tmp_path):
    from soundact.cli import main

    files = [str(p) for p in sorted(SPECS.glob("*.yaml"))]
    assert main(["spec", "validate", *files]) == 0
    assert capsys.readouterr().out.count("ok  ") == len(files)
    bad = ours()
    bad["head"]["params"]["n_grups"] = 8
    path = write(tmp_path, bad, "bad.yaml")
    assert main(["spec", "validate", str(path)]) == 1
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "head.params.n_grups" in err
    assert main(["spec", "show", str(SPECS / "ours.yaml"), "--profile", str(CPU_PROFILE)]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["name"] == "ours@cpu" and shown["vision_encoder"]["name"] == "resnet18"


# -- the built-in specs ----------------------------------------------------------------------------------------------
def test_builtin_names_load_the_shipped_files():
    from soundact.specs import BUILTIN_SPECS, builtin_names

    assert SPECS.resolve() == BUILTIN_SPECS.resolve()  # the checkout's specs/ is the packaged folder
    assert "ours" in builtin_names() and builtin_names(profiles=True) == ["cpu", "tiny"]
    assert dump_spec(load_spec("ours", profile="cpu")) == dump_spec(load_spec(SPECS / "ours.yaml", CPU_PROFILE))


def test_unknown_builtin_name_lists_the_known_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no file of that name here either
    with pytest.raises(SpecError) as err:
        load_spec("ourz")
    assert "ourz" in str(err.value) and "vision_only" in str(err.value)
    with pytest.raises(SpecError, match="built-in profile name.*cpu"):
        load_spec("ours", profile="gpu")


def test_a_file_of_that_name_wins_over_the_builtin(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    mine = yaml.safe_load((SPECS / "ours.yaml").read_text())
    mine["name"] = "mine"
    (tmp_path / "ours").write_text(yaml.safe_dump(mine))
    assert load_spec("ours").name == "mine"


@pytest.mark.slow
def test_the_wheel_ships_every_builtin_spec(tmp_path):
    import subprocess
    import sys
    import zipfile

    from soundact.specs import BUILTIN_SPECS


    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(tmp_path), str(ROOT)], check=True, timeout=300)
    (wheel,) = tmp_path.glob("soundact-*.whl")
    shipped = {n for n in zipfile.ZipFile(wheel).namelist() if n.startswith("soundact/spec_files/")}
    want = {f"soundact/spec_files/{p.relative_to(BUILTIN_SPECS).as_posix()}" for p in BUILTIN_SPECS.rglob("*.yaml")}
    assert len(want) >= 10 and shipped == want
