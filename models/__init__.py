"""The MJCF models of the scene, the drone and the UGV: package data (see mjx_landing.sim.scene)."""
