"""Mission scripts (takeoff, figure-eight, spiral, rod grasp-and-deliver) and their results."""
