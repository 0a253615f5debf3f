"""What a CUDA run goes through, checked without a GPU: the device choices, the scheduler kept on the host, bf16
only on GPUs with bf16 tensor cores, the process-to-GPU binding under torchrun, and (with a CUDA build of torch)
the policy's forward on fake CUDA tensors, where any tensor left on the CPU raises."""

from __future__ import annotations

from unittest import mock

import pytest
import torch

from helpers import tiny_spec
from soundact import precision as prec
from soundact.heads.diffusion_unet import DiffusionUnetHead
from soundact.train import trainer as trainer_mod


# -- the scheduler stays on the CPU ------------------------------------------------------------------
class _Stop(Exception):
    pass


@pytest.mark.parametrize("reference", [False, True])
def test_sampling_keeps_the_scheduler_on_the_host(reference, monkeypatch):
    """diffusers indexes its tables with the timesteps and compares them in Python: on a GPU every such read would
    wait for the queue, so the sampler is made on the CPU whatever the conditioning's device (here "meta", which
    stands for any device that is not the CPU; sampling stops once the sampler is asked for)."""
    torch.manual_seed(0)
    head = DiffusionUnetHead({"down_dims": [16, 32], "kernel_size": 3, "n_groups": 4, "step_embed_dim": 16},
                             action_dim=2, horizon=8, cond_dim=5)
    asked: list[torch.device] = []

    def make_sampler(n=None, device=None):
        asked.append(torch.device(device if device is not None else "cpu"))
        raise _Stop

    monkeypatch.setattr(head, "make_sampler", make_sampler)
    with pytest.raises(_Stop):
        head.sample(torch.zeros(1, 5, device="meta"), reference=reference)
    assert asked == [torch.device("cpu")]


# -- bf16 only where the GPU has it --------------------------------------------------------------------
@pytest.mark.parametrize("capability, name, expected", [
    ((9, 0), "NVIDIA H100 80GB HBM3", True),
    ((8, 0), "NVIDIA A100-SXM4-40GB", True),
    ((7, 0), "Tesla V100-SXM2-16GB", False),
    ((7, 5), "Tesla T4", False),
])
def test_auto_picks_bf16_only_on_gpus_with_bf16_tensor_cores(capability, name, expected, monkeypatch):
    asked: list[int] = []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda d=None: asked.append(d) or capability)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda d=None: name)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)  # torch's says yes where emulated
    ok, reason = prec.native_bf16("cuda:1")
    assert ok is expected and name in reason and f"sm_{capability[0]}{capability[1]}" in reason
    assert asked == [1]  # the device asked about, not the current one
    assert prec.choose_precision("auto", "cuda:1").precision == ("bf16" if expected else "fp32")


def test_no_cuda_device_means_no_bf16_on_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    ok, reason = prec.native_bf16("cuda")
    assert not ok and "no CUDA device" in reason


# -- one GPU per process under torchrun ----------------------------------------------------------------
def test_each_torchrun_process_trains_on_its_own_gpu(monkeypatch):
    from soundact.errors import TrainingError

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 4)
    assert trainer_mod.training_device(None, local_rank=1, distributed=True) == torch.device("cuda", 1)
    assert trainer_mod.training_device("cuda", local_rank=3, distributed=True) == torch.device("cuda", 3)
    assert trainer_mod.training_device("cuda:2", local_rank=3, distributed=True) == torch.device("cuda", 2)
    assert trainer_mod.training_device("cuda", local_rank=0, distributed=False) == torch.device("cuda", 0)
    assert trainer_mod.training_device("cpu", local_rank=1, distributed=True) == torch.device("cpu")
    with pytest.raises(TrainingError, match="sees 4 CUDA device"):
        trainer_mod.training_device("cuda:7", local_rank=0, distributed=False)
    with pytest.raises(TrainingError, match="not a device name"):
        trainer_mod.training_device("gpu", local_rank=0, distributed=False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)  # a scheduler shows each process one GPU
    assert trainer_mod.training_device("cuda", local_rank=1, distributed=True) == torch.device("cuda", 0)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert trainer_mod.training_device(None, local_rank=1, distributed=True) == torch.device("cpu")
    with pytest.raises(TrainingError, match="sees no CUDA device"):
        trainer_mod.training_device("cuda", local_rank=0, distributed=False)
    monkeypatch.setattr(torch.version, "cuda", None)  # a CPU-only build of torch says so, not "no device"
    with pytest.raises(TrainingError, match="built without CUDA"):
        trainer_mod.training_device("cuda", local_rank=0, distributed=False)


