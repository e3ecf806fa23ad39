# study: the paper's claims on our suite in about 2 h on a 2-core CPU. Scale only; quick's recipe (chosen on validation seeds).
# 6 training seeds x 6 episodes: the design table of the 3 x 25 study (docs/RESULTS.md; docs/decisions.md, "Inference
# at a handful of training seeds") gives the most power at that study's compute with more seeds and fewer episodes.
extends: quick
demos: {tasks: [stack_cups, setup_chess, meat_off_grill, open_drawer]}
# six training seeds (policies, not repeats of one policy: the tests are paired over seeds)
train: {seeds: [0, 1, 2, 3, 4, 5]}
# 6 episodes per task and seed on the RLBench-style suite; 1 per task, setting and seed on two COLOSSEUM settings
eval: {episodes: 6, colosseum_episodes: 1, repeats: 1}
