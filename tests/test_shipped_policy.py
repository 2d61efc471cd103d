"""The shipped policies land.

``policies/landing.npz``: ``eval.py`` as a user runs it, on this CPU, 16 episodes per task,
at least 90 % success on each of the 9 training tasks and on the unseen one (0.25 m/s,
0.5 rad/s), in the air near the deck it trained with (the default preset's ground effect,
rotor drag and motor lag) and in the paper's still air (``--still-air``).

``policies/landing_robust.npz`` (``--preset robust``, trained on one H100 and an H200):
``eval.py --suite robust-ci`` -- every condition of the robust suite on 3 tasks, 8 episodes
each, and a 3 x 3 task grid -- at least 80 % mean success in each condition.
"""

import json
import pathlib
import subprocess
import sys

import pytest

from mjx_landing import constants as C
from mjx_landing.policy import inference
from mjx_landing.training.config import PRESETS

ROOT = pathlib.Path(__file__).resolve().parent.parent
EPISODES = 16
BAR_PCT = 90.0
ROBUST_POLICY = ROOT / "policies" / "landing_robust.npz"
ROBUST_BAR_PCT = 80.0


SHIPPED_POLICY = ROOT / "policies" / "landing.npz"


@pytest.mark.xdist_group("shipped_policy")
@pytest.mark.parametrize("air", [[], ["--still-air"]], ids=["its-air", "still-air"])
def test_shipped_policy_lands_in_every_task(air, tmp_path):
    trained = inference.load_policy(SHIPPED_POLICY).metadata["env_config"]
    default = PRESETS["default"].env
    assert (trained["ground_effect"], trained["rotor_drag"], trained["motor_tau"]) == (
        default.ground_effect, default.rotor_drag, default.motor_tau)  # so [] is the default preset's air
    out = tmp_path / "eval.json"
    proc = subprocess.run(
        [sys.executable, "eval.py", "--episodes", str(EPISODES), *air, "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    record = json.loads(out.read_text())
    assert (record["conditions"]["ground_effect"], record["conditions"]["rotor_drag"]) == (not air, not air)
    rows = record["tasks"]
    tasks = [tuple(r["task"]) for r in rows]
    assert tasks == [*C.TRAINING_TASKS, C.UNSEEN_TASK]
    assert all(r["episodes"] == EPISODES for r in rows)
    below = [(r["task"], r["success_pct"]) for r in rows if r["success_pct"] < BAR_PCT]
    assert not below, f"tasks under {BAR_PCT:.0f} % success: {below}\n{proc.stdout}"


@pytest.mark.xdist_group("shipped_policy")
def test_robust_policy_holds_every_condition_of_the_ci_suite(tmp_path):
    from mjx_landing.evaluation import suite

    out = tmp_path / "suite.json"
    proc = subprocess.run(
        [sys.executable, "eval.py", "--suite", "robust-ci", "--policy", str(ROBUST_POLICY), "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=1800,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert [c["name"] for c in data["conditions"]] == [c.name for c in suite.SUITES["robust-ci"].conditions]
    assert data["episodes_per_task"] >= 8
    below = [(c["name"], c["summary"]["success_mean_pct"]) for c in data["conditions"]
             if c["summary"]["success_mean_pct"] < ROBUST_BAR_PCT]
    assert not below, f"conditions under {ROBUST_BAR_PCT:.0f} % mean success: {below}\n{proc.stdout}"