def test_setup_binds_the_gpu_before_the_process_group(monkeypatch, tmp_path):
    """NCCL's object collectives (the checkpoint's RNG gather) use the current device: without the binding every
    rank would put its tensors on GPU 0."""
    events: list[tuple] = []
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "set_device", lambda d: events.append(("set_device", torch.device(d))))
    monkeypatch.setattr(torch.distributed, "is_initialized", lambda: False)

    def init(**kwargs):
        events.append(("init_process_group", kwargs))
        raise _Stop

    monkeypatch.setattr(torch.distributed, "init_process_group", init)
    t = trainer_mod.Trainer(tiny_spec("ours"), tmp_path / "data", tmp_path / "run", progress=False)
    with pytest.raises(_Stop):
        t.setup()
    assert events == [("set_device", torch.device("cuda", 1)),
                      ("init_process_group", {"backend": "nccl", "device_id": torch.device("cuda", 1)})]


# -- the forward on fake CUDA tensors ------------------------------------------------------------------
def _cuda_bf16_autocast():
    # autocast refuses "cuda" without a GPU; it is built with the two checks patched and entered later
    with mock.patch("torch.cuda.is_available", return_value=True), \
            mock.patch("torch.cuda.is_bf16_supported", return_value=True):
        return torch.autocast("cuda", dtype=torch.bfloat16)


CUDA_BUILD = pytest.mark.skipif(not torch.backends.cuda.is_built(), reason="needs a CUDA build of torch (not a GPU)")


def _forward_on_fake_cuda(name: str, monkeypatch) -> tuple[torch.Tensor, torch.Tensor]:
    """The training loss and one planned denoising step of a tiny ``name`` policy moved to a fake GPU. Fake
    tensors carry a device and refuse to mix a CPU tensor into a CUDA one, as a GPU would. No default device is
    set, so a tensor the code makes without ``device=`` lands on the CPU and is caught. Left out: the
    augmentations (they draw their randomness on the host on purpose) and the finite check (it reads a value)."""
    from torch._subclasses.fake_tensor import FakeTensorMode

    import soundact.policy as policy_mod

    monkeypatch.setattr(policy_mod, "all_finite", lambda t: True)  # a fake tensor has no values to check
    spec = tiny_spec(name)
    torch.manual_seed(0)
    policy = policy_mod.SoundActPolicy(spec)
    o, a = spec.observation, spec.action
    policy.normalizer.fit({"state": torch.randn(8, o.state_dim), "action": torch.randn(8, a.dim)})
    policy.audio_augment = torch.nn.ModuleList()
    policy.vision_augment = torch.nn.ModuleList()
    with FakeTensorMode(allow_non_fake_inputs=True):
        policy = policy.to("cuda")
        batch = {"state": torch.randn(2, o.n_obs_steps, o.state_dim, device="cuda"),
                 "action": torch.randn(2, a.horizon, a.dim, device="cuda")}
        if spec.vision_encoder is not None:
            batch["image"] = torch.rand(2, o.n_obs_steps, 3, o.image_size, o.image_size, device="cuda")
        if spec.audio_encoder is not None:
            batch["audio"] = torch.randn(2, o.audio_channels, o.audio_samples, device="cuda")
        with _cuda_bf16_autocast():
            loss = policy.compute_loss(batch)
            cond = policy.encode(batch)
        with torch.no_grad(), _cuda_bf16_autocast():
            plan = policy.head.unet.plan(torch.arange(a.horizon - 1, -1, -1, device="cuda"), cond)
            out = policy.head._denoise(torch.randn(2, a.horizon, a.dim, device="cuda"), plan[0])
    return loss, out


