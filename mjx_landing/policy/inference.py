"""Numpy-only policy inference for a drone's companion computer (imports no JAX).

    from mjx_landing.policy.inference import load_policy, shipped_policy
    policy = load_policy(shipped_policy())  # or load_policy("runs/latest/policy.npz")
    offset = policy.offset(obs)  # (3,) m, for obs (8,) as documented in task.env.LandingEnv

``load_policy`` validates the file and raises ``PolicyFileError`` with a one-line reason.
"""

import json
import pathlib
import zipfile
import zlib
from importlib import resources

import numpy as np

FORMAT = "mjx_landing.policy/1"
"""The layout tag of policy.npz (``export`` writes it, ``load_policy`` checks it)."""
_ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    # x * sigmoid(x) through tanh: the same value, and no overflow in exp for large -x
    "swish": lambda x: x * 0.5 * (1.0 + np.tanh(0.5 * x)),
}
ACTIVATIONS = tuple(_ACTIVATIONS)
"""Hidden-layer activations a policy may use (``PPOConfig.activation``); each has its numpy
function here and its JAX function in ``jax_policy``."""
SHIPPED = "mjx_landing.policies"
"""The package that holds the shipped policies: the repository's top-level ``policies/``
folder, which the build maps into the package (pyproject.toml)."""
DEFAULT_POLICY = "landing.npz"
"""The default preset's shipped policy (the paper's start pose and tasks)."""


def shipped_policy(name: str = DEFAULT_POLICY) -> pathlib.Path:
    """The path of a shipped policy file (or its evaluation record) in the package."""
    return pathlib.Path(str(resources.files(SHIPPED).joinpath(name)))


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


def _check_layers(path, policy: NumpyPolicy) -> None:
    """Shapes that chain: obs (n,) -> layer0 (n, h0) -> ... -> (h, >= action_size)."""
    n = policy.observation_size if policy.obs_mean.ndim == 1 else -1
    if n < 1 or policy.obs_std.shape != (n,):
        raise PolicyFileError(f"{path}: obs_mean/obs_std are not two vectors of one length")
    if not policy.weights:
        raise PolicyFileError(f"{path}: holds no layers")
    width = n
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases)):
        if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
            what = "the observation size" if i == 0 else f"layer {i - 1}"
            raise PolicyFileError(f"{path}: layer {i} of shape {w.shape} (bias {b.shape}) does not follow {what}")
        width = w.shape[1]
    if width < policy.action_size:
        raise PolicyFileError(f"{path}: the last layer gives {width} outputs for {policy.action_size} actions")


def load_policy(path, expected_observation_size: int | None = None) -> NumpyPolicy:
    """Reads a ``policy.npz`` written by ``mjx_landing.policy.export``."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise PolicyFileError(f"policy file not found: {path}")
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
        if magic == b"\x93NUMPY":
            raise ValueError("a single .npy array, not an npz archive")
        if not zipfile.is_zipfile(path):  # also what a truncated npz looks like
            raise ValueError("empty file" if not magic else "truncated, or not an npz archive")
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        raise PolicyFileError(f"{path} is not a readable npz policy file ({reason})") from None
    try:
        metadata = json.loads(str(arrays["metadata"]))
        if not isinstance(metadata, dict):
            raise PolicyFileError(f"{path}: metadata is not a JSON object")
        if metadata.get("format") != FORMAT:
            raise PolicyFileError(f"{path}: unknown format {metadata.get('format')!r}")
        n = int(metadata["num_layers"])
        weights = [arrays[f"layer{i}_weight"] for i in range(n)]
        biases = [arrays[f"layer{i}_bias"] for i in range(n)]
        if metadata.get("activation") not in _ACTIVATIONS:
            raise PolicyFileError(f"{path}: unknown activation {metadata.get('activation')!r}")
        policy = NumpyPolicy(arrays["obs_mean"], arrays["obs_std"], weights, biases, metadata)
    except PolicyFileError:
        raise
    except KeyError as e:
        raise PolicyFileError(f"{path}: missing entry {e} (not an mjx_landing policy)") from None
    except (ValueError, TypeError) as e:  # metadata that is not JSON, a num_layers that is no number
        raise PolicyFileError(f"{path}: unreadable metadata ({' '.join(str(e).split())})") from None
    _check_layers(path, policy)
    if expected_observation_size is not None and policy.observation_size != expected_observation_size:
        raise PolicyFileError(
            f"{path}: policy takes {policy.observation_size} observations, "
            f"the environment gives {expected_observation_size}"
        )
    return policy
