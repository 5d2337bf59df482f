"""The simulated PixHawk-like autopilot (issue 4): estimator, commander, controllers, MAVLink.

Entry point: sitl.autopilot.autopilot.build_autopilot(cfg, instance).
Pure logic runs on the sim clock handed in by the SITL step loop; only the
MAVLink link layer (sockets, signing timestamps) touches the wall clock.
"""
