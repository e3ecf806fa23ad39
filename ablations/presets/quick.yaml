# quick: the README's main job, minutes on a 2-core CPU, complete tables with real numbers. Scale only.
# Three tasks with few keyframes (3 each, stack_cups 5) and no colour-named target besides stack_cups (the
# dark-cup case; its base cup is named by one of 20 colours, which 40 demos cannot teach: 20-40% success). 40 demos
# per task, balanced over the variations; 2400 steps at batch 4 and lr 2e-3 (~65 ms a step on one core). Issue 5's
# note has the runs behind these choices (full, 90 test episodes each, at most 25 actions): 2400 steps with
# uniform draws per pool 60.0 / 53.3 / 61.1 for training seeds 0 / 1 / 2; with the draws below 65.6 / 60.0 / 58.9,
# and 62.2 for seed 3; stage-1 views of 32 px instead of 48 (18% faster steps, 2550 steps) 41%.
demos: {tasks: [stack_cups, meat_off_grill, open_drawer], episodes_per_task: 40, workers: 2}
# two keyframe batches per demo-aug batch, each pool split equally among its tasks (train.task_balance). Uniform
# draws gave stack_cups 56% of all draws and open_drawer 14% (it has no demo-aug frames); these give 39 / 22 / 39
# (cups / drawer / meat), and open_drawer rose from 73-80% to 90-93% on the four training seeds
replay: {keyframe_period: 2}
# stage 2: a 0.15 m cube over 24 px (the same 6 mm pixels as the default 0.2 m over 32 px), 6% faster steps and
# the same success at 2500 steps (66% both). Its training crops are centred up to 6 cm off the target (default 3
# cm), so they often hold both meats of meat_off_grill (10 cm apart) and stage 2 learns which one the instruction
# names: meat_off_grill 60 / 67% -> 97 / 100% for training seeds 1 / 2 (issue 5's note)
model: {render: {stage2_image_size: 24, stage2_crop_m: 0.15, stage2_noise_m: 0.06}}
# a closed-loop check on one training seed per task every 1200 steps (at most 12 actions: a diagnostic, not the
# evaluation) feeds the Scenario A/B/C diagnosis and the time-to-baseline column of the sampling table
train: {steps: 2400, batch_size: 4, lr: 0.002, checkpoint_every: 1200, success_check_every: 1200,
        success_check_episodes: 1, success_check_max_actions: 12, task_balance: pool}
# Evaluation sized to the 15-minute budget, with RLBench's 25 keyframe actions per episode (a policy's retries
# after a missed grasp count, as in RLBench): 4 episodes x 2 repeats per task on the RLBench-style suite (Table I),
# 2 x 2 per task and setting on the two COLOSSEUM settings (Table II).
eval: {episodes: 4, colosseum_episodes: 2, repeats: 2, perturbations: [distractor, all_factors], workers: 2,
       max_actions: 25}
