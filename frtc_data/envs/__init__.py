"""Environments beyond the built-in scene, chosen by name (``metaworld:push-v3``).

    from frtc_data.envs import make_env
    env = make_env("metaworld:push-v3", image_size=(64, 64), cameras=("corner2",))
    obs = env.reset(seed=0)          # obs.state [4], obs.images {"corner2": uint8 [64, 64, 3]}
    obs = env.step(np.zeros(4))      # relative EEF action (dx, dy, dz, gripper)
    twin = env.fork()                # exact copy (the oracle's look-ahead)

Every env has :class:`frtc_data.sim.SimEnv`'s interface. See ``docs/metaworld.md``.
"""

from frtc_data.envs.names import ENV_SUITES, EnvSpec, make_env, parse_env_name

__all__ = ["ENV_SUITES", "EnvSpec", "make_env", "parse_env_name"]
