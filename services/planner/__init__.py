"""Global planner: a path from the robot to the goal on the CBF grid's cost map."""
