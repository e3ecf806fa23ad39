"""The simulated benchmark: PyBullet world, Panda, cameras, tasks, experts, COLOSSEUM perturbations."""
