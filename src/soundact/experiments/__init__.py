"""The paper's experiments on the simulator: closed-loop evaluation, the ablation matrix, the demo."""
