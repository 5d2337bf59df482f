"""The rod payload of Experiment 3: stands, grasp, carry, release."""
