# study: the paper's claims on our suite in about 2 h on a 2-core CPU. Scale only; quick's recipe (chosen on validation seeds). 3 training seeds x 25 episodes; its report's design table (docs/RESULTS.md) finds more seeds with fewer episodes more powerful at this compute: docs/decisions.md, "Inference at a handful of training seeds".
# cost (benchmarks/preset_cost.py, one thread of this 2-core CPU at load 11: docs/results/device/preset_cost.json):
# 18 policies x 2400 steps at 1.3 s/step = 15 core-hours of training, 2808 episodes at 8.2 s = 6.4 h; GPU: no GPU
# step measured.
extends: quick
demos: {tasks: [stack_cups, setup_chess, meat_off_grill, open_drawer]}
# three training seeds (policies, not repeats of one policy: the CIs resample seeds, then episodes)
train: {seeds: [0, 1, 2]}
# 25 episodes per task and seed on the RLBench-style suite; 4 per task, setting and seed on two COLOSSEUM settings
eval: {episodes: 25, colosseum_episodes: 4, repeats: 1}
