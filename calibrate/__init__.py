"""calibrate: camera, light probes to environment maps, light directions, normals, turntable axis."""
