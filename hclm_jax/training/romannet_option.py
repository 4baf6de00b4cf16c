"""RoManNet-demo's pick&place option: the pick and place GR-ConvNets trained by BC
(``romannet_bc_train``, ``--method romannet-bc``) as a greedy policy (paper V-B; issue 13 item 2).

The nets see the heightmap subsampled by the run's ``obs_stride`` (``view``: pixel (r, c) of the
view is heightmap pixel (r s + s // 2, c s + s // 2), as DLAN's ``hrl_runtime.dlan_view``), as
RGB-D (``grconvnet.rgbd_input`` of Ravens' normalised input). The action is the argmax pick pixel
and the argmax place (pixel, bin) of the two maps (``romannet_bc.greedy_pick_place``), mapped
back to heightmap pixels and the env's place bin. Unlike the Transporter's place net, RoManNet's
place map does not depend on the pick: the two nets are independent, as in RoManNet.

``GRConvNetAgent.policy(key, state) -> (Action, valid)`` is the rollout/HRL option signature
(one world); ``rollout_policy`` and ``variables`` are what ``bc_train.make_env_evaluator`` runs.
"""
from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from hclm_jax import workspace
from hclm_jax.algorithms import romannet as rm
from hclm_jax.algorithms import romannet_bc
from hclm_jax.env.env import PICK_PLACE, Action
from hclm_jax.networks import grconvnet

Array = jax.Array


def view(x6: Array, stride: int) -> Array:
    """Ravens' normalised input [..., H, W, 6] -> the nets' RGB-D view [..., H/s, W/s, 4]."""
    o = stride // 2
    return grconvnet.rgbd_input(x6[..., o::stride, o::stride, :])


def view_pixel(pixel: Array, stride: int, view_shape) -> Array:
    """[..., 2] heightmap pixel -> the view pixel whose centre is nearest, clipped."""
    hi = jnp.array(view_shape) - 1
    return jnp.clip(jnp.asarray(pixel, jnp.int32) // stride, 0, hi).astype(jnp.int32)


def env_pixel(pixel: Array, stride: int) -> Array:
    """[..., 2] view pixel -> heightmap pixel (``Action.p0`` / ``p1``), clipped into the image."""
    p = jnp.asarray(pixel, jnp.int32) * stride + stride // 2
    return jnp.clip(p, 0, jnp.array([workspace.HEIGHT - 1, workspace.WIDTH - 1])).astype(jnp.int32)


def place_bin(env_rot: Array, place_rotations: int) -> Array:
    """The env's place bin of 36 -> the nearest of ``place_rotations`` bins (the identity at 36)."""
    n = workspace.PLACE_ROTATIONS
    r = jnp.asarray(env_rot, jnp.int32)
    return ((r * place_rotations + n // 2) // n % place_rotations).astype(jnp.int32)


def greedy_action(config: rm.RoManNetConfig, stride: int, variables: dict, rgb: Array,
                  height: Array) -> Action:
    """The option's pick&place of one world: rgb uint8 [H, W, 3], height [H, W] m -> ``Action``
    (heightmap pixels, env place bin)."""
    x = view(workspace.network_input(rgb, height.astype(jnp.float32)), stride)
    p0, p1, rot = romannet_bc.greedy_pick_place(variables, x, config)
    return Action(primitive=jnp.int32(PICK_PLACE), p0=env_pixel(p0, stride),
                  p1=env_pixel(p1, stride), rot=rot)


@functools.lru_cache(maxsize=8)
def params_policy(config: rm.RoManNetConfig, stride: int) -> Callable:
    """``policy(variables, key, state) -> (Action, valid)`` for one world with the weights an
    argument (``rollout.run_episodes(..., params=variables)``): one compile per network config."""

    def policy(variables, key, state):
        del key  # greedy
        return (greedy_action(config, stride, variables, state.obs.rgb, state.obs.height),
                jnp.ones((), bool))

    return policy


class GRConvNetAgent:
    """Greedy RoManNet-demo pick&place option of a BC run's ``{"pick", "place"}`` GR-ConvNets.

    Attributes:
      config: the nets' ``RoManNetConfig`` (GR-ConvNet, view shape, place bins).
      stride: heightmap subsampling of the view.
      variables: ``{"pick": ..., "place": ...}`` Flax variables.
    """

    def __init__(self, config: rm.RoManNetConfig, stride: int, variables: dict):
        self.config, self.stride, self.variables = config, stride, variables

    @property
    def rollout_policy(self) -> Callable:
        """``policy(variables, key, state)``: the compiled-once policy of ``params_policy``."""
        return params_policy(self.config, self.stride)

    def policy(self, key, state):
        """(Action, valid = True) of one world's ``EnvState`` (the pick&place option signature)."""
        return self.rollout_policy(self.variables, key, state)

    __call__ = policy
