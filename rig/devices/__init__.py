"""The device layer: serial link and protocol, GRBL, turntable, light stage, cameras, roles.

Drivers know nothing of sessions; capture code depends on the roles (`rig.devices.roles`),
never on a concrete driver or on pyserial.
"""
