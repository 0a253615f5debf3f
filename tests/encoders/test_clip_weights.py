"""clip_vit loads CLIP weights in OpenAI, open_clip and timm layout through both backends, exactly.

Each source model is built by its own library at random init (then every tensor is perturbed, so a swapped or
mis-mapped tensor shows), saved in its layout, loaded through soundact, and its [CLS] output compared. A tiny
CLIP tower (TinyCLIP's ViT-XS/16: 256 wide, 10 blocks) keeps this fast; open_clip gets the same tower as a
config registered here. Nothing is downloaded.
"""

from __future__ import annotations

import json
import logging

import pytest
import torch
from safetensors.torch import save_file

open_clip = pytest.importorskip("open_clip")
import timm  # noqa: E402

from soundact.encoders.vision.frames import CLIP_MEAN, CLIP_STD, normalise  # noqa: E402
from soundact.encoders.weights import WeightsError  # noqa: E402
from soundact.registry import get_component  # noqa: E402

IMAGE = 32  # a 2x2 grid of 16-pixel patches
WIDTH = 256
TIMM_ARCH = "vit_xsmall_patch16_clip_224"
OC_ARCH = "soundact-test-xsmall-16"
ARCH = {"timm": TIMM_ARCH, "open_clip": OC_ARCH}
LAYOUTS = ["openai", "open_clip", "timm"]


@pytest.fixture(scope="module", autouse=True)
def _open_clip_config(tmp_path_factory):
    cfg = {
        "embed_dim": 64,
        "vision_cfg": {"image_size": IMAGE, "layers": 10, "width": WIDTH, "head_width": 64, "patch_size": 16},
        "text_cfg": {"context_length": 16, "vocab_size": 100, "width": 64, "heads": 1, "layers": 1},
    }
    path = tmp_path_factory.mktemp("open_clip_cfg") / f"{OC_ARCH}.json"
    path.write_text(json.dumps(cfg))
    open_clip.add_model_config(path)


def _perturb(model: torch.nn.Module) -> None:
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))


def _source(layout: str):
    """(state dict in ``layout``, function images -> the source's [CLS] features)."""
    torch.manual_seed(0)
    if layout == "timm":
        vit = timm.create_model(TIMM_ARCH, pretrained=False, num_classes=64, img_size=IMAGE).eval()
        _perturb(vit)
        sd = {k: v.clone() for k, v in vit.state_dict().items()}
        return sd, lambda x: vit.forward_head(vit.forward_features(x), pre_logits=True)
    model = open_clip.create_model(OC_ARCH, pretrained=None, force_quick_gelu=layout == "openai").eval()
    _perturb(model)
    sd = {k: v.clone() for k, v in model.state_dict().items()}
    if layout == "openai":  # the entries OpenAI's own files carry beside the weights
        sd.update(input_resolution=torch.tensor(IMAGE), context_length=torch.tensor(16), vocab_size=torch.tensor(100))
    visual = model.visual
    proj = visual.proj

    def cls_token(x):
        visual.proj = None  # the features before CLIP's projection
        try:
            return visual(x)
        finally:
            visual.proj = proj

    return sd, cls_token


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    out = {}
    for layout in LAYOUTS:
        sd, fn = _source(layout)
        folder = tmp_path_factory.mktemp(layout)
        save_file(sd, str(folder / "weights.safetensors"))
        torch.save(sd, str(folder / "weights.pt"))
        out[layout] = (folder, fn)
    return out


def _encoder(backend: str, image_size: int = IMAGE, **params):
    cls = get_component("vision_encoder", "clip_vit")
    p = cls.Params.model_validate({"backend": backend, "architecture": ARCH[backend], **params})
    return cls(p, out_dim=WIDTH, image_size=image_size, n_frames=1).eval()


def _images(size: int = IMAGE) -> torch.Tensor:
    return torch.rand(3, 1, 3, size, size, generator=torch.Generator().manual_seed(1))


