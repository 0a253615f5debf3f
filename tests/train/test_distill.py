"""``soundact distill``: a diffusion teacher into a flow student of one or two steps (reflow): the student's spec and
where it came from, its start as the teacher, the coupled pairs it learns from, resuming, and the refusals."""

from __future__ import annotations

import pytest
import torch

from helpers import synthetic_store, tiny_spec
from soundact.checkpoint import load_policy
from soundact.cli import main
from soundact.heads.flow_unet import FlowUnetHead
from soundact.heads.params import FlowUnetParams
from soundact.specs import load_spec
from soundact.train.distill import DistillationError, ReflowObjective, student_spec, teacher_sampler_steps
from soundact.train.trainer import Trainer, train


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("distill")
    data = root / "d.zarr"
    synthetic_store(data)
    train(tiny_spec("ours"), data, root / "teacher", max_steps=3, progress=False)
    return root / "teacher", data


def test_the_student_spec_is_the_teacher_s_with_a_flow_head_of_the_same_unet():
    teacher = tiny_spec("ours")
    student = student_spec(teacher, 1, "runs/teacher")
    assert student.head.name == "flow_unet" and student.head.params["num_inference_steps"] == 1
    for key in ("down_dims", "kernel_size", "n_groups", "step_embed_dim"):
        assert student.head.params[key] == teacher.head.params[key]
    assert student.audio_encoder == teacher.audio_encoder and student.fusion == teacher.fusion
    assert student.name == f"{teacher.name}+distilled1"
    assert student.composed_from[-1] == "distilled from runs/teacher in 1 steps (reflow)"


def test_what_cannot_be_distilled_is_refused():
    with pytest.raises(DistillationError, match="only a diffusion head can be distilled .* 'mlp'"):
        student_spec(load_spec(tiny_spec("ours").model_dump(), {"head": {"name": "mlp", "params": {}}}), 1, "x")
    with pytest.raises(DistillationError, match=r"--steps must be an int in \[1, 100\]"):
        student_spec(tiny_spec("ours"), 0, "x")
    ddpm = load_spec(tiny_spec("ours").model_dump(), {"head": {"params": {"scheduler": "ddpm"}}})
    from soundact.policy import SoundActPolicy

    head = SoundActPolicy(ddpm).head
    with pytest.raises(DistillationError, match="the teacher samples with 'ddpm', which draws fresh noise"):
        teacher_sampler_steps(head, None)
    with pytest.raises(DistillationError, match=r"--teacher-steps must be an int in \[1, 50\], got 51"):
        teacher_sampler_steps(SoundActPolicy(tiny_spec("ours")).head, 51)


def test_reflow_pairs_teach_one_step_to_land_on_the_teacher_s_answer():
    """A fixed 'teacher' map from each noise draw to a trajectory (per conditioning code): trained on the coupled
    pairs, the student's single Euler step from a noise reproduces the map's answer for that very noise; trained on
    independent pairs (ordinary flow matching) it can only reach their average."""
    torch.manual_seed(0)
    conds = torch.eye(2, 4)
    t = torch.linspace(0, 1, 8)
    base = torch.stack([0.6 * torch.sin(3 * t), 0.4 - 0.8 * t], dim=-1)

    def teacher(z, idx):  # depends on the noise: a spread of answers, not one mean
        return (torch.where(idx[:, None, None] == 0, base, -base) + 0.3 * torch.tanh(z.mean(1, keepdim=True))).clamp(-1, 1)

    def trained(coupled: bool) -> float:
        torch.manual_seed(0)
        head = FlowUnetHead(FlowUnetParams(down_dims=[32, 64], num_inference_steps=1), action_dim=2, horizon=8,
                            cond_dim=4)
        opt = torch.optim.AdamW(head.parameters(), lr=2e-3)
        for _ in range(300):
            idx = torch.randint(0, 2, (32,))
            z = torch.randn(32, 8, 2)
            target = teacher(z if coupled else torch.randn(32, 8, 2), idx)
            loss = head.pair_loss(conds[idx], z, target)
            opt.zero_grad()
            loss.backward()
            opt.step()
        idx = torch.arange(2).repeat(16)
        z = torch.randn(32, 8, 2, generator=torch.Generator().manual_seed(5))
        out = head.sample(conds[idx], noise=z, num_inference_steps=1)
        return float(((out - teacher(z, idx)) ** 2).mean())

    coupled, independent = trained(True), trained(False)
    assert coupled < 0.5 * independent, (coupled, independent)


def test_distill_starts_from_the_teacher_checkpoints_and_resumes(teacher_run, tmp_path):
    run, data = teacher_run
    teacher = load_policy(run)
    spec = student_spec(teacher.spec, 2, str(run))
    trainer = Trainer(spec, data, tmp_path / "student", max_steps=4, progress=False, teacher=teacher)
    trainer.setup()
    t_state, s_state = teacher.state_dict(), trainer.policy.state_dict()
    assert set(t_state) == set(s_state) and all(torch.equal(t_state[k], s_state[k].cpu()) for k in t_state)
    assert isinstance(trainer.model, ReflowObjective) and not any(p.requires_grad for p in teacher.parameters())
    trainer.finish(completed=False)
    # through the command line: a resumable run, an ordinary checkpoint whose spec says how it was made
    code = main(["distill", str(run), "--steps", "2", "--out", str(tmp_path / "cli"), "--max-steps", "3",
                 "--no-progress"])
    assert code == 0
    student = load_policy(tmp_path / "cli")
    assert student.spec.head.name == "flow_unet" and "distilled from" in student.spec.composed_from[-1]
    assert main(["distill", str(run), "--steps", "2", "--out", str(tmp_path / "cli"), "--max-steps", "3",
                 "--no-progress"]) == 0  # done already: resumes at its last step and stops


def test_the_command_refuses_a_teacher_it_cannot_use(teacher_run, tmp_path, capsys):
    run, _ = teacher_run
    assert main(["distill", str(tmp_path / "nothing"), "--steps", "1", "--out", str(tmp_path / "s")]) == 2
    assert main(["distill", str(run), "--steps", "1", "--out", str(tmp_path / "s"), "--teacher-steps", "99"]) == 2
    assert "--teacher-steps must be an int in [1, 50], got 99" in capsys.readouterr().err
