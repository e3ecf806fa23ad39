# tests: the smallest study that runs every stage (the integration tests' scale: seconds per stage). Scale only.
extends: smoke
demos: {episodes_per_task: 2}
train: {steps: 4, checkpoint_every: 2, warmup_steps: 1, success_check_every: 0}
eval: {episodes: 2, repeats: 1, workers: 1, suites: [rlbench], max_actions: 3}
replay: {checkers: none}
