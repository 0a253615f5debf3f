"""Real-time chunking against a delayed chunk without it, and against the synchronous runner, in closed loop.

One trained checkpoint, the same in-distribution episodes (the ten fixed and ``--fresh`` more), three ways to run
it:
- ``sync``: :class:`PolicyRunner`, the evaluation runner (the loop waits for every chunk; no delay);
- ``async``: :class:`AsyncPolicyRunner` with an injected inference delay of ``--delay-steps`` control steps (4 at
  20 Hz is 200 ms), the next chunk sampled independently of the queue it replaces;
- ``async+rtc``: the same delay, the chunk sampled with the committed actions held (real-time chunking with the
  hard mask, the runner's default);
- ``async+rtc-soft``: the same, and the previous plan beyond them followed softly (the soft mask).
For each: the success rate, and the jerk at the chunk seams. The executed actions are per-step translations, so
the jerk at step t is the second difference ``a[t] - 2 a[t-1] + a[t-2]`` (m per step^3, scaled here to mm). A seam
is the first step a chunk is used from, and with real-time chunking also the first step after its committed prefix
(where its own sampling takes over); its jerk is the larger of steps t and t+1. Reported: the median and the
largest seam jerk over all episodes, and the largest jerk away from seams, for scale. The table is printed and
written to docs/results/real-time-chunking.md with the CPU.

    python bench/real_time_chunking.py RUN [--fresh 40] [--delay-steps 4]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from soundact.benchmark.floors import cpu_label
from soundact.checkpoint import load_policy
from soundact.experiments.ablate import fresh_scenarios
from soundact.experiments.evaluate import evaluate
from soundact.experiments.stats import wilson
from soundact.runtime import AsyncPolicyRunner, PolicyRunner
from soundact.sim.scenarios import scenario_set
from soundact.sim.sounds import FS

OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "real-time-chunking.md"
RUNNERS = ("sync", "async", "async+rtc", "async+rtc-soft")


class Recorder:
    """Wraps a runner's select_action: keeps each executed action and the steps a new chunk took over."""

    def __init__(self, runner):
        self.runner, self.episodes = runner, []
        self._select = runner.select_action
        runner.select_action = self.select_action
        self._reset = runner.reset
        runner.reset = self.reset

    def reset(self):
        self._finish()
        self._reset()
        self.actions: list[np.ndarray] = []

    def select_action(self, obs, audio_rate=None):
        action = self._select(obs, audio_rate)
        self.actions.append(np.asarray(action, float))
        return action

    def _finish(self):
        if getattr(self, "actions", None):
            # where a plan meets another: the step a chunk is used from, and with real-time chunking also the step
            # after its committed prefix (where its own sampling takes over from what it was given)
            seams = {r.used_from_step for r in self.runner.records if r.used_from_step}
            seams |= {r.requested_at_step + r.committed_steps for r in self.runner.records
                      if r.used_from_step and r.committed_steps}
            seams = sorted(seams)
            self.episodes.append((np.stack(self.actions), seams))
            self.actions = []

    def jerks(self) -> tuple[np.ndarray, np.ndarray]:
        self._finish()
        at_seams, elsewhere = [], []
        for actions, seams in self.episodes:
            if len(actions) < 3:
                continue
            jerk = np.linalg.norm(actions[2:] - 2 * actions[1:-1] + actions[:-2], axis=1) * 1000  # step t = index+2
            per_step = np.zeros(len(actions))
            per_step[2:] = jerk
            seam_steps = set()
            for s in seams:
                if s >= len(actions):
                    continue  # a junction the episode ended before
                seam_steps |= {s, s + 1}
                at_seams.append(per_step[s:s + 2].max() if s + 1 < len(actions) else per_step[s])
            elsewhere += [per_step[t] for t in range(2, len(actions)) if t not in seam_steps]
        return np.array(at_seams), np.array(elsewhere)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a trained run folder (or model.safetensors)")
    ap.add_argument("--fresh", type=int, default=40, help="fresh in-distribution episodes after the ten fixed "
                    "ones (those of `soundact ablate` for training seed 0)")
    ap.add_argument("--delay-steps", type=int, default=4)
    ap.add_argument("--runners", nargs="+", default=list(RUNNERS), choices=list(RUNNERS),
                    help="which to run (the ratio column needs sync)")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()

    policy = load_policy(args.run)
    setting = "in_distribution"
    scenarios = scenario_set(setting) + fresh_scenarios(args.fresh, 0)
    rows = []
    for name in args.runners:
        if name == "sync":
            runner = PolicyRunner(policy, audio_rate=FS)
        else:
            runner = AsyncPolicyRunner(policy, audio_rate=FS, delay_steps=args.delay_steps,
                                       real_time_chunking=name != "async",
                                       rtc_mask="soft" if name.endswith("soft") else "hard")
        rec = Recorder(runner)
        try:
            report = evaluate(policy, setting, scenarios=scenarios, runner=runner, progress=False)
        finally:
            if isinstance(runner, AsyncPolicyRunner):
                runner.close()
        seams, elsewhere = rec.jerks()
        k, n = sum(e.success for e in report.episodes), len(report.episodes)
        lo, hi = wilson(k, n)
        rows.append((name, k, n, lo, hi, float(np.median(seams)), float(seams.max()), float(elsewhere.max())))
        print(rows[-1], flush=True)

    sync_max = next((r[6] for r in rows if r[0] == "sync"), float("nan"))
    lines = [
        "# Real-time chunking: seams and success with a delayed chunk",
        "",
        f"`python bench/real_time_chunking.py {args.run} --fresh {args.fresh} "
        f"--delay-steps {args.delay_steps} --runners {' '.join(args.runners)}` on {cpu_label()}.",
        f"Policy: {policy.spec.name}; {len(scenarios)} episodes of {setting} (the ten fixed, then fresh draws); "
        f"the delay: {args.delay_steps} control steps "
        f"({1000 * args.delay_steps / policy.spec.observation.control_rate:.0f} ms at "
        f"{policy.spec.observation.control_rate:g} Hz), injected in control steps, so it is the same on any CPU.",
        "",
        "| runner | SR | 95 % interval | seam jerk, median (mm/step^3) | seam jerk, largest | largest / sync's | "
        "largest jerk away from seams |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, k, n, lo, hi, med, mx, other in rows:
        lines.append(f"| {name} | {k / n:.2f} ({k}/{n}) | [{lo:.2f}, {hi:.2f}] | {med:.2f} | {mx:.2f} | "
                     f"{mx / sync_max:.2f}x | {other:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
