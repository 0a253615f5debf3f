#!/usr/bin/env python
"""LeRobot's side of ``soundact bench --lerobot PYTHON``: LeRobot 0.4.4's DiffusionPolicy, timed at a given size.

Runs inside LeRobot's own environment (it pins its own torch), so it must not import soundact:

    PYTHON lerobot_probe.py --config '{"image_size": 212, "train_batch": 64, "repeats": 3}'

Every config key has the default of the side-by-side configuration (ResNet-18 GroupNorm at 212 px, 2
observation steps, UNet 256/512/1024 k5 g8, DDIM 16 of 100, 7-d state and action, batch 64), so ``--config '{}'``
is the full run. The policy is built at random init (no hub, no pretrained backbone) and measured on ``device``
(``cpu``, the default, ``cuda`` or ``cuda:N``) in fp32 under ``torch.set_num_threads(threads)``:

- one action chunk at batch 1: LeRobot's preprocessor (mean/std normalisation), ``DiffusionModel.generate_actions``
  (what ``predict_action_chunk`` calls once the observation queue is stacked) and the postprocessor; also its two
  parts alone: the conditioning (ResNet + spatial softmax + state, ``_prepare_global_conditioning``) and the
  denoising loop (``conditional_sample``: every UNet step and scheduler update);
- one training step at ``train_batch`` (0: none, the chunk only): preprocessor, forward loss, backward, gradient clipping at 10 (as LeRobot's
  ``update_policy``), AdamW step with LeRobot's preset hyper-parameters, zero_grad.

Medians over ``repeats`` after ``warmup`` untimed calls. Stdout gets exactly one JSON line; everything else
(LeRobot's own logging included) goes to stderr. Exit codes: 2 bad config, 3 LeRobot not importable, 1 the
build or a measurement failed.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import json
import re
import statistics
import sys
import time

EXPECTED_LEROBOT = "0.4.4"

# key -> (default, kind); the defaults are the side-by-side configuration (docs/performance-lerobot.md)
FIELDS: dict[str, tuple[object, str]] = {
    "image_size": (212, "int"),
    "n_obs_steps": (2, "int"),
    "state_dim": (7, "int"),
    "action_dim": (7, "int"),
    "horizon": (16, "int"),
    "n_action_steps": (8, "int"),
    "down_dims": ([256, 512, 1024], "int_list"),
    "kernel_size": (5, "int"),
    "n_groups": (8, "int"),
    "num_inference_steps": (16, "int"),
    "num_train_timesteps": (100, "int"),
    "train_batch": (64, "int0"),
    "repeats": (3, "int"),
    "warmup": (1, "int0"),
    "threads": (2, "int"),
    "device": ("cpu", "device"),
}

# ImageNet colour statistics: the normalisation soundact's ResNet applies, so both sides do the same work
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ProbeError(Exception):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def parse_config(text: str) -> dict:
    """The config JSON, defaults filled in, every value checked; a ProbeError (code 2) names what is wrong."""
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProbeError(f"--config is not valid JSON ({exc.msg} at char {exc.pos}): {text[:200]!r}", 2) from exc
    if not isinstance(raw, dict):
        raise ProbeError(f"--config must be a JSON object, got {type(raw).__name__}", 2)
    unknown = sorted(set(raw) - set(FIELDS))
    if unknown:
        raise ProbeError(f"--config: unknown field(s) {unknown}; expected a subset of {sorted(FIELDS)}", 2)
    cfg: dict = {}
    for key, (default, kind) in FIELDS.items():
        v = raw.get(key, default)
        if kind == "device":
            if not isinstance(v, str) or not (v in ("cpu", "cuda") or re.fullmatch(r"cuda:\d+", v)):
                raise ProbeError(f"--config field '{key}': expected \"cpu\", \"cuda\" or \"cuda:N\", got {v!r}", 2)
        elif kind == "int_list":
            if not isinstance(v, list) or not v or not all(_is_int(d) and d > 0 for d in v):
                raise ProbeError(f"--config field '{key}': expected a non-empty list of positive ints, got {v!r}", 2)
            v = list(v)
        else:
            low = 0 if kind == "int0" else 1
            if not _is_int(v) or v < low:
                raise ProbeError(f"--config field '{key}': expected an int >= {low}, got {v!r}", 2)
        cfg[key] = v
    # checks LeRobot would make later, or fail on obscurely, stated here with the field names
    factor = 2 ** len(cfg["down_dims"])
    if cfg["horizon"] % factor:
        raise ProbeError(f"--config: horizon ({cfg['horizon']}) must be a multiple of 2**len(down_dims) = {factor} "
                         "(the UNet halves the time axis per level)", 2)
    bad = [d for d in cfg["down_dims"] if d % cfg["n_groups"]]
    if bad:
        raise ProbeError(f"--config: n_groups ({cfg['n_groups']}) must divide every down_dims entry; it does not "
                         f"divide {bad}", 2)
    if cfg["kernel_size"] % 2 == 0:
        raise ProbeError(f"--config field 'kernel_size': expected an odd int (length-preserving), got "
                         f"{cfg['kernel_size']}", 2)
    if cfg["n_action_steps"] > cfg["horizon"] - cfg["n_obs_steps"] + 1:
        raise ProbeError(f"--config: n_action_steps ({cfg['n_action_steps']}) must be <= horizon - n_obs_steps + 1 "
                         f"= {cfg['horizon'] - cfg['n_obs_steps'] + 1}", 2)
    if cfg["num_inference_steps"] > cfg["num_train_timesteps"]:
        raise ProbeError(f"--config: num_inference_steps ({cfg['num_inference_steps']}) cannot exceed "
                         f"num_train_timesteps ({cfg['num_train_timesteps']})", 2)
    if cfg["image_size"] < 32:
        raise ProbeError(f"--config field 'image_size': a ResNet-18 needs at least 32 px, got {cfg['image_size']}", 2)
    return cfg


def import_lerobot() -> dict:
    """LeRobot's pieces, or a ProbeError (code 3) saying this interpreter does not have them."""
    try:
        import torch
        from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
        from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors
        from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_IMAGES, OBS_STATE
    except Exception as exc:  # ImportError, or a dependency failing at import time
        raise ProbeError(f"lerobot is not importable in this interpreter ({sys.executable}): "
                         f"{type(exc).__name__}: {exc}. See docs/performance-lerobot.md for the environment.", 3) from exc
    return dict(torch=torch, FeatureType=FeatureType, NormalizationMode=NormalizationMode, PolicyFeature=PolicyFeature,
                DiffusionConfig=DiffusionConfig, DiffusionPolicy=DiffusionPolicy,
                make_processors=make_diffusion_pre_post_processors,
                ACTION=ACTION, OBS_IMAGE=OBS_IMAGE, OBS_IMAGES=OBS_IMAGES, OBS_STATE=OBS_STATE)