@pytest.mark.parametrize("fmt", ["safetensors", "pt"])
@pytest.mark.parametrize("backend", ["timm", "open_clip"])
@pytest.mark.parametrize("layout", LAYOUTS)
def test_each_layout_loads_exactly_through_each_backend(sources, layout, backend, fmt, caplog):
    folder, reference = sources[layout]
    with caplog.at_level(logging.INFO, logger="soundact"):
        enc = _encoder(backend, weights=str(folder / f"weights.{fmt}"), quick_gelu=layout == "openai")
    x = _images()
    with torch.no_grad():
        got = enc(x)[:, 0]
        want = reference(normalise(x.flatten(0, 1), CLIP_MEAN, CLIP_STD))
    assert got.shape == want.shape == (3, WIDTH)
    assert (got - want).abs().max().item() < 1e-5
    # the projection is dropped on purpose and said so; nothing says "random"
    dropped = "head.weight, head.bias" if layout == "timm" else "visual.proj"
    assert f"dropped the joint-embedding projection ({dropped})" in caplog.text
    if layout != "timm":
        assert "text tower" in caplog.text
    assert "randomly initialised" not in caplog.text


@pytest.mark.parametrize("backend", ["timm", "open_clip"])
def test_openai_weights_need_quick_gelu_and_the_activation_matters(sources, backend):
    folder, _ = sources["openai"]
    with pytest.raises(WeightsError, match=r"OpenAI's CLIP checkpoint, trained with QuickGELU.*quick_gelu: true") as e:
        _encoder(backend, weights=str(folder / "weights.safetensors"))
    assert "weights.safetensors" in str(e.value)
    # the tolerance above can tell the activations apart: GELU weights through a QuickGELU model differ
    folder, reference = sources["open_clip"]
    enc = _encoder(backend, weights=str(folder / "weights.safetensors"), quick_gelu=True)
    x = _images()
    with torch.no_grad():
        diff = enc(x)[:, 0] - reference(normalise(x.flatten(0, 1), CLIP_MEAN, CLIP_STD))
    assert diff.abs().max().item() > 1e-3


def test_both_backends_agree_at_another_image_size(sources):
    """Position embeddings are resampled to the encoder's image size, the same way in both backends."""
    folder, _ = sources["timm"]
    x = _images(48)
    with torch.no_grad():
        a = _encoder("timm", image_size=48, weights=str(folder / "weights.pt"))(x)
        b = _encoder("open_clip", image_size=48, weights=str(folder / "weights.pt"))(x)
    assert a.shape == (3, 1, WIDTH)
    assert (a - b).abs().max().item() < 1e-5


@pytest.mark.parametrize("backend", ["timm", "open_clip"])
def test_a_folder_holding_one_file_is_accepted_and_ambiguous_folders_are_not(sources, tmp_path, backend, caplog):
    folder, reference = sources["open_clip"]
    one = tmp_path / "one"
    one.mkdir()
    (one / "model.safetensors").write_bytes((folder / "weights.safetensors").read_bytes())
    (one / "config.json").write_text("{}")  # not a weights file: ignored
    with caplog.at_level(logging.INFO, logger="soundact"):
        enc = _encoder(backend, weights=str(one))
    assert "using model.safetensors" in caplog.text
    x = _images()
    with torch.no_grad():
        assert (enc(x)[:, 0] - reference(normalise(x.flatten(0, 1), CLIP_MEAN, CLIP_STD))).abs().max() < 1e-5
    (one / "model.pt").write_bytes((folder / "weights.pt").read_bytes())
    with pytest.raises(WeightsError, match=r"holds 2 weights files \(model.pt, model.safetensors\): name one"):
        _encoder(backend, weights=str(one))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(WeightsError, match=r"'.*empty' holds no weights file"):
        _encoder(backend, weights=str(empty))


