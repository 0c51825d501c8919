"""Software-in-the-loop hardware: the world, a fake Pioneer (ARCOS), a fake MAVLink rover,
a ray-traced fake omnicamera, faults."""
