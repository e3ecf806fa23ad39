# standard: hours on CPU; the numbers we publish. Scale only.
demos: {tasks: [open_drawer, put_item_in_drawer, slide_block_to_color_target, push_buttons, stack_blocks, stack_cups, close_jar, meat_off_grill, insert_onto_square_peg, place_shape_in_shape_sorter, turn_tap, put_money_in_safe, setup_chess, wipe_desk], episodes_per_task: 100, workers: 2}
model: {render: {image_size: 96, stage2_image_size: 64}}
train: {steps: 40000, batch_size: 8, checkpoint_every: 1000, success_check_every: 5000}
eval: {episodes: 25, repeats: 4, perturbations: [mo_color, ro_color, mo_texture, ro_texture, mo_size, ro_size, light_color, table_color, table_texture, distractor, background_texture, camera_pose, all_factors], workers: 2}
