"""mjx_landing: one RL policy that lands a quadrotor on a moving skid-steer UGV (MJX + Brax).

Modules: constants, models, pid, drive, physics, rewards, env, wrappers, config,
training, export, inference (numpy only), evaluation, video, figures, report, bench, cli.
Nothing is imported here, so ``mjx_landing.inference`` loads without JAX.
"""
