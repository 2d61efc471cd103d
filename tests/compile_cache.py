"""Where the suite keeps JAX's persistent compilation cache: ``~/.cache/mjx_landing/jax-tests``,
or ``$MJX_LANDING_TEST_CACHE``. conftest.py switches it on in the test process; the
training subprocesses the tests start get it as ``--compile-cache``."""

import os
import pathlib

CACHE_DIR = pathlib.Path(os.environ.get("MJX_LANDING_TEST_CACHE", "~/.cache/mjx_landing/jax-tests")).expanduser()
CACHE = str(CACHE_DIR)
