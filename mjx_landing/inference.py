"""Numpy-only policy inference for a drone's companion computer (imports no JAX).

    from mjx_landing.inference import load_policy
    policy = load_policy("policies/landing.npz")
    offset = policy.offset(obs)  # (3,) m, for obs (8,) as documented in env.LandingEnv

``load_policy`` validates the file and raises ``PolicyFileError`` with a one-line reason.
"""

import json
import pathlib
import zipfile

import numpy as np

FORMAT = "mjx_landing.policy/1"  # kept equal to export.FORMAT (a test checks)
_ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "swish": lambda x: x / (1.0 + np.exp(-x)),
}


class PolicyFileError(ValueError):
    """A policy file that is missing, truncated, not an npz, or of another layout."""


class NumpyPolicy:
    """Deterministic policy (the Gaussian's mean, through tanh) of an exported MLP."""

    def __init__(self, obs_mean, obs_std, weights, biases, metadata):
        self.obs_mean = obs_mean  # (obs_size,)
        self.obs_std = obs_std  # (obs_size,)
        self.weights = weights  # [(in, out)] per layer
        self.biases = biases  # [(out,)] per layer
        self.metadata = metadata
        self.activation = _ACTIVATIONS[metadata["activation"]]
        self.action_size = int(metadata["action_size"])
        self.action_limit = float(metadata["action_limit"])

    @property
    def observation_size(self) -> int:
        return self.obs_mean.shape[0]

    def action(self, obs) -> np.ndarray:
        """Normalised action in [-1, 1]: (..., 3) for observations (..., 8)."""
        x = (np.asarray(obs, dtype=np.float32) - self.obs_mean) / self.obs_std
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if i < len(self.weights) - 1:
                x = self.activation(x)
        return np.tanh(x[..., : self.action_size])

    def offset(self, obs) -> np.ndarray:
        """Position offset in metres: ``action * action_limit``."""
        return self.action(obs) * self.action_limit


def load_policy(path, expected_observation_size: int | None = None) -> NumpyPolicy:
    """Reads a ``policy.npz`` written by ``mjx_landing.export``."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise PolicyFileError(f"policy file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise PolicyFileError(f"{path} is not a readable npz policy file ({e})") from None
    try:
        metadata = json.loads(str(arrays["metadata"]))
        if metadata.get("format") != FORMAT:
            raise PolicyFileError(f"{path}: unknown format {metadata.get('format')!r}")
        n = int(metadata["num_layers"])
        weights = [arrays[f"layer{i}_weight"] for i in range(n)]
        biases = [arrays[f"layer{i}_bias"] for i in range(n)]
        policy = NumpyPolicy(arrays["obs_mean"], arrays["obs_std"], weights, biases, metadata)
    except KeyError as e:
        raise PolicyFileError(f"{path}: missing entry {e} (not an mjx_landing policy)") from None
    if weights[0].shape[0] != policy.observation_size:
        raise PolicyFileError(f"{path}: first layer does not match the observation size")
    if expected_observation_size is not None and policy.observation_size != expected_observation_size:
        raise PolicyFileError(
            f"{path}: policy takes {policy.observation_size} observations, "
            f"the environment gives {expected_observation_size}"
        )
    return policy
