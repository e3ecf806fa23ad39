# paper: the paper's scale (100 demos per task, 224 px views, long schedule), for a GPU machine. Scale only. Tasks: the 18 of Table I in its order, then Table III's setup_chess and the Sec. III-A remedy tasks.
# cost: not measured: benchmarks/preset_cost.py --presets paper was killed measuring the 224 px network at batch 24
# on this 23 GB, 2-core CPU; no GPU step measured. 29,600 evaluation episodes per policy (182,880 in all, checks
# included: preset_cost.episode_counts).
demos: {tasks: [close_jar, drag_stick, insert_onto_square_peg, meat_off_grill, open_drawer, place_cups, place_wine_at_rack_location, push_buttons, put_groceries_in_cupboard, put_item_in_drawer, put_money_in_safe, light_bulb_in, slide_block_to_color_target, place_shape_in_shape_sorter, stack_blocks, stack_cups, sweep_to_dustpan_of_size, turn_tap, setup_chess, wipe_desk, hockey, empty_dishwasher], episodes_per_task: 100, workers: 8}
model: {render: {image_size: 224, stage2_image_size: 224}, widths: [64, 128, 256, 512], transformer_layers: 8, transformer_heads: 8}
# (the mixup rates are method choices: the defaults, the same in every preset; the paper states none)
train: {steps: 100000, batch_size: 24, lr: 0.0005, warmup_steps: 2000, checkpoint_every: 5000, success_check_every: 10000, device: cuda}
eval: {episodes: 25, repeats: 4, perturbations: [mo_color, ro_color, mo_texture, ro_texture, mo_size, ro_size, light_color, table_color, table_texture, distractor, background_texture, camera_pose, all_factors], workers: 8}
