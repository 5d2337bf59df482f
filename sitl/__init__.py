"""The simulated world (JSBSim vehicle, dual-arm manipulator, rod, sensors) and the simulated autopilot."""
