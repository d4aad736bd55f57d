"""Fixed-capacity neighbour lists inside jit: a sorted cell list, its Verlet cache, and the
capacities read off sample states. Below the model, so that a coupling's sums and the plant can
both use it."""
