"""Tasks (goals, rewards, costs) of the space-robot environments."""
