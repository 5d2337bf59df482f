"""Mission scripts (takeoff, figure-eight, spiral, rod grasp-and-deliver) and their results."""

# The missions, in the paper's order (takeoff first as the smallest flight). Kept
# here, import-light, so the command line can list them without loading numpy.
MISSIONS = ("takeoff", "figure8", "spiral", "grasp")
