"""sim: the simulated bench (serial devices, camera, scenes, sensor model)."""
