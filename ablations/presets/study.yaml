# study: the paper's claims on our suite in at most 2 h on a 2-core CPU. Scale only; quick's recipe (chosen on validation seeds). Sized by the paired 95% CI half-width h = 1.96 sqrt(d / n) at quick's discordance d = 0.4: n >= 154 pairs for h = 10 (full vs wo_cib on the dark-object trio stack_cups, setup_chess, meat_off_grill) and 107 for h = 12 (others); 3 training seeds x 25 episodes give 225 and 300 pairs (achieved half-widths: docs/RESULTS.md).
# cost (benchmarks/preset_cost.py, one thread of this 2-core CPU at load 11: docs/results/device/preset_cost.json):
# 18 policies x 2400 steps at 1.3 s/step = 15 core-hours of training, 2808 episodes at 8.2 s = 6.4 h; GPU: no GPU
# step measured.
extends: quick
demos: {tasks: [stack_cups, setup_chess, meat_off_grill, open_drawer]}
# three training seeds (policies, not repeats of one policy: the CIs resample seeds, then episodes)
train: {seeds: [0, 1, 2]}
# 25 episodes per task and seed on the RLBench-style suite; 4 per task, setting and seed on two COLOSSEUM settings
eval: {episodes: 25, colosseum_episodes: 4, repeats: 1}
