"""Dual-Level Action Network (DLAN): HCLM's high-level policy and push option (paper IV-B, Fig. 3).

One two-stream FCN (``two_stream.TwoStreamFCN``: CLIP RN50 trunk, frozen, or the lighter RGB
encoder; ResNet43_8s depth stream) is shared by two branches:

- **Push branch**: the FCN's U-Net decoder (skips from the RGB encoder) and depth decoder, late
  fusion by addition, one output channel, run on the observation rotated to ``n_rotations``
  (12) angles: one Q map per push direction.
- **High-level branch**: the two streams' bottleneck features (RGB 1/32, depth 1/8) of the
  UNROTATED observation only; the depth features are resized to the RGB bottleneck's size,
  concatenated, passed through a ResNet conv block, globally average-pooled and two linear
  layers give Q(push), Q(pick&place) (index order ``hrl_config.HIGH_LEVEL_PUSH = 0``,
  ``HIGH_LEVEL_PICK_PLACE = 1``).

Push-map frame (the frame of ``q_push``; conventions of ``networks.push_frame``)
-------------------------------------------------------------------------------
1. The [H, W] observation (320 x 160) is padded to an S x S square (S = ``padded_side``,
   default max(H, W) = 320) with ``transporter.OUTSIDE_VALUE`` (black table at height 0):
   ``top = (S - H) // 2`` rows above, ``left = (S - W) // 2`` columns to the left (0 and 80 for
   the defaults), so image pixel (row, col) is padded pixel (row + top, col + left).
2. Map k (k = 0 .. K-1) is computed on the padded square rotated about its centre
   ((S - 1) / 2, (S - 1) / 2) by ``push_frame.push_frame_angle(k, K) = -2 pi k / K``
   (``image_ops.rotate``, bilinear); map 0 is the padded observation itself. A push in world
   direction ``workspace.bin_to_angle(k, K)`` runs along +column in map k.
3. The maps are NOT rotated back and NOT cropped: ``q_push[b, k, u, v]`` ([B, K, S, S]) is the
   value of a push in direction bin k starting at the point shown at pixel (u, v) of rotated map
   k. ``map_to_image_pixel`` gives its image pixel (``push_frame.push_map_to_image`` on the S x S
   shape, minus the padding offset); ``image_to_map_pixel`` the inverse (nearest pixels). Map
   pixels that show padding (outside the image) are invalid pushes, and so (by default) are
   pushes whose end point leaves the workspace: ``valid_push_mask``.
   ``q_targets.seq_target`` and ``exploration.select_push`` take these maps as they are, with
   ``map_shape = (K, S, S)``.

With S = max(H, W) the image corners beyond the inscribed circle of radius S / 2 leave the
square at oblique angles (about 4 % of a 320 x 160 image, at 30/60 degrees and their mirrors;
never at 0 or 90 degrees): those pushes simply have no map pixel in those bins. Set
``padded_side`` to ceil(sqrt(H^2 + W^2)) (358 for 320 x 160) to keep every image pixel in every
bin, at 1.25x the compute.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.networks import compiled_init, image_ops, push_frame, two_stream
from hclm_jax.networks.grconvnet import GRConvNet, GRConvNetConfig, rgbd_input
from hclm_jax.networks.resnet import KERNEL_INIT, ConvBlock
from hclm_jax.networks.transporter import OUTSIDE_VALUE
from hclm_jax.networks.two_stream import TwoStreamConfig, TwoStreamFCN

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class DLANConfig:
    """DLAN settings (frozen, hashable: usable as a static jit argument).

    Attributes:
      two_stream: the shared two-stream encoder and push decoder (``TwoStreamConfig``; paper:
        CLIP RN50 frozen, ``use_clip=True``; the lighter RGB encoder when no weights exist).
      image_shape: (H, W) of the observation. ``workspace.IMAGE_SHAPE`` (320, 160).
      n_rotations: push directions K. Paper: 12 (``workspace.PUSH_ROTATIONS``).
      padded_side: side S of the square the observation is padded to before rotating; None means
        max(H, W) (Ravens' pick padding; ours). Must be >= max(H, W).
      high_width: channels of the high-level conv block. Ours: 256 (the paper gives no widths).
      high_hidden: units of the hidden linear layer of the high-level branch. Ours: 256.
      rotation_order: interpolation of the input rotations, 1 bilinear (ours, as
        ``TransporterConfig``), 0 nearest.
      push_network: ``"two-stream"`` (DLAN, the paper's) or ``"grconvnet"``: a GR-ConvNet push
        Q network on the same rotated, padded inputs (RGB + height), with no high-level branch
        (``GRConvPushNet``; the RoManNet-demo baseline's push network). S must then be a
        multiple of 4.
      grconvnet: the GR-ConvNet's settings (used with ``push_network="grconvnet"`` only).
      push_length: length (m) of a push; must equal the env's ``PrimitiveConfig.push_length``
        (paper: 15 cm; the HCLM runtime checks it). Only the end-point mask uses it.
      push_end_margin: a push is valid only if its end point (``push_length`` along its
        direction from the start pixel) lies inside the image shrunk by this margin (m) on every
        side (ours, docs/design-notes.md "Pushes that end inside the workspace": the paper's
        push may start anywhere; at CPU scale about a third of HCLM's test episodes ended with
        the target shoved off the table). 0.03: a 4 cm block pushed ahead of the cup keeps its
        centre on the table. None: every push that starts in the image is valid.
    """

    two_stream: TwoStreamConfig = dataclasses.field(default_factory=TwoStreamConfig)
    image_shape: tuple[int, int] = workspace.IMAGE_SHAPE
    n_rotations: int = workspace.PUSH_ROTATIONS
    padded_side: int | None = None
    high_width: int = 256
    high_hidden: int = 256
    rotation_order: int = 1
    push_network: str = "two-stream"
    grconvnet: GRConvNetConfig = dataclasses.field(default_factory=GRConvNetConfig)
    push_length: float = 0.15
    push_end_margin: float | None = 0.03

    def __post_init__(self):
        check.one_of(self, "push_network", PUSH_NETWORKS)
        check.instance_of(self, "grconvnet", GRConvNetConfig)
        check.instance_of(self, "two_stream", TwoStreamConfig)
        check.require(self, "image_shape",
                      len(self.image_shape) == 2 and min(self.image_shape) >= 1, "(H, W)")
        for name in ("n_rotations", "high_width", "high_hidden"):
            check.positive_int(self, name)
        if self.padded_side is not None:
            check.integer(self, "padded_side", max(self.image_shape),
                          note="max(image_shape), or None")
        check.require(self, "padded_side", self.push_network != "grconvnet" or self.side % 4 == 0,
                      "a multiple of 4 with push_network='grconvnet' (the padded side, "
                      "max(image_shape) if None)", self.side)
        check.real(self, "push_length", 0.0, low_open=True, unit="m")
        if self.push_end_margin is not None:
            check.real(self, "push_end_margin", 0.0, unit="m", note="or None")
        check.one_of(self, "rotation_order", (0, 1))

    @property
    def uses_clip(self) -> bool:
        """Whether the network has a CLIP trunk to load (the two-stream one with ``use_clip``)."""
        return self.push_network == "two-stream" and self.two_stream.use_clip

    @property
    def pixel_size(self) -> float:
        """Side (m) of one observation pixel: the workspace's y extent over H (square pixels)."""
        return (workspace.Y_BOUNDS[1] - workspace.Y_BOUNDS[0]) / self.image_shape[0]

    @property
    def side(self) -> int:
        """S, the side of the padded square (and of every push map)."""
        return self.padded_side if self.padded_side is not None else max(self.image_shape)

    @property
    def padding(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """((top, bottom), (left, right)) padding of the image into the S x S square."""
        (h, w), s = self.image_shape, self.side
        return ((s - h) // 2, s - h - (s - h) // 2), ((s - w) // 2, s - w - (s - w) // 2)

    @property
    def map_shape(self) -> tuple[int, int, int]:
        """(K, S, S): shape of one observation's push maps (``seq_target``'s ``map_shape``)."""
        return (self.n_rotations, self.side, self.side)


PUSH_NETWORKS = ("two-stream", "grconvnet")


class DLANOutput(NamedTuple):
    """DLAN outputs (float32).

    Attributes:
      q_push: [B, K, S, S] push Q maps in the push-map frame (module docstring).
      q_high: [B, 2] high-level Q values (push, pick&place).
    """

    q_push: Array
    q_high: Array


def pad_to_square(x: Array, config: DLANConfig) -> Array:
    """[B, H, W, 6] network input -> [B, S, S, 6], padded with ``OUTSIDE_VALUE``."""
    if tuple(x.shape[1:3]) != tuple(config.image_shape):
        h, w = config.image_shape
        raise ValueError(f"DLAN input must be [B, {h}, {w}, 6], got {x.shape}")
    fill = jnp.asarray(OUTSIDE_VALUE, x.dtype)
    return jax.vmap(lambda im: image_ops.pad(im, config.padding, fill))(x)


def push_frame_angles(n_rotations: int) -> Array:
    """[K] rotations applied to the padded observation for each push bin (``push_frame_angle``)."""
    return push_frame.push_frame_angle(jnp.arange(n_rotations), n_rotations)


def rotate_inputs(x: Array, config: DLANConfig) -> Array:
    """[B, H, W, 6] -> [B, K, S, S, 6]: padded and rotated copies; copy 0 is the padded input
    itself (exactly, not resampled)."""
    xp = pad_to_square(x, config)
    fill = jnp.asarray(OUTSIDE_VALUE, x.dtype)
    angles = push_frame_angles(config.n_rotations)[1:]
    rotated = jax.vmap(lambda im: image_ops.rotate_many(im, angles, None, config.rotation_order,
                                                        fill))(xp)  # [B, K - 1, S, S, 6]
    return jnp.concatenate([xp[:, None], rotated], axis=1)


def rotate_inputs_for_bins(x: Array, bins: Array, config: DLANConfig) -> Array:
    """[B, H, W, 6], bins [B, N] int -> [B, N, S, S, 6]: the copies of ``rotate_inputs`` for the
    given push bins only (bin 0 exactly the padded input)."""
    xp = pad_to_square(x, config)
    fill = jnp.asarray(OUTSIDE_VALUE, x.dtype)
    angles = push_frame_angles(config.n_rotations)[bins]  # [B, N]

    def one(im, a, k):
        rot = image_ops.rotate_many(im, a, None, config.rotation_order, fill)
        return jnp.where((k == 0)[:, None, None, None], im[None], rot)

    return jax.vmap(one)(xp, angles, bins)


class HighLevelHead(nn.Module):
    """High-level branch: (RGB [B, h, w, C1], depth [B, h', w', C2] bottlenecks) -> [B, 2]."""

    width: int
    hidden: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, rgb_bottleneck: Array, depth_bottleneck: Array) -> Array:
        b, h, w, _ = rgb_bottleneck.shape
        depth = jax.image.resize(depth_bottleneck.astype(jnp.float32),
                                 (b, h, w, depth_bottleneck.shape[-1]), "linear")
        x = jnp.concatenate([rgb_bottleneck.astype(jnp.float32), depth], axis=-1).astype(self.dtype)
        x = ConvBlock((self.width,) * 3, 1, True, self.dtype, name="conv_block")(x)
        x = jnp.mean(x.astype(jnp.float32), axis=(1, 2))
        x = nn.relu(nn.Dense(self.hidden, kernel_init=KERNEL_INIT, name="fc1")(x))
        return nn.Dense(workspace.NUM_HIGH_LEVEL_ACTIONS, kernel_init=KERNEL_INIT, name="fc2")(x)


class DLAN(nn.Module):
    """DLAN: x [B, H, W, 6] (``workspace.network_input``) -> ``DLANOutput``.

    Methods (all share the same parameters: ``fcn`` and ``high_level``):
      ``__call__(x)``: both branches, K rotations of x.
      ``from_rotated(x_rot)``: both branches from given rotated copies [B, K, S, S, 6] whose copy
        0 is the unrotated padded input; the high level reads only copy 0.
      ``q_high_only(x)``: [B, 2], one unrotated pass; under ``jit`` the decoders are dead code.
    """

    config: DLANConfig

    def setup(self):
        cfg = self.config
        self.fcn = TwoStreamFCN(cfg.two_stream, 1, "add")
        self.high_level = HighLevelHead(cfg.high_width, cfg.high_hidden,
                                        jnp.dtype(cfg.two_stream.dtype))

    def __call__(self, x: Array) -> DLANOutput:
        return self.from_rotated(rotate_inputs(x, self.config))

    def from_rotated(self, x_rot: Array) -> DLANOutput:
        b, k, s0, s1, c = x_rot.shape
        maps, (rgb_b, depth_b) = self.fcn(x_rot.reshape(b * k, s0, s1, c), return_bottleneck=True)
        q_push = maps.reshape(b, k, s0, s1).astype(jnp.float32)
        # Only the unrotated copy (index 0 of each observation) reaches the high level.
        rgb_b = rgb_b.reshape(b, k, *rgb_b.shape[1:])[:, 0]
        depth_b = depth_b.reshape(b, k, *depth_b.shape[1:])[:, 0]
        return DLANOutput(q_push=q_push, q_high=self.high_level(rgb_b, depth_b))

    def q_high_only(self, x: Array) -> Array:
        _, (rgb_b, depth_b) = self.fcn(pad_to_square(x, self.config), return_bottleneck=True)
        return self.high_level(rgb_b, depth_b)


class GRConvPushNet(nn.Module):
    """GR-ConvNet push Q maps with DLAN's interface: x [B, H, W, 6] -> ``DLANOutput``.

    One ``GRConvNet`` (RGB + height, ``grconvnet.rgbd_input``) on each of the K rotated, padded
    copies of ``rotate_inputs``, so ``q_push`` [B, K, S, S] is in DLAN's push-map frame; there
    is no high-level branch: ``q_high`` is zeros [B, 2] (used with ``HRLConfig.high_level``
    other than "learned"). The RoManNet-demo baseline's push network (DESIGN section 9).
    """

    config: DLANConfig

    def setup(self):
        self.push = GRConvNet(self.config.grconvnet)

    def __call__(self, x: Array) -> DLANOutput:
        return self.from_rotated(rotate_inputs(x, self.config))

    def from_rotated(self, x_rot: Array) -> DLANOutput:
        b, k, s0, s1, c = x_rot.shape
        q = self.push(rgbd_input(x_rot.reshape(b * k, s0, s1, c)))
        return DLANOutput(q_push=q.reshape(b, k, s0, s1).astype(jnp.float32),
                          q_high=jnp.zeros((b, workspace.NUM_HIGH_LEVEL_ACTIONS), jnp.float32))

    def q_high_only(self, x: Array) -> Array:
        return jnp.zeros((x.shape[0], workspace.NUM_HIGH_LEVEL_ACTIONS), jnp.float32)


def make_network(config: DLANConfig) -> nn.Module:
    """The Flax module of ``config.push_network``: ``DLAN`` or ``GRConvPushNet``."""
    return GRConvPushNet(config) if config.push_network == "grconvnet" else DLAN(config)


def init_variables(config: DLANConfig, key: Array, batch_size: int = 1,
                   load_clip: bool = True) -> dict:
    """Flax variables of ``make_network(config)`` (``module.init`` under jit; slow to compile on
    CPU).

    With ``uses_clip`` the CLIP trunk is filled from ``config.two_stream.clip_weights`` unless
    ``load_clip`` is False (``two_stream.load_clip_weights``).
    """
    x = jnp.zeros((batch_size, *config.image_shape, 6), jnp.float32)
    variables = dict(compiled_init.jitted_init(make_network(config))(key, x))
    if config.uses_clip and load_clip:
        variables = two_stream.load_clip_weights(variables, config.two_stream)
    return variables


# ---------------------------------------------------------------------------------------------
# Push-map <-> image pixels (module docstring).
# ---------------------------------------------------------------------------------------------


def map_to_image_pixel(k: Array, u: Array, v: Array, config: DLANConfig
                       ) -> tuple[Array, Array, Array]:
    """Image pixel (row, col) where the push (k, u, v) of the push maps starts (nearest pixel).

    Returns:
      (row, col, inside): int32 and bool (True where the pixel lies inside the [H, W] image,
      i.e. the push is valid). Use ``Action.p0 = (row, col)``, ``rot = k`` (bin of K).
    """
    (top, _), (left, _) = config.padding
    side = config.side
    pu, pv, _ = push_frame.push_map_to_image(u, v, k, config.n_rotations, (side, side))
    row, col = pu - top, pv - left
    h, w = config.image_shape
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    return row.astype(jnp.int32), col.astype(jnp.int32), inside


def image_to_map_pixel(row: Array, col: Array, k: Array, config: DLANConfig
                       ) -> tuple[Array, Array, Array]:
    """Pixel (u, v) of push map k showing image pixel (row, col) (nearest), and whether it lies
    inside the S x S map."""
    (top, _), (left, _) = config.padding
    side = config.side
    return push_frame.image_to_push_map(jnp.asarray(row) + top, jnp.asarray(col) + left, k,
                                       config.n_rotations, (side, side))


def image_to_push_frames(image: Array, config: DLANConfig, fill=0) -> Array:
    """Gather an [H, W] image into the K push-map frames: [K, S, S] (nearest, by
    ``map_to_image_pixel``); pixels showing no image pixel take ``fill``. E.g. heights for
    ``exploration.random_push_mask``."""
    k, s, _ = config.map_shape
    kk, uu, vv = jnp.meshgrid(jnp.arange(k), jnp.arange(s), jnp.arange(s), indexing="ij")
    row, col, inside = map_to_image_pixel(kk, uu, vv, config)
    h, w = config.image_shape
    vals = image[jnp.clip(row, 0, h - 1), jnp.clip(col, 0, w - 1)]
    return jnp.where(inside, vals, jnp.asarray(fill, image.dtype))


def push_start_mask(config: DLANConfig) -> Array:
    """[K, S, S] bool: map pixels whose push starts inside the image (``map_to_image_pixel``)."""
    return image_to_push_frames(jnp.ones(config.image_shape, bool), config, False)


def push_end_mask(config: DLANConfig) -> Array:
    """[K, S, S] bool: map pixels whose push ENDS inside the image shrunk by
    ``config.push_end_margin`` (all True when it is None).

    In map k a push runs along +column (``push_frame``), so it ends ``L = round(push_length /
    pixel_size)`` columns to the right of its start: the mask is the shrunk image gathered into
    the push frames, shifted left by L columns (False where the end leaves the square).
    """
    k, s, _ = config.map_shape
    if config.push_end_margin is None:
        return jnp.ones((k, s, s), bool)
    h, w = config.image_shape
    m = int(math.ceil(config.push_end_margin / config.pixel_size - 1e-6))
    inner = jnp.zeros((h, w), bool)
    if 2 * m < min(h, w):
        inner = inner.at[m:h - m, m:w - m].set(True)
    ends = image_to_push_frames(inner, config, False)
    shift = int(round(config.push_length / config.pixel_size))
    if shift >= s:
        return jnp.zeros((k, s, s), bool)
    return jnp.pad(ends[:, :, shift:], ((0, 0), (0, 0), (0, shift)), constant_values=False)


def valid_push_mask(config: DLANConfig) -> Array:
    """[K, S, S] bool: the pushes DLAN may choose and learn: ``push_start_mask`` (starts inside
    the image) and ``push_end_mask`` (ends inside the workspace, unless the margin is None)."""
    return push_start_mask(config) & push_end_mask(config)


def invalid_to(q_push: Array, config: DLANConfig, value: float = -jnp.inf) -> Array:
    """``q_push`` [..., K, S, S] with pixels outside ``valid_push_mask`` set to ``value``."""
    return jnp.where(valid_push_mask(config), q_push, value)


def diagonal_side(image_shape) -> int:
    """ceil(sqrt(H^2 + W^2)): the ``padded_side`` that keeps every pixel in every push bin."""
    return int(math.ceil(math.hypot(*image_shape)))
