"""Pictures: an RGB image of the right shape per task, and a GIF of a short rollout."""

import jax
import numpy as np
import pytest
from PIL import Image

import envs_jax
from envs_jax.viz import random_rollout


@pytest.mark.parametrize("name", ["co_comm", "rover_tower", "co_tc"])
def test_render_shape_and_content(name):
    env = envs_jax.make(name)
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    img = envs_jax.render(env, state, size=120)
    assert img.shape == (120, 120, 3) and img.dtype == np.uint8
    # something besides the white background was drawn, in more than one colour
    assert (img < 250).any()
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5


def test_render_rejects_batched_state():
    env = envs_jax.make("co_comm")
    _, states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    with pytest.raises(ValueError, match="unbatched"):
        envs_jax.render(env, states)


def test_rollout_gif(tmp_path):
    env = envs_jax.make("rover_tower", episode_length=4)
    states = random_rollout(env, jax.random.PRNGKey(0))
    path = envs_jax.rollout_gif(env, states, str(tmp_path / "r.gif"), size=64)
    with Image.open(path) as im:
        assert im.size == (64, 64)
        assert im.n_frames == 5