@pytest.mark.parametrize("backend", ["timm", "open_clip"])
def test_wrong_files_are_explained(sources, tmp_path, backend):
    # not a CLIP ViT at all: a ResNet's weights
    resnet = timm.create_model("resnet18", pretrained=False, num_classes=0)
    save_file(dict(resnet.state_dict()), str(tmp_path / "resnet.safetensors"))
    with pytest.raises(WeightsError, match=r"resnet.safetensors' is not a CLIP ViT.*its keys: bn1.bias"):
        _encoder(backend, weights=str(tmp_path / "resnet.safetensors"))
    # a CLIP tower with one block too few and a stray tensor: both named, the file too
    folder, _ = sources["timm"]
    sd = torch.load(str(folder / "weights.pt"), weights_only=True)
    sd = {k: v for k, v in sd.items() if not k.startswith("blocks.9.")}
    sd["extra.weight"] = torch.zeros(3)
    save_file(sd, str(tmp_path / "short.safetensors"))
    with pytest.raises(WeightsError) as e:
        _encoder(backend, weights=str(tmp_path / "short.safetensors"))
    msg = str(e.value)
    assert "short.safetensors' does not fit the architecture" in msg
    assert "12 missing keys" in msg and "and 7 more" in msg and "1 unexpected keys (extra.weight)" in msg
    # another width: the shapes are named
    wide = timm.create_model("vit_medium_patch16_clip_224", pretrained=False, num_classes=0, img_size=IMAGE)
    save_file(dict(wide.state_dict()), str(tmp_path / "wide.safetensors"))
    with pytest.raises(WeightsError, match=r"tensors have other shapes \(.*model \[.*256.*\], file \[.*512"):
        _encoder(backend, weights=str(tmp_path / "wide.safetensors"))
    # not a weights file, a TorchScript archive, a missing file
    (tmp_path / "junk.bin").write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match=r"cannot read weights file '.*junk.bin'"):
        _encoder(backend, weights=str(tmp_path / "junk.bin"))
    torch.jit.save(torch.jit.trace(torch.nn.Linear(2, 2), torch.zeros(1, 2)), str(tmp_path / "ViT-B-16.pt"))
    with pytest.raises(WeightsError, match=r"TorchScript archive.*torch.jit.load\('ViT-B-16.pt'"):
        _encoder(backend, weights=str(tmp_path / "ViT-B-16.pt"))
    with pytest.raises(WeightsError, match=r"'.*absent.safetensors' does not exist"):
        _encoder(backend, weights=str(tmp_path / "absent.safetensors"))


@pytest.mark.parametrize("backend", ["timm", "open_clip"])
def test_random_init_says_so_in_one_warning(backend, caplog):
    with caplog.at_level(logging.INFO):
        _encoder(backend)
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.getMessage() for r in warnings] == [
        "clip_vit is randomly initialised (no `weights` file in its params): it trains from scratch"
    ]


def test_a_policy_checkpoint_needs_neither_its_clip_file_nor_warns(tmp_path, caplog):
    """The checkpoint holds every weight, so rebuilding it reads no pretrained file (it may be on another
    machine) and says nothing about random initialisation."""
    from soundact.checkpoint import load_policy, save_policy
    from soundact.policy import SoundActPolicy
    from soundact.specs import load_spec

    vit = timm.create_model(TIMM_ARCH, pretrained=False, num_classes=0, img_size=IMAGE)
    _perturb(vit)
    save_file({k: v.clone() for k, v in vit.state_dict().items()}, str(tmp_path / "clip.safetensors"))
    spec = load_spec({
        "name": "tiny_clip", "width": WIDTH, "observation": {"n_obs_steps": 1, "image_size": IMAGE},
        "action": {"horizon": 8, "n_action_steps": 4},
        "vision_encoder": {"name": "clip_vit", "params": {"architecture": TIMM_ARCH,
                                                          "weights": str(tmp_path / "clip.safetensors")}},
        "fusion": {"name": "concat", "params": {}}, "head": {"name": "mlp", "params": {}},
    })
    policy = SoundActPolicy(spec).eval()
    save_policy(tmp_path / "model.safetensors", policy)
    (tmp_path / "clip.safetensors").unlink()
    with caplog.at_level(logging.DEBUG, logger="soundact"):
        again = load_policy(tmp_path / "model.safetensors")
    assert "randomly initialised" not in caplog.text and "not read" in caplog.text
    x = _images()
    with torch.no_grad():
        assert torch.equal(again.vision(x), policy.vision(x))
    # building the spec itself still needs the file
    with pytest.raises(ValueError, match="clip.safetensors' does not exist"):
        SoundActPolicy(spec)
