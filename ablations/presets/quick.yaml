# quick: the README's main job, minutes on a 2-core CPU, complete tables with real numbers. Scale only.
# Three tasks with few keyframes and no colour-named target besides stack_cups; 40 demos per task, balanced over
# the variations; 2400 steps at batch 4 and lr 2e-3. The runs behind these values: docs/decisions.md.
# cost (the main job at 1f9b4b7, two processes on this 2-core CPU: docs/results/main_job_eval_cost_grounding.json):
# 6 trainings of 2400 steps in 1,135 s of summed wall, 312 evaluation episodes in 575 s of worker time; no GPU step
# measured.
demos: {tasks: [stack_cups, meat_off_grill, open_drawer], episodes_per_task: 40, workers: 2}
# stage 2: the default's 0.2 m cube over 24 px (8 mm pixels, faster steps than the default's 32)
model: {render: {stage2_image_size: 24}}
# (task balance, the keyframe / demo-aug periods and the stage-2 crop noise are method choices: defaults in
# tgm/config.py, the same in every preset.) Three closed-loop checks (every 800 steps), each on one training seed
# and one validation seed per task (at most 12 actions: a diagnostic, not the evaluation), feed the Scenario
# A/B/C diagnosis (three points, the least it reads) and the time-to-baseline column of the sampling table
train: {steps: 2400, batch_size: 4, lr: 0.002, checkpoint_every: 800, success_check_every: 800,
        success_check_episodes: 1, success_check_max_actions: 12}
# Evaluation sized to the 15-minute budget, with RLBench's 25 keyframe actions per episode (a policy's retries
# after a missed grasp count, as in RLBench): 4 episodes x 2 repeats per task on the RLBench-style suite (Table I),
# 2 x 2 per task and setting on the two COLOSSEUM settings (Table II).
eval: {episodes: 4, colosseum_episodes: 2, repeats: 2, perturbations: [distractor, all_factors], workers: 2,
       max_actions: 25}
