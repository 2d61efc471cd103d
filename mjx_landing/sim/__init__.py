"""The simulator: the MJCF scene (``scene``), the cascade PID (``pid``), the skid-steer
drive (``drive``) and one control interval of the plant (``plant``), all pure JAX over MJX.

Imports only the shared modules (``constants``, ``files``, ``runtime``): nothing of the
task, training or evaluation."""
