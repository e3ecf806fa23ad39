# smoke: tests and CI, about a minute per stage. Scale only.
demos: {tasks: [meat_off_grill], episodes_per_task: 5, workers: 2}
train: {steps: 400, batch_size: 8, checkpoint_every: 100}
eval: {episodes: 5, repeats: 1, perturbations: [distractor], workers: 2}