def build(lr: dict, cfg: dict):
    """DiffusionPolicy at the config's architecture, with its pre/post processors and mean/std statistics."""
    torch, FT, NM, PF = lr["torch"], lr["FeatureType"], lr["NormalizationMode"], lr["PolicyFeature"]
    s = cfg["image_size"]
    config = lr["DiffusionConfig"](
        n_obs_steps=cfg["n_obs_steps"],
        horizon=cfg["horizon"],
        n_action_steps=cfg["n_action_steps"],
        input_features={lr["OBS_IMAGE"]: PF(type=FT.VISUAL, shape=(3, s, s)),
                        lr["OBS_STATE"]: PF(type=FT.STATE, shape=(cfg["state_dim"],))},
        output_features={lr["ACTION"]: PF(type=FT.ACTION, shape=(cfg["action_dim"],))},
        # mean/std everywhere: the same arithmetic as soundact's normaliser (LeRobot's default min/max costs the same)
        normalization_mapping={"VISUAL": NM.MEAN_STD, "STATE": NM.MEAN_STD, "ACTION": NM.MEAN_STD},
        vision_backbone="resnet18",
        pretrained_backbone_weights=None,  # random init: nothing is downloaded
        use_group_norm=True,
        resize_shape=None,
        crop_shape=None,  # no crop: the backbone sees the whole image, as soundact's does
        down_dims=tuple(cfg["down_dims"]),
        kernel_size=cfg["kernel_size"],
        n_groups=cfg["n_groups"],
        noise_scheduler_type="DDIM",
        num_train_timesteps=cfg["num_train_timesteps"],
        num_inference_steps=cfg["num_inference_steps"],
        device=cfg["device"],
        push_to_hub=False,
    )
    torch.manual_seed(0)
    policy = lr["DiffusionPolicy"](config)
    stats = {
        lr["OBS_IMAGE"]: {"mean": torch.tensor(IMAGENET_MEAN).view(3, 1, 1),
                          "std": torch.tensor(IMAGENET_STD).view(3, 1, 1)},
        lr["OBS_STATE"]: {"mean": torch.zeros(cfg["state_dim"]), "std": torch.ones(cfg["state_dim"])},
        lr["ACTION"]: {"mean": torch.zeros(cfg["action_dim"]), "std": torch.ones(cfg["action_dim"])},
    }
    pre, post = lr["make_processors"](config, dataset_stats=stats)
    return config, policy.to(cfg["device"]), pre, post


