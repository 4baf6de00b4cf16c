"""Behaviour cloning for the pick and place options: labels, loss, augmentation, optimizer.

Paper section IV-F: each demo action becomes a one-hot label Y over pixels x rotations and the
loss is the softmax cross-entropy ``L = -sum Y log softmax(Q)`` (DESIGN section 8). Functions
here are pure and act on one sample; callers ``vmap`` them over a batch and average.

Augmentation (Ravens ``utils.perturb``): a random rigid transform of the image about its centre,
rotation ~ N(0, 60 deg), translation ~ N(0, min(H, W) / 6 px) per axis (26.7 px for 320 x 160),
applied to the image and to the label pixels alike, so a label stays on the object it was on.
Ravens redraws until every label pixel stays inside the image; here ``max_tries`` candidates are
drawn at once and the first valid one is used (identity if none is, reported by ``applied``),
so it is jittable. Rotation bins of the labels are unchanged: the pick is not rotated
(1 bin), and a place bin is the rotation of the object relative to its pick, which a transform
applied to the whole scene does not change.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import chex
import jax
import jax.numpy as jnp
import optax

from hclm_jax import config_checks as check
from hclm_jax.networks import image_ops, two_stream


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Ravens augmentation settings.

    Attributes:
      theta_sigma: std of the rotation, radians. Ravens: 2 pi / 6 (60 deg).
      trans_sigma_fraction: std of the translation per axis as a fraction of min(H, W).
        Ravens: 1 / 6 (26.7 px at 320 x 160).
      max_tries: candidate transforms drawn per sample. Ours: 16 (Ravens loops until valid).
        For two uniformly placed labels on 320 x 160, 45 % of candidates are valid (NumPy
        estimate), so all 16 fail (identity, ``applied`` False) for about 1e-4 of samples.
      order: image interpolation, 0 nearest (Ravens, keeps colours exact, any dtype) or 1
        bilinear (float images only).
    """

    theta_sigma: float = 2.0 * math.pi / 6.0
    trans_sigma_fraction: float = 1.0 / 6.0
    max_tries: int = 16
    order: int = 0

    def __post_init__(self):
        check.at_least(self, "theta_sigma", 0, unit="rad")
        check.at_least(self, "trans_sigma_fraction", 0)
        check.positive_int(self, "max_tries")
        check.one_of(self, "order", (0, 1))


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """BC settings (pick and place are trained alike, each with its own optimizer).

    Attributes:
      learning_rate: Adam step size. Ravens/paper: 1e-4.
      augment: apply ``augment`` to every training sample (Ravens: yes).
      augmentation: its settings.
      flat_optimizer: run Adam over one flat vector of each network's trainable parameters
        (``optax.flatten``) instead of one Adam per parameter leaf. Same math (Adam is
        elementwise; a test checks the parameters agree), far fewer kernels and buffers per
        update: XLA:CPU's default two-stream update has 3375 fusions instead of 4433 and 599
        argument buffers instead of 1767; on one H100 the update ran 19.0 instead of 13.1-17.6
        updates/s (docs/design-notes.md "Flat Adam"). Ours. The ``default`` preset sets True;
        the field's default stays False, the layout of checkpoints written before it existed.
    """

    learning_rate: float = 1e-4
    augment: bool = True
    augmentation: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)
    flat_optimizer: bool = False

    def __post_init__(self):
        check.above(self, "learning_rate", 0)
        check.boolean(self, "augment")
        check.boolean(self, "flat_optimizer")


@chex.dataclass(frozen=True)
class RigidTransform:
    """``T(p) = pivot + R(theta) (p - pivot) + translation`` in (row, col) pixels
    (``image_ops`` convention): theta [], translation [2], pivot [2]."""

    theta: jax.Array
    translation: jax.Array
    pivot: jax.Array

    def apply_to_pixels(self, pixels: jax.Array) -> jax.Array:
        """[..., 2] (row, col) -> [..., 2] float32."""
        return image_ops.transform_pixel(pixels, self.theta, self.translation, self.pivot)


def one_hot_label(pixel: jax.Array, rotation, shape) -> jax.Array:
    """One-hot label Y (paper IV-F) of the action at ``pixel`` (row, col) and ``rotation``.

    Args:
      pixel: [2] int.
      rotation: int rotation bin.
      shape: (R, H, W).
    Returns:
      [R, H, W] float32 with a single 1.
    """
    chex.assert_shape(pixel, (2,))
    r, h, w = shape
    flat = (rotation * h + pixel[0]) * w + pixel[1]
    return jax.nn.one_hot(flat, r * h * w, dtype=jnp.float32).reshape(shape)


def softmax_cross_entropy(logits: jax.Array, label: jax.Array) -> jax.Array:
    """``-sum(Y * log softmax(Q))`` over all of [R, H, W] (one sample) -> scalar."""
    chex.assert_equal_shape([logits, label])
    chex.assert_rank(logits, 3)
    log_p = jax.nn.log_softmax(logits.reshape(-1).astype(jnp.float32))
    return -jnp.sum(jax.lax.stop_gradient(label).reshape(-1) * log_p)


