"""The CPU learning test's task through the new trainer, no target: success per evaluation."""
import math, sys, time
sys.path.insert(0, "/work/main")
from mjx_landing import training
from mjx_landing.config import EnvConfig, PPOConfig, TrainConfig
env = EnvConfig(start_radius=0.1, start_elevation=math.pi / 2, start_deviation=0.03, tasks=((0.0, 0.0),),
                episode_length=10, shaping_k=0.1)
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
ppo = PPOConfig(num_timesteps=12800, num_envs=64, unroll_length=10, batch_size=32, num_minibatches=4,
                num_updates_per_batch=4, learning_rate=3e-3, hidden_sizes=(64, 64))
cfg = TrainConfig(env=env, ppo=ppo, out=sys.argv[1], eval_episodes=32, checkpoint_every=0.0,
                  progress_seconds=60, compile_cache="/tmp/jaxcache", seed=seed)
t = time.time()
training.train(cfg)
print("wall", time.time() - t)
