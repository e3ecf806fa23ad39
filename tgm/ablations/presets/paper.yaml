# paper: the paper's scale (100 demos per task, 224 px views, long schedule), for a GPU machine. Scale only.
demos: {tasks: [open_drawer, put_item_in_drawer, slide_block_to_color_target, push_buttons, stack_blocks, stack_cups, close_jar, meat_off_grill, insert_onto_square_peg, place_shape_in_shape_sorter, turn_tap, put_money_in_safe, setup_chess, wipe_desk], episodes_per_task: 100, workers: 8}
model: {render: {image_size: 224, stage2_image_size: 224}, widths: [64, 128, 256, 512], transformer_layers: 8, transformer_heads: 8}
# (the mixup rates are method choices: the defaults, the same in every preset; the paper states none)
train: {steps: 100000, batch_size: 24, lr: 0.0005, warmup_steps: 2000, checkpoint_every: 5000, success_check_every: 10000, device: cuda}
eval: {episodes: 25, repeats: 4, perturbations: [mo_color, ro_color, mo_texture, ro_texture, mo_size, ro_size, light_color, table_color, table_texture, distractor, background_texture, camera_pose, all_factors], workers: 8}
