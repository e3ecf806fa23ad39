"""The workspace every stage crops to (the one definition; numpy and torch code both read it)."""

SCENE_BOUNDS = (-0.35, -0.45, -0.02, 0.55, 0.45, 0.88)  # xmin, ymin, zmin, xmax, ymax, zmax (metres, world)
# the poses the action mode takes (tgm.sim.world.WORKSPACE, the env's action space): inside SCENE_BOUNDS, from
# 5 mm below the table top; the policy's position decoding picks its voxel inside it
ACTION_BOUNDS = (-0.32, -0.42, -0.005, 0.52, 0.42, 0.85)
