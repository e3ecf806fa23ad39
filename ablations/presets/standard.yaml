# standard: the numbers we publish; hundreds of core-hours on a CPU (below): a GPU machine's job. Scale only. Tasks: the 18 of Table I in its order, then Table III's setup_chess and the Sec. III-A remedy tasks.
# cost (benchmarks/preset_cost.py, one thread of this 2-core CPU at load 11: docs/results/device/preset_cost.json):
# 6 policies x 40000 steps at 4.5 s/step = 298 core-hours of training, 29,600 evaluation episodes per policy
# (181,824 with the checks) at 6.9 s = 347 h; GPU: no GPU step measured.
demos: {tasks: [close_jar, drag_stick, insert_onto_square_peg, meat_off_grill, open_drawer, place_cups, place_wine_at_rack_location, push_buttons, put_groceries_in_cupboard, put_item_in_drawer, put_money_in_safe, light_bulb_in, slide_block_to_color_target, place_shape_in_shape_sorter, stack_blocks, stack_cups, sweep_to_dustpan_of_size, turn_tap, setup_chess, wipe_desk, hockey, empty_dishwasher], episodes_per_task: 100, workers: 2}
model: {render: {image_size: 96, stage2_image_size: 64}}
train: {steps: 40000, batch_size: 8, checkpoint_every: 1000, success_check_every: 5000}
eval: {episodes: 25, repeats: 4, perturbations: [mo_color, ro_color, mo_texture, ro_texture, mo_size, ro_size, light_color, table_color, table_texture, distractor, background_texture, camera_pose, all_factors], workers: 2}
