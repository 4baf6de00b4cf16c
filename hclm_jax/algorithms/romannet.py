"""RoManNet (Kumra et al., RA-L 2022) as HCLM's baseline: pure functions over pytrees (paper V-B).

"RoManNet ... employs three independent GR-ConvNet to model the pick, place, and push actions
rather than a hierarchical policy structure. It augments rewards by TPG and reduces unnecessary
exploration by LAE. The policy is entirely trained via RL." (HCLM paper, section V-B). Facts on
the release (``skumra/romannet``) are in docs/romannet-release-facts.md; what is ours is said
where it is chosen and in ``RoManNetConfig``.

Networks (``init_variables``, ``q_for_bins``, ``q_maps``)
  Three independent ``GRConvNet``s, ``variables = {"push": ..., "pick": ..., "place": ...}``, on
  the 4-channel RGB-D input [R, G, B, h] (``grconvnet.rgbd_input`` of Ravens' normalised
  6 channels). Rotations as the release handles them: the image is padded to a square of side
  S (``padded_side``: at least the diagonal, a multiple of 4), rotated by -theta_k, passed
  through the network, the Q map rotated back by +theta_k and cropped, so every map is in the
  env's image frame: Q_push [B, K_push, H, W] (K_push = 12, the env's push bins), Q_pick
  [B, 1, H, W] (suction: one pick rotation), Q_place [B, K_place, H, W] (K_place = 36 by
  default, the env's place bins; a divisor of 36 maps bin j to env bin j * 36 / K_place).

Our env's pick&place is ONE action (pick pixel p0, place pixel p1, rotation); RoManNet's release
grasps and places in two steps, with the place forced after a successful grasp. Ours (the
decision this module implements):
  - **Selection** (``greedy_action``, the HCLM paper's "highest Q value across all dense Q
    maps"): the global max over the three maps picks the primitive: push if max Q_push exceeds
    both max Q_pick and max Q_place, else pick&place. A push executes the argmax of Q_push; a
    pick&place picks at the argmax of Q_pick and places at the argmax (pixel and rotation) of
    Q_place, whichever of the two maps held the global max.
  - **Exploration** (``select_action``): with probability epsilon (LAE's), the primitive is a
    coin flip between push and pick&place and each pixel (and rotation) is drawn uniformly from
    the ``explore_top_k`` largest entries of its map (the release's rule).
  - **Targets** (``transition_loss``): each net learns only from its own primitive's
    experience. A push transition updates Q_push at (k, u, v) towards
    ``y = r_push + gamma eta V'(o_t)``; a pick&place transition updates Q_pick at p0 towards
    ``y_pick = r_pick + gamma eta Q'_place(o_tm1, k1, p1)`` (the value of the forced place that
    follows a grasp in the release, read from the target place net on the same observation,
    since ours does not observe the held state) and Q_place at (k1, p1) towards
    ``y_place = r_place + gamma eta V'(o_t)``. V'(o) = the global max of the three target maps
    (the greedy's value); eta = 1 only when the reward is positive and the step not terminal
    (``q_targets.bootstrap_weight``, the release's "future = 0 when the reward is 0").

TPG (``tpg_rewards``, ``tpg_label_weights``)
  Task-progress-based rewards (the release's ``reward_type`` 2 read with our task progress in
  place of the stack height): a push earns ``push_reward`` when it changed the scene
  (``scene_changed``, the release's depth-change test); a pick earns ``pick_reward`` when an
  object was held after the lift and progress did not fall; a place earns
  ``place_reward_scale * (1 + progress_t)`` when progress rose (the release pays the new stack
  height). The label is spread around the executed pixel: every pixel of a (2h+1)^2 square
  centred on it gets the executed pixel's target, its Huber loss weighted by a Gaussian of the
  distance (``label_sigma``), peak 1.

LAE (``lae_init``, ``lae_update``)
  eps_t = beta f(L) + (1 - beta) eps_{t-1}, f(L) = tanh(L / (2 sigma)), L the mean of the last
  ``lae_window`` training losses (window initialised to ``lae_window_init``), as the release.

The Q-learning update of the three nets (replay batch, train state, loss, jitted step) is
``romannet_update``; the training loop is ``hclm_jax.training.romannet_train``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.algorithms import q_targets
from hclm_jax.env.env import PICK_PLACE, PUSH
from hclm_jax.networks import grconvnet, image_ops
from hclm_jax.networks.grconvnet import GRConvNet, GRConvNetConfig

Array = jax.Array
NETS = ("push", "pick", "place")


@dataclasses.dataclass(frozen=True)
class RoManNetConfig:
    """RoManNet's networks, TPG, LAE and Q-learning constants (frozen, hashable: a static jit
    argument). "Release" = ``skumra/romannet`` (docs/romannet-release-facts.md); "ours" = chosen
    here where neither the HCLM paper nor the release fixes the value for our env.

    Attributes:
      network: GR-ConvNet of each of the three nets (``in_channels`` must be 4, RGB-D).
        Release: width 32, 5 residual blocks.
      image_shape: (H, W) of the maps (the env heightmap subsampled by the run's stride).
      push_rotations: push bins; must be the env's 12 (``workspace.PUSH_ROTATIONS``). The
        release uses 16 for every primitive; ours follows our action space.
      place_rotations: place bins, a divisor of the env's 36; bin j is env bin j * 36 / n.
        Ours: 36 (the env's and Transporter's).
      gamma: discount. Release: 0.5.
      huber_delta: Huber threshold. Release: 1 (``SmoothL1Loss``).
      label_half_size: h of the (2h+1)^2 TPG label square, pixels. Ours: 2 (5 x 5, the
        release's ``filter_type`` 3 support and ``hrl_config.TPG_CONFIG``).
      label_sigma: Gaussian std of the label weights, pixels. Ours: 1.1, OpenCV's sigma for the
        release's 5 x 5 Gaussian kernel (``cv2.GaussianBlur`` with sigma 0); the release uses
        the kernel only as support (uniform weights), which a large sigma reproduces.
      push_reward: TPG reward of a push that changed the scene. Release: 0.5.
      pick_reward: TPG reward of a successful pick. Release: 1.0.
      place_reward_scale: a place that raised progress earns this times (1 + progress_t).
        Release: 1.0 (times the stack height).
      change_min_height: a pixel counts as changed when its height moved by more than this, m.
        Release: 0.01.
      change_max_height: ... and by less than this, m. Release: 0.3.
      change_fraction: a push changed the scene when more than this fraction of the pixels
        changed. Ours: 0.006, the release's 300 pixels of its 224 x 224 map.
      lae_beta: LAE's smoothing beta. Release: 0.25.
      lae_sigma: LAE's sigma. Release: 0.33.
      lae_epsilon0: epsilon before the first update. Release: 0.5.
      lae_window: losses averaged. Release: 10.
      lae_window_init: initial window entries. Release: 1.0 (ones).
      explore_top_k: an exploring action draws each pixel among the k largest entries of its
        map. Release: 10.
      learning_rate: SGD step size. Release: 1e-4.
      momentum: SGD momentum. Release: 0.9.
      weight_decay: L2 weight decay. Release: 2e-5.
      target_update_period: updates between hard copies into the target nets that give V'. Ours:
        100, HCLM's (the release has no target network; it bootstraps from the online value).
      eval_epsilon: epsilon in validation and test. Ours: 0 (greedy; the release explores
        only in training).
    """

    network: GRConvNetConfig = dataclasses.field(default_factory=GRConvNetConfig)
    image_shape: tuple[int, int] = workspace.IMAGE_SHAPE
    push_rotations: int = workspace.PUSH_ROTATIONS
    place_rotations: int = workspace.PLACE_ROTATIONS
    gamma: float = 0.5
    huber_delta: float = 1.0
    label_half_size: int = 2
    label_sigma: float = 1.1
    push_reward: float = 0.5
    pick_reward: float = 1.0
    place_reward_scale: float = 1.0
    change_min_height: float = 0.01
    change_max_height: float = 0.3
    change_fraction: float = 0.006
    lae_beta: float = 0.25
    lae_sigma: float = 0.33
    lae_epsilon0: float = 0.5
    lae_window: int = 10
    lae_window_init: float = 1.0
    explore_top_k: int = 10
    learning_rate: float = 1e-4
    momentum: float = 0.9
    weight_decay: float = 2e-5
    target_update_period: int = 100
    eval_epsilon: float = 0.0

    def __post_init__(self):
        check.instance_of(self, "network", GRConvNetConfig)
        check.require(self, "network.in_channels", self.network.in_channels == 4,
                      "4 (RGB-D)", self.network.in_channels)
        check.require(self, "image_shape", len(tuple(self.image_shape)) == 2
                      and all(isinstance(n, int) and n >= 1 for n in self.image_shape),
                      "(H, W) of positive ints")
        check.require(self, "push_rotations", self.push_rotations == workspace.PUSH_ROTATIONS,
                      f"the env's {workspace.PUSH_ROTATIONS} push bins")
        check.positive_int(self, "place_rotations")
        check.require(self, "place_rotations",
                      workspace.PLACE_ROTATIONS % self.place_rotations == 0,
                      f"a divisor of the env's {workspace.PLACE_ROTATIONS} place bins")
        check.real(self, "gamma", 0, 1, high_open=True)
        for name in ("huber_delta", "label_sigma", "lae_sigma", "learning_rate",
                     "change_max_height"):
            check.real(self, name, 0, low_open=True)
        check.non_negative_int(self, "label_half_size", note="pixels")
        for name in ("push_reward", "pick_reward", "place_reward_scale", "change_min_height",
                     "weight_decay", "lae_window_init"):
            check.real(self, name, 0)
        check.require(self, "change_max_height", self.change_max_height > self.change_min_height,
                      "> change_min_height")
        for name in ("change_fraction", "lae_beta", "lae_epsilon0", "eval_epsilon"):
            check.real(self, name, 0, 1)
        check.real(self, "momentum", 0, 1, high_open=True)
        for name in ("lae_window", "explore_top_k", "target_update_period"):
            check.positive_int(self, name)

    def rotations(self, net: str) -> int:
        """Bins of ``net`` ("push", "pick" or "place")."""
        return {"push": self.push_rotations, "pick": workspace.PICK_ROTATIONS,
                "place": self.place_rotations}[net]


# -- networks ----------------------------------------------------------------------------------

def padded_side(image_shape) -> int:
    """S: the smallest multiple of 4 at least the diagonal of (H, W), so that a rotated image
    keeps every pixel and GR-ConvNet's two stride-2 stages divide it."""
    return 4 * int(math.ceil(math.hypot(*image_shape) / 4))


def init_variables(config: RoManNetConfig, key: Array) -> dict:
    """``{"push", "pick", "place"}``: three independently initialised GR-ConvNets."""
    s = padded_side(config.image_shape)
    x = jnp.zeros((1, s, s, config.network.in_channels), jnp.float32)
    keys = jax.random.split(key, len(NETS))
    net = GRConvNet(config.network)
    return {name: net.init(k, x) for name, k in zip(NETS, keys)}


def _pad_square(x: Array, side: int) -> Array:
    """[B, H, W, C] -> [B, S, S, C], zero padding (the normalised mean), image centred."""
    _, h, w, _ = x.shape
    top, left = (side - h) // 2, (side - w) // 2
    return jnp.pad(x, ((0, 0), (top, side - h - top), (left, side - w - left), (0, 0)))


def q_for_bins(net_variables: dict, x: Array, bins: Array, n_rotations: int,
               config: RoManNetConfig) -> Array:
    """Q maps of one GR-ConvNet at the given rotation bins, in the image frame.

    Args:
      net_variables: one net's Flax variables.
      x: [B, H, W, 4] RGB-D network input (``rgbd``).
      bins: [B, R] int32 bins of ``n_rotations`` to compute for each sample.
      n_rotations: the net's bins (theta_k = 2 pi k / n).
      config: ``RoManNetConfig`` (its ``network``).
    Returns:
      [B, R, H, W] float32: pad to S x S, rotate by -theta_k, GR-ConvNet, rotate back by
      +theta_k (bilinear), crop. With one rotation no resampling is done.
    """
    chex.assert_rank([x, bins], [4, 2])
    b, h, w, c = x.shape
    r = bins.shape[1]
    side = padded_side((h, w))
    xp = _pad_square(x, side)
    net = GRConvNet(config.network)
    if n_rotations == 1:
        q = net.apply(net_variables, xp)[:, None]
        q = jnp.broadcast_to(q, (b, r, side, side))
    else:
        theta = (2.0 * jnp.pi / n_rotations) * bins.astype(jnp.float32)  # [B, R]
        rot_in = jax.vmap(lambda img, th: jax.vmap(lambda t: image_ops.rotate(img, -t))(th))
        q = net.apply(net_variables, rot_in(xp, theta).reshape(b * r, side, side, c))
        q = q.reshape(b, r, side, side)
        rot_out = jax.vmap(jax.vmap(lambda m, t: image_ops.rotate(m, t)))
        q = rot_out(q, theta)
    top, left = (side - h) // 2, (side - w) // 2
    return q[:, :, top:top + h, left:left + w]


def all_bins(batch: int, n_rotations: int) -> Array:
    """[B, n] int32: every bin for every sample."""
    return jnp.broadcast_to(jnp.arange(n_rotations, dtype=jnp.int32), (batch, n_rotations))


class QMaps(NamedTuple):
    """The three dense Q maps of a batch: push [B, 12, H, W], pick [B, 1, H, W], place
    [B, K_place, H, W] (image frame)."""

    push: Array
    pick: Array
    place: Array


def q_maps(variables: dict, x: Array, config: RoManNetConfig) -> QMaps:
    """Every rotation of all three nets on ``x`` [B, H, W, 4] (acting and the target's V')."""
    b = x.shape[0]
    return QMaps(*(q_for_bins(variables[n], x, all_bins(b, config.rotations(n)),
                              config.rotations(n), config) for n in NETS))


def rgbd(rgb: Array, height: Array) -> Array:
    """[..., H, W, 3] uint8 + [..., H, W] m -> [..., H, W, 4] normalised RGB-D (Ravens' stats)."""
    return grconvnet.rgbd_input(workspace.network_input(rgb, height.astype(jnp.float32)))


# -- TPG ---------------------------------------------------------------------------------------

class TPGRewards(NamedTuple):
    """The three nets' rewards of one transition, float32 [] each."""

    push: Array
    pick: Array
    place: Array


def scene_changed(height_tm1: Array, height_t: Array, config: RoManNetConfig) -> Array:
    """[] bool: more than ``change_fraction`` of the pixels of [H, W] heightmaps (m) moved by a
    height in (``change_min_height``, ``change_max_height``) (the release's change test)."""
    chex.assert_equal_shape([height_tm1, height_t])
    d = jnp.abs(height_t.astype(jnp.float32) - height_tm1.astype(jnp.float32))
    moved = (d > config.change_min_height) & (d < config.change_max_height)
    return jnp.mean(moved.astype(jnp.float32)) > config.change_fraction


def tpg_rewards(is_push: Array, changed: Array, picked: Array, progress_tm1: Array,
                progress_t: Array, task_failed: Array, config: RoManNetConfig) -> TPGRewards:
    """TPG rewards of one transition (module docstring; all inputs [] scalars).

    Args:
      is_push: the executed primitive was a push.
      changed: ``scene_changed`` of the transition.
      picked: the pick held an object after the lift (env ``info["picked"]``).
      progress_tm1, progress_t: task progress in [0, 1] before and after.
      task_failed: the step made the task unrecoverable (every reward is then 0, ours).
    Returns:
      ``TPGRewards``: push = push_reward * changed (push steps); pick = pick_reward if picked
      and progress did not fall; place = place_reward_scale * (1 + progress_t) if progress
      rose (pick&place steps); 0 elsewhere.
    """
    chex.assert_rank([is_push, changed, picked, progress_tm1, progress_t, task_failed], 0)
    ok = jnp.logical_not(task_failed)
    is_push = jnp.asarray(is_push, bool)
    f32 = jnp.float32
    push = jnp.where(is_push & changed & ok, config.push_reward, 0.0).astype(f32)
    pick = jnp.where(~is_push & picked & (progress_t >= progress_tm1) & ok,
                     config.pick_reward, 0.0).astype(f32)
    place = jnp.where(~is_push & (progress_t > progress_tm1) & ok,
                      config.place_reward_scale * (1.0 + progress_t), 0.0).astype(f32)
    return TPGRewards(push=push, pick=pick, place=place)


def tpg_label_weights(u: Array, v: Array, shape, config: RoManNetConfig) -> Array:
    """[H, W] float32 loss weights of the TPG label at executed pixel (u, v):
    exp(-(du^2 + dv^2) / (2 sigma^2)) where |du|, |dv| <= ``label_half_size``, else 0."""
    chex.assert_rank([u, v], 0)
    rows = jnp.arange(shape[0])[:, None] - u
    cols = jnp.arange(shape[1])[None, :] - v
    h = config.label_half_size
    inside = (jnp.abs(rows) <= h) & (jnp.abs(cols) <= h)
    g = jnp.exp(-(rows**2 + cols**2).astype(jnp.float32) / (2.0 * config.label_sigma**2))
    return jnp.where(inside, g, 0.0)


def label_loss(q_tm1: Array, target: Array, u: Array, v: Array,
               config: RoManNetConfig) -> tuple[Array, Array]:
    """TPG Huber loss of one map [H, W] against ``target`` [] spread around (u, v).

    Returns (sum_p w_p Huber(Q_p - y) [] (summed as the release does), TD error Q_uv - y [])."""
    chex.assert_rank([q_tm1, target], [2, 0])
    target = jax.lax.stop_gradient(target)
    w = tpg_label_weights(u, v, q_tm1.shape, config)
    loss = jnp.sum(w * q_targets.huber_loss(q_tm1 - target, config.huber_delta))
    return loss, q_tm1[u, v] - target


# -- LAE ---------------------------------------------------------------------------------------

@flax.struct.dataclass
class LAEState:
    """Loss-adjusted exploration: ``losses`` [lae_window] float32, ``epsilon`` [] float32."""

    losses: Array
    epsilon: Array


def lae_init(config: RoManNetConfig) -> LAEState:
    return LAEState(losses=jnp.full((config.lae_window,), config.lae_window_init, jnp.float32),
                    epsilon=jnp.float32(config.lae_epsilon0))


def lae_update(state: LAEState, losses: Array, valid: Array, config: RoManNetConfig) -> LAEState:
    """Shift the ``valid`` entries of ``losses`` [n] into the window (in order), then, if any was
    valid, eps_t = beta tanh(mean(window) / (2 sigma)) + (1 - beta) eps_{t-1} (the release's
    ``explore_type`` 2: one epsilon update per env step, the window shifted per update)."""
    chex.assert_rank([losses, valid], 1)

    def push(window, lv):
        loss, ok = lv
        return jnp.where(ok, jnp.concatenate([window[1:], loss[None]]), window), None

    window, _ = jax.lax.scan(push, state.losses, (losses.astype(jnp.float32), valid))
    f = jnp.tanh(jnp.mean(window) / (2.0 * config.lae_sigma))
    eps = config.lae_beta * f + (1.0 - config.lae_beta) * state.epsilon
    return LAEState(losses=window, epsilon=jnp.where(jnp.any(valid), eps, state.epsilon))


# -- selection ---------------------------------------------------------------------------------

class Choice(NamedTuple):
    """One world's RoManNet action in map coordinates (int32 [] each unless said).

    primitive: PUSH or PICK_PLACE; push_k/u/v: push bin and pixel; pick_u/v: pick pixel;
    place_k/u/v: place bin (of ``place_rotations``) and pixel; is_random: bool, exploration
    chose it; value: float32, the global max of the three maps (greedy's value)."""

    primitive: Array
    push_k: Array
    push_u: Array
    push_v: Array
    pick_u: Array
    pick_v: Array
    place_k: Array
    place_u: Array
    place_v: Array
    is_random: Array
    value: Array


def _argmax3(q: Array) -> tuple[Array, Array, Array]:
    k, u, v = jnp.unravel_index(jnp.argmax(q.reshape(-1)), q.shape)
    return k.astype(jnp.int32), u.astype(jnp.int32), v.astype(jnp.int32)


def _top_k_draw(key: Array, q: Array, k: int) -> tuple[Array, Array, Array]:
    _, idx = jax.lax.top_k(q.reshape(-1), min(k, q.size))
    flat = idx[jax.random.randint(key, (), 0, idx.shape[0])]
    b, u, v = jnp.unravel_index(flat, q.shape)
    return b.astype(jnp.int32), u.astype(jnp.int32), v.astype(jnp.int32)


def greedy_action(push: Array, pick: Array, place: Array) -> Choice:
    """Implicit greedy selection over one world's maps push [12, H, W], pick [1, H, W], place
    [K, H, W]: the map holding the global max picks the primitive (push, or pick&place if it is
    in the pick or the place map; ties go to pick&place); pixels are each map's argmax."""
    chex.assert_rank([push, pick, place], 3)
    m_push, m_pp = jnp.max(push), jnp.maximum(jnp.max(pick), jnp.max(place))
    pk, pu, pv = _argmax3(push)
    _, gu, gv = _argmax3(pick)
    lk, lu, lv = _argmax3(place)
    prim = jnp.where(m_push > m_pp, PUSH, PICK_PLACE).astype(jnp.int32)
    return Choice(prim, pk, pu, pv, gu, gv, lk, lu, lv, jnp.bool_(False),
                  jnp.maximum(m_push, m_pp))


def select_action(key: Array, push: Array, pick: Array, place: Array, epsilon: Array,
                  config: RoManNetConfig) -> Choice:
    """Epsilon-greedy over ``greedy_action``: with probability ``epsilon`` a coin flip between
    push and pick&place, each pixel (and bin) uniform among its map's ``explore_top_k`` largest
    entries (the release's exploration)."""
    k_eps, k_prim, k_push, k_pick, k_place = jax.random.split(key, 5)
    g = greedy_action(push, pick, place)
    explore = jax.random.uniform(k_eps) < epsilon
    top = config.explore_top_k
    pk, pu, pv = _top_k_draw(k_push, push, top)
    _, gu, gv = _top_k_draw(k_pick, pick, top)
    lk, lu, lv = _top_k_draw(k_place, place, top)
    prim = jnp.where(jax.random.bernoulli(k_prim), PUSH, PICK_PLACE).astype(jnp.int32)
    rnd = Choice(prim, pk, pu, pv, gu, gv, lk, lu, lv, jnp.bool_(True), g.value)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(explore, a, b), rnd, g)


def place_bin_to_env(k: Array, config: RoManNetConfig) -> Array:
    """Place bin of ``place_rotations`` -> the env's bin of 36."""
    return (k * (workspace.PLACE_ROTATIONS // config.place_rotations)).astype(jnp.int32)
