# quick: the README's main job, minutes on a 2-core CPU, complete tables with real numbers. Scale only.
# Three tasks with few keyframes (3 each, stack_cups 5) and no colour-named target besides stack_cups (the
# dark-cup case; its base cup is named by one of 20 colours, which 40 demos cannot teach: ~35% success). 40 demos
# per task; 2100 steps at batch 4 and lr 2e-3 (~46 ms a step on one idle core). Issue 5's note has the runs
# behind these choices: 1200 steps ~25%, 2400 55-67%, 3600 67%; 80 or 120 demos at 2400 steps 40-53%. 2100
# rather than 2400 keeps the whole ablation within 15 minutes when the machine runs slow.
demos: {tasks: [stack_cups, meat_off_grill, open_drawer], episodes_per_task: 40, workers: 2}
# a closed-loop check on one training seed per task every 700 steps feeds the Scenario A/B/C diagnosis and the
# time-to-baseline column of the sampling table
train: {steps: 2100, batch_size: 4, lr: 0.002, checkpoint_every: 700, success_check_every: 700,
        success_check_episodes: 1}
# Evaluation sized to the 15-minute budget: 4 episodes x 2 repeats per task and setting, two COLOSSEUM settings,
# at most 12 keyframe actions (the tasks need 3-5; most of the policy's retries after a missed grasp succeed
# within 12; RLBench's 25 is kept by standard and paper).
eval: {episodes: 4, repeats: 2, perturbations: [distractor, all_factors], workers: 2, max_actions: 12}