def action_loss(logits: jax.Array, pixel: jax.Array, rotation) -> jax.Array:
    """Cross-entropy of logits [R, H, W] against the one-hot label of (pixel, rotation)."""
    return softmax_cross_entropy(logits, one_hot_label(pixel, rotation, logits.shape))


def argmax_action(logits: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Greedy action of logits [R, H, W]: (pixel [2] int32 (row, col), rotation bin int32)."""
    chex.assert_rank(logits, 3)
    _, h, w = logits.shape
    i = jnp.argmax(logits.reshape(-1))
    r, rest = jnp.divmod(i, h * w)
    u, v = jnp.divmod(rest, w)
    return jnp.stack([u, v]).astype(jnp.int32), r.astype(jnp.int32)


def _pixels_inside(pixels: jax.Array, image_shape) -> jax.Array:
    """[..., N, 2] -> [...] True where every pixel lies in [0, H) x [0, W)."""
    hw = jnp.asarray(image_shape, jnp.float32)
    return jnp.all((pixels >= 0) & (pixels < hw), axis=(-2, -1))


def sample_rigid_transform(key: jax.Array, image_shape, pixels: jax.Array,
                           config: AugmentConfig) -> tuple[RigidTransform, jax.Array]:
    """Draw Ravens' random rigid transform that keeps ``pixels`` inside the image.

    Args:
      key: PRNG key.
      image_shape: (H, W).
      pixels: [N, 2] label pixels (row, col).
      config: augmentation settings.
    Returns:
      (transform, applied): the first of ``max_tries`` candidates that keeps every pixel,
      unrounded and rounded, inside the image, or the identity if none does (applied False).
    """
    chex.assert_rank(pixels, 2)
    key_theta, key_trans = jax.random.split(key)
    n = config.max_tries
    thetas = config.theta_sigma * jax.random.normal(key_theta, (n,))
    sigma = config.trans_sigma_fraction * min(image_shape)
    trans = sigma * jax.random.normal(key_trans, (n, 2))
    pivot = image_ops.image_center(image_shape)
    moved = jax.vmap(lambda t, d: image_ops.transform_pixel(pixels, t, d, pivot))(thetas, trans)
    valid = _pixels_inside(moved, image_shape) & _pixels_inside(jnp.round(moved), image_shape)
    first = jnp.argmax(valid)
    applied = valid[first]
    transform = RigidTransform(theta=jnp.where(applied, thetas[first], 0.0),
                               translation=jnp.where(applied, trans[first], 0.0),
                               pivot=pivot)
    return transform, applied


def augment(key: jax.Array, images: Any, pixels: jax.Array,
            config: AugmentConfig) -> tuple[Any, jax.Array, RigidTransform, jax.Array]:
    """Ravens augmentation of one sample (module docstring).

    Args:
      key: PRNG key.
      images: a pytree of [H, W] or [H, W, C] arrays of one (H, W) (e.g. rgb uint8 and height
        float32); all get the same transform; outside the image they take 0 (black, height 0).
      pixels: [N, 2] int label pixels (row, col), e.g. pick and place.
      config: augmentation settings.
    Returns:
      (images, pixels [N, 2] int32 rounded, transform, applied).
    """
    leaves = jax.tree_util.tree_leaves(images)
    image_shape = leaves[0].shape[:2]
    for leaf in leaves:
        if leaf.shape[:2] != image_shape:
            raise ValueError(f"augment: images differ in (H, W): {leaf.shape[:2]} vs {image_shape}")
    transform, applied = sample_rigid_transform(key, image_shape, pixels, config)
    warped = jax.tree_util.tree_map(
        lambda im: image_ops.warp_rigid(im, transform.theta, transform.translation,
                                        transform.pivot, config.order, 0), images)
    new_pixels = jnp.round(transform.apply_to_pixels(pixels)).astype(jnp.int32)
    return warped, new_pixels, transform, applied


def make_optimizer(learning_rate: float, params: Any,
                   flat: bool = False) -> optax.GradientTransformation:
    """Adam for the trainable params; ``set_to_zero`` (no state, no update) for frozen CLIP
    trunk params (``two_stream.frozen_mask``).

    ``flat``: one Adam over the trainable leaves raveled into one vector (``optax.flatten``;
    ``BCConfig.flat_optimizer``). Its state is two vectors (mu, nu) of all trainable
    parameters instead of one pair per leaf, so a checkpoint of one layout does not restore
    into the other.
    """
    labels = jax.tree_util.tree_map(lambda f: "frozen" if f else "train",
                                    two_stream.frozen_mask(params))
    adam = optax.adam(learning_rate)
    return optax.multi_transform(
        {"train": optax.flatten(adam) if flat else adam, "frozen": optax.set_to_zero()}, labels)
