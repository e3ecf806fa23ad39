# quick: the README's main job, minutes on a 2-core CPU, complete tables with real numbers. Scale only.
# Tasks with few keyframes (3 each, stack_cups 5) and stack_cups for the dark-cup case; 40 demos per task
# (~1.5 s per demo per core); 1200 steps at batch 4 (4800 samples, ~2 minutes on one core at ~40 samples/s):
# at this budget more, smaller updates beat batch 8 (35% vs 22% mean test success in issue 5's note).
demos: {tasks: [stack_cups, slide_block_to_color_target, open_drawer, meat_off_grill], episodes_per_task: 40, workers: 2}
train: {steps: 1200, batch_size: 4, checkpoint_every: 400}
eval: {episodes: 10, repeats: 2, perturbations: [mo_color, distractor, table_color, camera_pose, all_factors], workers: 2}
