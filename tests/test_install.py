"""Installed for real: the wheel carries the MJCF models and the shipped policies, and its
commands run from an empty folder with no checkout on the path.

The virtual environment sees the suite's installed dependencies (``--system-site-packages``),
so only the wheel itself is installed into it; its ``mjx_landing`` comes first on its path.
"""

import os
import pathlib
import subprocess
import sys
import zipfile

import pytest

from smoke_runs import CACHE

ROOT = pathlib.Path(__file__).resolve().parent.parent


def run(args, cwd, env=None, timeout=600):
    proc = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, args))}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
def test_the_wheel_installs_and_its_commands_run_from_an_empty_folder(tmp_path):
    run([sys.executable, "-m", "pip", "wheel", ROOT, "--no-deps", "-q", "-w", tmp_path / "dist"], cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("mjx_landing-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert {"mjx_landing/models/scene.xml", "mjx_landing/models/quadrotor.xml", "mjx_landing/models/husky.xml",
            "mjx_landing/policies/landing.npz", "mjx_landing/policies/landing_eval.json"} <= names
    assert not any(n.startswith(("models/", "policies/", "tests/")) for n in names)  # all inside the package

    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--system-site-packages", venv], cwd=tmp_path)
    bin_dir = venv / "bin"
    run([bin_dir / "python", "-m", "pip", "install", "-q", "--no-deps", "--no-index", wheel], cwd=tmp_path)

    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    where = run([bin_dir / "python", "-c", "import mjx_landing; print(mjx_landing.__file__)"], empty, env)
    assert where.stdout.strip().startswith(str(venv)), where.stdout  # the wheel's, not the checkout's

    evaluated = run([bin_dir / "mjx-landing-eval", "--episodes", "1", "--tasks", "0.1,0",
                     "--compile-cache", CACHE], empty, env)
    assert "landing.npz" in evaluated.stdout and str(venv) in evaluated.stdout  # the packaged policy
    assert "(0.10, +0.000)" in evaluated.stdout

    out = tmp_path / "run"
    trained = run([bin_dir / "mjx-landing-train", "--preset", "smoke", "--out", out, "--compile-cache", CACHE],
                  empty, env)
    assert "done:" in trained.stdout
    assert {"config.json", "metrics.jsonl", "policy.npz", "summary.json"} <= {p.name for p in out.iterdir()}
    assert list(empty.iterdir()) == []  # nothing written where it ran
