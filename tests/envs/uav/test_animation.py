"""jaxuav.envs.uav.viewer.animate_episode writes a small multi-frame GIF of one episode."""

import jax
from PIL import Image

from jaxuav.baselines import reference_policy
from jaxuav.evaluation import rollout_episode
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.viewer import animate_episode


def test_animate_episode_writes_a_gif(tmp_path):
    env = UAVEnv(num_uavs=2)
    params = env.default_params.replace(max_steps=30)
    traj, state = rollout_episode(env, reference_policy(env, params), jax.random.key(0), params)
    assert traj["pos"].shape[0] > 12  # enough steps for several frames at every 2nd step
    path = animate_episode(traj, state, params, tmp_path / "episode.gif")
    data = path.read_bytes()
    assert data.startswith(b"GIF8")
    assert len(data) < 2_000_000
    with Image.open(path) as im:
        assert im.n_frames > 5
