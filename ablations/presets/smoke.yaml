# smoke: tests and CI, about a minute per stage. Scale only.
demos: {tasks: [stack_blocks], episodes_per_task: 5, workers: 2}
train: {steps: 300, batch_size: 8, checkpoint_every: 100}
eval: {episodes: 5, repeats: 1, perturbations: [distractor], workers: 2}
