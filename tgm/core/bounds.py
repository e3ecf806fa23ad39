"""The workspace every stage crops to (the one definition; numpy and torch code both read it)."""

SCENE_BOUNDS = (-0.35, -0.45, -0.02, 0.55, 0.45, 0.88)  # xmin, ymin, zmin, xmax, ymax, zmax (metres, world)
