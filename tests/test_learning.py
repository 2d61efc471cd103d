"""The trainer learns: a regression in PPO, the reward or the environment fails here.

A reduced task a CPU learns in a minute or two, through ``training.train`` (the code path
a GPU run takes): the drone starts 10 cm (+- 3 cm) above the parked UGV's landing area,
in 2-second episodes. The deterministic policy starts by holding its position (it lands
in no episode); landing needs it to descend onto the inner area and stay there for two
policy steps.
"""

import math

import pytest

from mjx_landing.task.config import EnvConfig
from mjx_landing.training import loop, run_folder
from mjx_landing.training.config import PPOConfig, TrainConfig

TASK = EnvConfig(start_radius=0.1, start_elevation=math.pi / 2, start_deviation=0.03, tasks=((0.0, 0.0),),
                 episode_length=10, shaping_k=0.1)
PPO = PPOConfig(num_timesteps=25_600, num_envs=64, unroll_length=10, batch_size=32, num_minibatches=4,
                num_updates_per_batch=4, learning_rate=3e-3, hidden_sizes=(64, 64))
STEP = 32 * 4 * 10  # env steps per update


@pytest.mark.slow
def test_success_rises_from_near_zero_to_a_clear_majority(tmp_path):
    from compile_cache import CACHE

    # 64 evaluation episodes: a 90 % target needs 61 of them (the stop rule's test)
    cfg = TrainConfig(env=TASK, ppo=PPO, out=str(tmp_path / "run"), eval_episodes=64, target_success=0.9,
                      checkpoint_every=0.0, progress_seconds=30, compile_cache=CACHE)
    result = loop.train(cfg)
    rows = run_folder.read_metrics(tmp_path / "run" / "metrics.jsonl")
    success = [r["eval/task0/landed"] for r in rows]
    assert success[0] <= 0.1, success  # holding position: no landings
    assert result.summary["target_reached"], success  # an evaluation showed >= 90 %
    assert max(success) >= 0.9 and result.summary["steps_to_target"] <= 10 * STEP, success
