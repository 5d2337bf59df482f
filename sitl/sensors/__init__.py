"""Sensors on their own rates: motion capture, IMU, GPS, joint encoders (all seeded, sim time only)."""
