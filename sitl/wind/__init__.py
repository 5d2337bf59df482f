"""Wind: mean wind plus seeded gusts, fed to the airframe's friction model."""
