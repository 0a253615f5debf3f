"""Open-loop side probe: does a trained policy's first chunk head towards the clock's side?

Trains ``specs/ours.yaml`` + the CPU profile + an overlay for N steps (resuming a finished run costs nothing), then,
on the training episodes and on held-out episodes, predicts the chunk 2, 4 and 6 steps after the clock is first
heard (``clock_onset_step`` in the episode info, 0 in stores made before it was recorded) and checks
the sign of its summed sideways motion against the clock's side. Train >> held-out means the policy memorises
episodes (e.g. from the images) instead of reading the sound.

    python bench/probe_side.py NAME '{}' 600 --data runs/demo/demos.zarr --heldout runs/heldout.zarr
"""

from __future__ import annotations

import torch

from probe_config import probe_parser, train_probe  # bench/ is the script's folder, so on sys.path
from soundact.data.store import EpisodeStore
from soundact.data.windows import ObservationWindows

PROBE_STEPS = (2, 4, 6)  # steps after the onset


def side_accuracy(policy, store_path: str, max_episodes: int = 40) -> dict:
    store = EpisodeStore.open(store_path)
    spec = policy.spec
    windows = ObservationWindows(store, spec.observation, spec.action, in_memory=True)
    where = {windows.index(i): i for i in range(len(windows))}
    hits = {"left": [], "right": []}
    items, sides = [], []
    for e in range(min(max_episodes, store.num_episodes)):
        info = store.episode_info(e)
        side = info["clock_side"]
        for t in (info.get("clock_onset_step", 0) + k for k in PROBE_STEPS):
            if (e, t) in where:
                items.append(where[(e, t)])
                sides.append(side)
    batch = [windows[i] for i in items]
    obs = {k: torch.stack([b[k] for b in batch]) for k in ("image", "state", "audio") if k in batch[0]}
    policy.eval()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        chunk = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    dy = chunk[:, : spec.action.n_action_steps, 1].sum(1)
    for side, v in zip(sides, dy.tolist()):
        hits[side].append((v > 0) == (side == "left"))
    return {s: round(sum(h) / max(1, len(h)), 2) for s, h in hits.items()}


def main() -> None:
    ap = probe_parser(__doc__)
    ap.add_argument("--heldout", required=True)
    ap.add_argument("--eval", action="store_true", help="also run the closed-loop in-distribution evaluation")
    a = ap.parse_args()
    result, policy = train_probe(a)
    line = (f"{a.name}: {result.steps} steps, {result.seconds:.0f} s; side accuracy train "
            f"{side_accuracy(policy, a.data)} held-out {side_accuracy(policy, a.heldout)}")
    if a.eval:
        from soundact.experiments.evaluate import evaluate
        report = evaluate(policy, "in_distribution", image_size=64, progress=False)
        line += f"; SR {report.sr:.2f} PSR {report.psr:.2f}"
    print(line, flush=True)


if __name__ == "__main__":
    main()
