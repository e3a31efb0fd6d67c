"""Tasks (goals, rewards, costs) of the space-robot environments: :mod:`.dual_arm_reach` (reaching two
goals; the reward and cost of every env) and :mod:`.spinning_satellite` (the tracking env's moving goal)."""
