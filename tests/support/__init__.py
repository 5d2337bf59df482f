"""What every test module shares: one port allocator (ports.py), one wait helper (wait.py)
and one MAVLink test client (mav.py). Nothing here is product code."""