def _timed(fn, repeats: int, warmup: int, sync=lambda: None) -> list[float]:
    """``sync`` waits for a GPU's queued kernels, so each time holds the work it started."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        sync()
        t0 = time.perf_counter()
        fn()
        sync()
        out.append(time.perf_counter() - t0)
    return out


def measure(lr: dict, cfg: dict) -> dict:
    """One function on purpose: this runs inside LeRobot's environment as a script's body; the timings are taken in the order they are reported."""
    torch = lr["torch"]
    torch.set_num_threads(cfg["threads"])
    with contextlib.suppress(RuntimeError):  # only settable before the first parallel region
        torch.set_num_interop_threads(1)
    config, policy, pre, post = build(lr, cfg)
    on_gpu = cfg["device"].startswith("cuda")
    sync = (lambda: torch.cuda.synchronize(cfg["device"])) if on_gpu else (lambda: None)
    img, st, act, imgs = lr["OBS_IMAGE"], lr["OBS_STATE"], lr["ACTION"], lr["OBS_IMAGES"]
    s, t, reps, warm = cfg["image_size"], cfg["n_obs_steps"], cfg["repeats"], cfg["warmup"]
    g = torch.Generator().manual_seed(0)

    def stacked(batch: dict) -> dict:
        # what DiffusionPolicy.forward / predict_action_chunk do: cameras stacked under observation.images
        batch = dict(batch)
        batch[imgs] = torch.stack([batch[k] for k in config.image_features], dim=-4)
        return batch

    # (a) one chunk at batch 1, in eval mode
    policy.eval()
    obs = {img: torch.rand(1, t, 3, s, s, generator=g), st: torch.randn(1, t, cfg["state_dim"], generator=g)}

    def chunk():
        return post(policy.diffusion.generate_actions(stacked(pre(obs))))

    with torch.no_grad():
        chunk_s = _timed(chunk, reps, warm, sync)
        ready = stacked(pre(obs))  # its preprocessor moves the batch to the policy's device
        vision_s = _timed(lambda: policy.diffusion._prepare_global_conditioning(ready), reps, warm, sync)
        cond = policy.diffusion._prepare_global_conditioning(ready)
        unet_s = _timed(lambda: policy.diffusion.conditional_sample(1, global_cond=cond), reps, warm, sync)
        n_out = tuple(chunk().shape)
    if n_out != (1, cfg["n_action_steps"], cfg["action_dim"]):
        raise RuntimeError(f"a chunk has shape {list(n_out)}, expected [1, {cfg['n_action_steps']}, {cfg['action_dim']}]")

    chunk_ms = [1e3 * x for x in chunk_s]
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    out = {
        "lerobot_version": importlib.metadata.version("lerobot"),
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "precision": "fp32",
        "device": cfg["device"],
        "chunk_shape": list(n_out),
        "chunk_ms": [round(x, 2) for x in chunk_ms],
        "chunk_ms_median": round(statistics.median(chunk_ms), 2),
        "vision_ms_median": round(1e3 * statistics.median(vision_s), 2),
        "unet_ms_median": round(1e3 * statistics.median(unet_s), 2),
        "unet_step_ms_median": round(1e3 * statistics.median(unet_s) / cfg["num_inference_steps"], 2),
        "params_unet": count(policy.diffusion.unet),
        "params_vision": count(policy.diffusion.rgb_encoder),
        "params_total": count(policy),
        "config": cfg,
    }
    if not cfg["train_batch"]:
        return out

    # (b) one training step at train_batch
    policy.train()
    b = cfg["train_batch"]
    data = {img: torch.rand(b, t, 3, s, s, generator=g), st: torch.randn(b, t, cfg["state_dim"], generator=g),
            act: torch.randn(b, cfg["horizon"], cfg["action_dim"], generator=g),
            "action_is_pad": torch.zeros(b, cfg["horizon"], dtype=torch.bool)}
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=config.optimizer_lr, betas=tuple(config.optimizer_betas),
                            eps=config.optimizer_eps, weight_decay=config.optimizer_weight_decay)

    # on a GPU the batch is moved there once, outside the timed steps, as soundact's side starts on the device
    moved = pre(data) if on_gpu else None

    def train_step():
        loss, _ = policy.forward(moved if moved is not None else pre(data))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        opt.zero_grad(set_to_none=True)
        if not torch.isfinite(loss):
            raise RuntimeError(f"the training loss is not finite: {loss.item()}")

    train_s = _timed(train_step, reps, warm, sync)  # the warm-up also allocates AdamW's state
    train_med = statistics.median(train_s)
    out.update({
        "train_step_s": [round(x, 4) for x in train_s],
        "train_step_s_median": round(train_med, 4),
        "train_samples_per_s": round(b / train_med, 3),
    })
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="{}", help="JSON object; keys: " + ", ".join(FIELDS))
    args = ap.parse_args(argv)
    stdout = sys.stdout
    try:
        cfg = parse_config(args.config)
        # LeRobot and its dependencies may print; only the result line may reach stdout
        with contextlib.redirect_stdout(sys.stderr):
            lr = import_lerobot()
            version = importlib.metadata.version("lerobot")
            if version != EXPECTED_LEROBOT:
                print(f"lerobot_probe: warning: built for lerobot {EXPECTED_LEROBOT}, this is {version}; "
                      "config fields may differ", file=sys.stderr)
            try:
                result = measure(lr, cfg)
            except ProbeError:
                raise
            except Exception as exc:
                raise ProbeError(f"building or timing LeRobot's DiffusionPolicy failed: {type(exc).__name__}: {exc}",
                                 1) from exc
    except ProbeError as exc:
        print(f"lerobot_probe: {exc}", file=sys.stderr)
        return exc.code
    stdout.write(json.dumps(result) + "\n")
    stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
