"""The LeRobot config of a soundact policy <-> its soundact spec: plain functions over dicts and the spec, no LeRobot.

The soundact spec is the one source of truth for the policy: its architecture, observation window, action chunk
and training settings. LeRobot's own fields either repeat what the spec says (then they must agree, or the config
is refused naming the field) or are left unset and filled in from the spec:

=====================  ==============================================  =========================================
LeRobot config field   soundact spec field                             rule
=====================  ==============================================  =========================================
``n_obs_steps``        ``observation.n_obs_steps``                     must match (None: taken from the spec)
``chunk_size``         ``action.horizon``                              must match (None: taken from the spec)
``n_action_steps``     ``action.n_action_steps``                       given: replaces the spec's (<= horizon)
input ``observation.state``  ``observation.state_dim``                 the dataset's dims >= the spec's (first used)
input image (VISUAL)   ``vision_encoder`` / ``observation.image_size``  needed if the spec has a vision encoder
output ``action``      ``action.dim``                                  must match
dataset ``fps``        ``observation.control_rate``                    must match
``normalization_mapping``  (the spec's normaliser, inside the policy)  every mode must be IDENTITY
optimizer preset       ``training.lr / betas / weight_decay / grad_clip``
scheduler preset       ``training.warmup_steps`` (cosine, as soundact)
=====================  ==============================================  =========================================

Nothing here imports torch or LeRobot (soundact's own tests exercise it without either).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from typing import Any

from soundact.errors import SoundactError
from soundact.specs import PolicySpec, SpecError, dump_spec, load_spec, load_yaml_text

STATE_KEY = "observation.state"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
IDENTITY = "IDENTITY"


class PluginConfigError(SoundactError, ValueError):
    """A LeRobot config, dataset or batch that does not fit the soundact spec; the message names the field."""

    def __init__(self, problems: Sequence[tuple[str, str]], what: str = "the soundact policy for LeRobot"):
        self.problems = list(problems)
        lines = [f"{what}: {len(self.problems)} problem{'s' * (len(self.problems) != 1)}"]
        lines += [f"  {field}: {msg}" for field, msg in self.problems]
        super().__init__("\n".join(lines))


def _mode(value: Any) -> str:
    """A NormalizationMode (a str enum) or its string, as the bare mode name."""
    return str(getattr(value, "value", value)).split(".")[-1].upper()


# -- the spec ------------------------------------------------------------------------------------------------------
def compose_spec(spec: str, overlays: Sequence[str] = (), resolved_spec: str | None = None) -> PolicySpec:
    """The policy's spec: ``resolved_spec`` (the YAML a saved config.json carries) when given, so a checkpoint keeps
    its spec whatever files exist where it is loaded; otherwise ``spec`` (a built-in name or a YAML path) with
    ``overlays`` (built-in profile names, YAML paths or ``key.path=value`` strings) applied in order."""
    try:
        if resolved_spec:
            data = load_yaml_text(resolved_spec, "policy.resolved_spec")
            if not isinstance(data, dict):
                raise PluginConfigError([("policy.resolved_spec", f"must hold a spec mapping, got {type(data).__name__}")])
            return load_spec(data, source="policy.resolved_spec")
        if isinstance(overlays, str):
            raise PluginConfigError([("policy.overlays", f"must be a list of overlays, got the string {overlays!r} "
                                                         f"(write --policy.overlays='[{overlays}]')")])
        return load_spec(spec, *overlays)
    except SpecError as exc:
        where = "policy.resolved_spec" if resolved_spec else f"policy.spec {spec!r} with policy.overlays {list(overlays)}"
        raise PluginConfigError([(where, str(exc))]) from None


def check_supported(spec: PolicySpec) -> None:
    """What the LeRobot path cannot train: an audio memory carries state from step to step and trains on each
    window's history, which LeRobot's batches do not hold."""
    if spec.memory is not None and spec.memory.name != "none":
        raise PluginConfigError([("policy.spec", f"the spec {spec.name!r} has an audio memory ({spec.memory.name!r}); "
                                                 "memories are not supported through LeRobot: train it with "
                                                 "`soundact train`")])


def reconcile(spec: PolicySpec, *, n_obs_steps: int | None, chunk_size: int | None,
              n_action_steps: int | None) -> PolicySpec:
    """The spec with LeRobot's ``n_obs_steps`` / ``chunk_size`` / ``n_action_steps`` checked against it (see the
    module docstring); ``n_action_steps``, an execution setting, replaces the spec's. Returns the spec to build."""
    problems: list[tuple[str, str]] = []
    for field, value, spec_field, current in (
        ("policy.n_obs_steps", n_obs_steps, "observation.n_obs_steps", spec.observation.n_obs_steps),
        ("policy.chunk_size", chunk_size, "action.horizon", spec.action.horizon),
    ):
        if value is not None and value != current:
            problems.append((field, f"is {value}, but the spec {spec.name!r} has {spec_field} {current}: it is part "
                                    f"of the architecture; change it in the spec (an overlay '{spec_field}={value}' "
                                    f"in policy.overlays) or leave {field} unset"))
    if n_action_steps is not None and not 1 <= n_action_steps <= spec.action.horizon:
        problems.append(("policy.n_action_steps", f"must be between 1 and the action horizon "
                                                  f"{spec.action.horizon} (action.horizon), got {n_action_steps}"))
    if problems:
        raise PluginConfigError(problems)
    if n_action_steps is not None and n_action_steps != spec.action.n_action_steps:
        spec = load_spec(spec, {"action": {"n_action_steps": int(n_action_steps)}})
    return spec


