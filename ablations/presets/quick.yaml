# quick: the README's main job, minutes on a 2-core CPU, complete tables with real numbers. Scale only.
# Tasks with few keyframes (3 each, stack_cups 5) and stack_cups for the dark-cup case; 40 demos per task
# (~1.5 s per demo per core); 1200 steps at batch 4 (4800 samples: 61 s on an idle core, ~2 min at load 3).
# Mean test success of full (80 episodes): 24%; batch 2 x 2400 19%, batch 4 x 2400 23% (issue 5's note).
demos: {tasks: [stack_cups, slide_block_to_color_target, open_drawer, meat_off_grill], episodes_per_task: 40, workers: 2}
# a closed-loop check on 2 training seeds per task every 400 steps feeds the Scenario A/B/C diagnosis and the
# time-to-baseline column of the sampling table
train: {steps: 1200, batch_size: 4, checkpoint_every: 400, success_check_every: 400, success_check_episodes: 2}
# Evaluation sized to the 15-minute budget: 4 episodes x 2 repeats per task and setting, two COLOSSEUM settings,
# at most 10 keyframe actions (every quick task needs at most 5; RLBench's 25 is kept by standard and paper).
eval: {episodes: 4, repeats: 2, perturbations: [distractor, all_factors], workers: 2, max_actions: 10}
