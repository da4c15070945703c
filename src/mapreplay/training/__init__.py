"""The training program: its config, the loop (Algorithm 1), checkpoints, evaluation, the run folder,
its lock, TensorBoard and batch diversity."""
