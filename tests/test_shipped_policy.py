"""The shipped ``policies/landing.npz`` lands: ``eval.py`` as a user runs it, on this CPU,
16 episodes per task, at least 90 % success on each of the 9 training tasks and on the
unseen one (0.25 m/s, 0.5 rad/s)."""

import json
import pathlib
import subprocess
import sys

import pytest

from mjx_landing import constants as C

ROOT = pathlib.Path(__file__).resolve().parent.parent
EPISODES = 16
BAR_PCT = 90.0


@pytest.mark.xdist_group("shipped_policy")
def test_shipped_policy_lands_in_every_task(tmp_path):
    out = tmp_path / "eval.json"
    proc = subprocess.run(
        [sys.executable, "eval.py", "--episodes", str(EPISODES), "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(out.read_text())["tasks"]
    tasks = [tuple(r["task"]) for r in rows]
    assert tasks == [*C.TRAINING_TASKS, C.UNSEEN_TASK]
    assert all(r["episodes"] == EPISODES for r in rows)
    below = [(r["task"], r["success_pct"]) for r in rows if r["success_pct"] < BAR_PCT]
    assert not below, f"tasks under {BAR_PCT:.0f} % success: {below}\n{proc.stdout}"
