# smoke: tests and CI, about a minute per stage. Scale only.
# cost (benchmarks/preset_cost.py, one thread of this 2-core CPU at load 11: docs/results/device/preset_cost.json):
# 6 policies x 400 steps at 1.9 s/step = 1.3 core-hours of training, 108 episodes at 4.0 s = 0.1 h; GPU: no GPU
# step measured.
demos: {tasks: [meat_off_grill], episodes_per_task: 5, workers: 2}
# four closed-loop checks (one training and one validation seed, at most 6 actions each) for the diagnosis
train: {steps: 400, batch_size: 8, checkpoint_every: 100, success_check_every: 100, success_check_episodes: 1,
        success_check_max_actions: 6}
eval: {episodes: 5, repeats: 1, perturbations: [distractor], workers: 2}
