# quick: the README's main job, minutes on a 2-core CPU, complete tables with real numbers. Scale only.
demos: {tasks: [stack_blocks, stack_cups, slide_block_to_color_target, push_buttons], episodes_per_task: 20, workers: 2}
train: {steps: 1500, batch_size: 8, checkpoint_every: 250}
eval: {episodes: 10, repeats: 2, perturbations: [mo_color, distractor, table_color, camera_pose, all_factors], workers: 2}
