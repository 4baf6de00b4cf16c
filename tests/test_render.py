"""experiments.render: the perspective view uses the world's own colours and sizes."""
import numpy as np

from experiments import render
from hclm_jax.env import tasks
from hclm_jax.env.env import Env, ModelFields


def test_world_model_carries_the_episode_colours_and_sizes():
    """Issue 15: the view and GIF showed every block grey (the scene's compiled colours) while the
    heightmap showed the colours drawn at reset; the renderer now gets a model with them."""
    env = Env(tasks.make("place-red-in-green"))
    fields = ModelFields.from_model(env.scene.model)
    rgba = np.array(fields.geom_rgba)
    size = np.array(fields.geom_size)
    g = rgba.shape[0] - 1  # some geom of the pool
    rgba[g] = (0.1, 0.2, 0.3, 1.0)
    size[g] = size[g] * 1.5
    fields = fields.replace(geom_rgba=rgba, geom_size=size)
    before = np.array(env.scene.mj_model.geom_rgba)
    m = render.world_model(env.scene, fields)
    np.testing.assert_allclose(m.geom_rgba[g], (0.1, 0.2, 0.3, 1.0), rtol=1e-6)
    np.testing.assert_allclose(m.geom_size, size, rtol=1e-6)
    np.testing.assert_array_equal(env.scene.mj_model.geom_rgba, before)  # the scene's is a copy
    assert render.world_model(env.scene, None) is env.scene.mj_model