def spec_text(spec: PolicySpec) -> str:
    """What ``resolved_spec`` holds in config.json: the resolved spec as YAML."""
    return dump_spec(spec)


def check_normalization(mapping: Mapping[str, Any]) -> None:
    """soundact normalises state and action itself (its normaliser lives inside the policy and every checkpoint), and
    its encoders take images in [0, 1]: LeRobot's processors must leave every feature as it is."""
    bad = [(f"policy.normalization_mapping[{k!r}]", f"is {_mode(v)}; must be IDENTITY: the soundact policy normalises "
                                                    "state and action itself (min-max to [-1, 1], fitted from the "
                                                    "dataset's stats) and takes images in [0, 1]")
           for k, v in mapping.items() if _mode(v) != IDENTITY]
    if bad:
        raise PluginConfigError(bad)


# -- training presets ----------------------------------------------------------------------------------------------
def optimizer_settings(spec: PolicySpec) -> dict[str, Any]:
    """AdamW as ``soundact train`` runs it: the spec's ``training`` section."""
    t = spec.training
    return {"lr": t.lr, "betas": tuple(t.betas), "eps": 1e-8, "weight_decay": t.weight_decay,
            "grad_clip_norm": t.grad_clip}


def scheduler_settings(spec: PolicySpec) -> dict[str, Any]:
    """diffusers' cosine schedule with the spec's warm-up (``soundact train`` caps the warm-up at half the run,
    which the policy's config cannot know: LeRobot's ``--steps`` is not passed to it)."""
    return {"name": "cosine", "num_warmup_steps": spec.training.warmup_steps}


# -- the dataset's features ----------------------------------------------------------------------------------------
def _shape(ft: Mapping[str, Any]) -> list[int]:
    return [int(s) for s in ft.get("shape") or []]


def check_features(spec: PolicySpec, inputs: Mapping[str, Mapping[str, Any]], outputs: Mapping[str, Mapping[str, Any]],
                   image_key: str | None = None) -> str | None:
    """Check LeRobot's policy features (``{key: {"type": "VISUAL" | "STATE" | ..., "shape": [...]}}``, what
    ``make_policy`` derives from the dataset) against the spec; returns the image key the policy reads (None for a
    spec without a vision encoder). Every problem is reported at once, naming the feature."""
    problems: list[tuple[str, str]] = []
    action = outputs.get(ACTION_KEY)
    if action is None:
        problems.append((f"policy.output_features[{ACTION_KEY!r}]", f"missing; outputs: {sorted(outputs) or 'none'}"))
    elif _shape(action) != [spec.action.dim]:
        problems.append((f"policy.output_features[{ACTION_KEY!r}]", f"has shape {_shape(action)}; the spec "
                                                                    f"{spec.name!r} has action.dim {spec.action.dim}"))
    state = inputs.get(STATE_KEY)
    d = spec.observation.state_dim
    if state is None:
        problems.append((f"policy.input_features[{STATE_KEY!r}]", f"missing: the spec has observation.state_dim {d}; "
                                                                  f"inputs: {sorted(inputs) or 'none'}"))
    elif len(_shape(state)) != 1 or _shape(state)[0] < d:
        problems.append((f"policy.input_features[{STATE_KEY!r}]", f"has shape {_shape(state)}; the spec needs "
                                                                  f"{d} dims (observation.state_dim; the first are used)"))
    chosen = None
    if spec.vision_encoder is not None:
        chosen, problem = _image_key(inputs, image_key)
        if problem:
            problems.append(problem)
        elif chosen is not None and len(_shape(inputs[chosen])) != 3:
            problems.append((f"policy.input_features[{chosen!r}]", f"must be an image [3, H, W], got {_shape(inputs[chosen])}"))
    if problems:
        raise PluginConfigError(problems)
    return chosen


def _image_key(inputs: Mapping[str, Mapping[str, Any]], image_key: str | None) -> tuple[str | None, tuple[str, str] | None]:
    visual = [k for k, ft in inputs.items() if _mode(ft.get("type")) == "VISUAL"]
    if image_key is not None:
        if image_key in visual:
            return image_key, None
        close = difflib.get_close_matches(image_key, visual, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        return None, ("policy.image_key", f"{image_key!r} is not an image feature of the dataset.{hint} "
                                          f"Image features: {', '.join(visual) or 'none'}")
    if not visual:
        return None, ("policy.input_features", "the spec has a vision encoder but the dataset has no image or video "
                                               f"feature (inputs: {', '.join(inputs) or 'none'})")
    if len(visual) > 1:
        return None, ("policy.image_key", f"the dataset has {len(visual)} cameras ({', '.join(visual)}); the spec sees "
                                          "one wrist camera: name it with --policy.image_key")
    return visual[0], None


def check_control_rate(spec: PolicySpec, fps: float) -> None:
    if abs(float(fps) - spec.observation.control_rate) > 1e-9:
        raise PluginConfigError([("dataset fps (meta/info.json)", f"is {fps} Hz; the spec {spec.name!r} has "
                                                                  f"observation.control_rate {spec.observation.control_rate} Hz")])


def delta_indices(spec: PolicySpec) -> tuple[list[int], list[int]]:
    """(observation, action) frame offsets LeRobot's dataset loads around each frame t: the ``n_obs_steps`` frames
    ending at t, and the ``horizon`` actions from t on (soundact's chunk starts at the current step, not, as
    LeRobot's diffusion policy's does, at the first observation)."""
    n, h = spec.observation.n_obs_steps, spec.action.horizon
    return list(range(1 - n, 1)), list(range(h))