@CUDA_BUILD
@pytest.mark.parametrize("name", ["ours", "log_mel", "mag_phase_4ch", "ours_tokens", "av_mono", "vision_only"])
def test_the_training_forward_and_a_denoising_step_stay_on_cuda(name, monkeypatch):
    loss, out = _forward_on_fake_cuda(name, monkeypatch)
    assert loss.device.type == "cuda" and out.device.type == "cuda" and out.dtype == torch.float32


@CUDA_BUILD
def test_the_fake_cuda_forward_catches_a_tensor_made_without_its_device(monkeypatch):
    """The check above can fail: a normaliser that makes a tensor with no ``device=`` (so on the CPU) and adds it
    to its CUDA input is caught, on the same path."""
    from soundact.normalizer import Normalizer

    real = Normalizer.normalize

    def forgets_the_device(self, key, x):
        return real(self, key, x) + torch.zeros(x.shape[-1])  # the bug: made on the default device, the CPU

    monkeypatch.setattr(Normalizer, "normalize", forgets_the_device)
    with pytest.raises(Exception, match="(found at least two devices|found two different devices)"):
        _forward_on_fake_cuda("ours", monkeypatch)


# -- evaluation runs where training ran ----------------------------------------------------------------
def test_a_matrix_task_evaluates_on_the_device_it_trained_on(monkeypatch, tmp_path):
    """With no --device a task trains on its GPU when it has one (as training does by default); it must then
    evaluate there too, not fall back to the CPU (a paper-size ViT is ~100x slower there)."""
    from types import SimpleNamespace

    from soundact.experiments import tasks as ablate  # the task a worker runs (trains, loads, evaluates)

    seen: dict[str, list] = {"train": [], "load": [], "eval": []}
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)

    class Result:
        steps, final_loss = 3, 0.5

    class Report:
        def to_json(self):
            return {"episodes": [{"seed": 7, "success": True, "precise_success": False}]}

    monkeypatch.setattr(ablate, "train", lambda *a, device=None, **k: seen["train"].append(device) or Result())
    monkeypatch.setattr(ablate, "load_policy", lambda path, device=None: seen["load"].append(device) or object())
    monkeypatch.setattr(ablate, "evaluate", lambda policy, setting, **k: seen["eval"].append(k["device"]) or Report())
    job = ablate.EvalJob("in_distribution", "eval.json", (SimpleNamespace(seed=7, clock_side="left"),), False)
    task = ablate.MatrixTask("ours", 0, tiny_spec("ours"), "data", str(tmp_path), (job,), None, 3,
                             {"image_size": 32, "progress": False, "max_episode_steps": 5}, False)
    ablate.run_task(task)
    assert seen == {"train": ["cuda:0"], "load": ["cuda:0"], "eval": ["cuda:0"]}


def test_the_demo_evaluates_on_the_device_it_trained_on(monkeypatch, tmp_path):
    from soundact.experiments import demo
    from soundact.sim import collect as collect_mod

    seen: dict[str, list] = {"train": [], "load": [], "eval": []}
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)

    class Report:
        sr, psr, episodes = 1.0, 1.0, []

        def to_json(self):
            return {"episodes": []}

    monkeypatch.setattr(collect_mod, "collect", lambda *a, **k: None)
    monkeypatch.setattr(demo, "train", lambda *a, device=None, **k: seen["train"].append(device))
    monkeypatch.setattr(demo, "load_policy", lambda path, device=None: seen["load"].append(device) or object())
    monkeypatch.setattr(demo, "evaluate", lambda policy, setting, **k: seen["eval"].append(k["device"]) or Report())
    (tmp_path / "demo").mkdir()
    demo.run_demo(tmp_path / "demo", quick=True, progress=False)
    assert seen == {"train": ["cuda:0"], "load": ["cuda:0"], "eval": ["cuda:0"]}
