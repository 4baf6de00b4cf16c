"""Transporter pick (attention) and place (transport) heads in Flax (DESIGN section 7).

Zeng et al., Transporter Networks (CoRL 2020), and HCLM section IV-C (two-stream variant).
Both heads read Ravens' 6-channel input x [B, H, W, 6] (``workspace.network_input``) and return
logits over pixels x rotations, [B, R, H, W] (softmax over all R*H*W entries: ``algorithms.bc``).

- Pick (``PickNet``): one FCN with 1 output channel on the input (Ravens' 1 pick rotation);
  with ``pick_rotations`` > 1 the input is first padded to a square (320 x 320 for the
  320 x 160 heightmap), rotated to the angles about the square's centre, and the maps are
  rotated back and cropped to [B, R, H, W]. (Ravens pads to the square even without
  rotations; that only doubles the cost, so we don't.)
- Resolution (``downsample``, ours): both heads may run on the input average-pooled by an
  integer factor; their logits are bilinearly resized back to the heightmap's [H, W], so the
  interface (pixels, labels, losses) does not change.
- Place (``PlaceNet``): a key FCN on the input padded by ``pad`` (32) on every side gives
  [B, H + 2 pad, W + 2 pad, K]; a query FCN on ``crop_size`` x ``crop_size`` (64) crops centred
  on the pick pixel, of the input rotated by each of ``place_rotations`` (36) angles about that
  pixel, gives [B, R, 64, 64, K]; their cross-correlation gives logits [B, R, H, W] with

      logits[r, u, v] = sum_{i, j, k} key[u + i + pad - crop/2, v + j + pad - crop/2, k]
                                      * query[r, i, j, k]

  (the query's centre pixel i = j = crop/2 lands on (u, v)). Ravens computes the same by a
  valid convolution with the 64 x 64 kernel zero-padded to 65 x 65. K = ``feature_dim`` (Ravens:
  3).
- Rotation bin r (angle 2 pi r / R, ``image_ops`` convention) rotates the query crop's content
  by +2 pi r / R in the (x = column, y = row) frame, which is a positive world yaw: a place at
  bin r rotates the held object by ``workspace.bin_to_angle(r, R)`` about z relative to how it
  was picked.
- Backbones: ``"resnet43"`` (the original Transporter, ResNet43_8s) or ``"two_stream"`` (HCLM:
  ``two_stream.TwoStreamFCN``, fused by ``"add"`` for pick and by a 1x1 conv over the
  concatenation for the place key and query nets).
- Outside the image (padding, rotation fill) the input takes the normalised value of raw
  black colour at height 0, as if the table went on empty: ``OUTSIDE_VALUE``. Ravens pads with
  that value but fills rotations with 0 after normalisation; we use one value for both.
"""
from __future__ import annotations

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.networks import compiled_init, image_ops, two_stream
from hclm_jax.networks.resnet import ResNet43_8s, ResNet43Config
from hclm_jax.networks.two_stream import TwoStreamConfig, TwoStreamFCN

BACKBONES = ("resnet43", "two_stream")
CORRELATIONS = ("conv", "fft")
CORRELATION_PRECISIONS = {"highest": jax.lax.Precision.HIGHEST, "default": jax.lax.Precision.DEFAULT}
# Normalised [R, G, B, h, h, h] of raw colour 0 at height 0 (NumPy: no JAX work on import).
OUTSIDE_VALUE = (tuple(float(a) for a in workspace.normalize_color(np.zeros(3, np.uint8)))
                 + (float(workspace.normalize_height(np.zeros((), np.float32))),) * 3)


@dataclasses.dataclass(frozen=True)
class TransporterConfig:
    """Pick/place head settings.

    Attributes:
      backbone: "resnet43" (original Transporter) or "two_stream" (HCLM).
      resnet: ResNet43_8s settings for the "resnet43" backbone (Ravens width 64).
      two_stream: two-stream settings for the "two_stream" backbone.
      image_shape: (H, W) of the input; ``workspace.IMAGE_SHAPE`` (320, 160).
      pick_rotations: ``workspace.PICK_ROTATIONS`` (1).
      place_rotations: ``workspace.PLACE_ROTATIONS`` (36).
      crop_size: side of the place query crop; Ravens 64. Even.
      pad: padding of the key image; Ravens crop_size / 2 = 32; at least crop_size / 2.
      feature_dim: channels K of the key/query features; Ravens 3.
      rotation_order: interpolation of rotations, 1 bilinear (ours), 0 nearest (Ravens).
      correlation: how the transport cross-correlation is computed: "conv" (a VALID
        convolution with the query as kernel, as Ravens) or "fft" (the same sum by real FFTs
        of the padded key and query, ``cross_correlate_fft``; equal to float32 rounding and
        about 100x fewer FLOPs at crop 32, which is what makes a 2-core CPU preset possible:
        docs/design-notes.md). Ours.
      correlation_precision: ``jax.lax.Precision`` of the "conv" correlation: "highest" (exact
        float32, Ravens' numerics) or "default" (the backend's fast path: TF32 / bfloat16 passes
        on GPUs); ``presets.correlation_precision`` picks it per backend. Ours.
      downsample: the networks run at ``image_shape / downsample``: the input is average-pooled
        by ``downsample`` x ``downsample``, and the logits are bilinearly resized back to
        ``image_shape`` (so labels, actions and losses stay in heightmap pixels). ``crop_size``
        and ``pad`` count pixels of the pooled image. Ravens / paper: 1; the ``cpu`` preset: 2
        (6.25 mm pixels, the crop of 32 then covers Ravens' 64 x 3.125 mm). Ours.
    """

    backbone: str = "resnet43"
    resnet: ResNet43Config = dataclasses.field(default_factory=ResNet43Config)
    two_stream: TwoStreamConfig = dataclasses.field(default_factory=TwoStreamConfig)
    image_shape: tuple[int, int] = workspace.IMAGE_SHAPE
    pick_rotations: int = workspace.PICK_ROTATIONS
    place_rotations: int = workspace.PLACE_ROTATIONS
    crop_size: int = 64
    pad: int = 32
    feature_dim: int = 3
    rotation_order: int = 1
    correlation: str = "conv"
    correlation_precision: str = "highest"
    downsample: int = 1

    @property
    def net_shape(self) -> tuple[int, int]:
        """(H, W) the FCNs run at: ``image_shape`` divided by ``downsample``."""
        return (self.image_shape[0] // self.downsample, self.image_shape[1] // self.downsample)

    def __post_init__(self):
        check.one_of(self, "backbone", BACKBONES)
        check.require(self, "image_shape",
                      len(self.image_shape) == 2 and min(self.image_shape) >= 1, "(H, W)")
        check.positive_int(self, "downsample")
        h, w = self.image_shape
        check.require(self, "downsample", h % self.downsample == 0 and w % self.downsample == 0,
                      f"an int dividing image_shape {(h, w)}")
        check.one_of(self, "correlation", CORRELATIONS)
        check.one_of(self, "correlation_precision", CORRELATION_PRECISIONS)
        for name in ("pick_rotations", "place_rotations", "feature_dim", "crop_size"):
            check.positive_int(self, name)
        check.require(self, "crop_size", self.crop_size % 2 == 0, "even")
        check.at_least(self, "pad", self.crop_size // 2, note="crop_size / 2")
        check.one_of(self, "rotation_order", (0, 1))


def make_fcn(config: TransporterConfig, out_dim: int, fusion: str, name: str) -> nn.Module:
    """The backbone FCN: [B, H, W, 6] -> [B, H, W, out_dim]."""
    if config.backbone == "resnet43":
        return ResNet43_8s(config.resnet, out_dim, name=name)
    return TwoStreamFCN(config.two_stream, out_dim, fusion, name=name)


def cross_correlate(key: jax.Array, query: jax.Array, out_hw, offset: int,
                    precision: str = "highest") -> jax.Array:
    """Transport cross-correlation of one sample (module docstring).

    Args:
      key: [H + 2 pad, W + 2 pad, K] key features.
      query: [R, S, S, K] query features of the R rotated crops.
      out_hw: (H, W).
      offset: pad - S // 2 (>= 0).
      precision: "highest" or "default" (``TransporterConfig.correlation_precision``).
    Returns:
      [R, H, W] float32: ``out[r, u, v] = sum key[u + offset + i, v + offset + j, k] *
      query[r, i, j, k]``.
    """
    rhs = jnp.transpose(query, (1, 2, 3, 0))  # [S, S, K, R] (HWIO)
    out = jax.lax.conv_general_dilated(
        key[None].astype(jnp.float32), rhs.astype(jnp.float32), (1, 1), "VALID",
        dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=CORRELATION_PRECISIONS[precision])[0]
    out = out[offset:offset + out_hw[0], offset:offset + out_hw[1]]
    return jnp.transpose(out, (2, 0, 1))


def cross_correlate_fft(key: jax.Array, query: jax.Array, out_hw, offset: int) -> jax.Array:
    """``cross_correlate`` by FFT: same arguments and result (to float32 rounding).

    With the query zero-padded to the key's size P x Q, the circular cross-correlation
    ``c[m, n] = sum key[(m + i) mod P, (n + j) mod Q] q[i, j]`` is ``irfft2(rfft2(key) *
    conj(rfft2(q)))``; for the rows m = u + offset kept here, m + i <= H + pad + S / 2 - 2 < P
    (pad >= S / 2), so nothing wraps and it equals the VALID correlation. Cost per sample:
    O((K + R K + R) P Q log(P Q)) instead of R S^2 K H W multiply-adds.
    """
    p, q = key.shape[0], key.shape[1]
    s = query.shape[1]
    k_f = jnp.fft.rfft2(key.astype(jnp.float32), axes=(0, 1))  # [P, Q/2+1, K]
    qp = jnp.pad(query.astype(jnp.float32), ((0, 0), (0, p - s), (0, q - s), (0, 0)))
    q_f = jnp.fft.rfft2(qp, axes=(1, 2))  # [R, P, Q/2+1, K]
    prod = jnp.sum(k_f[None] * jnp.conj(q_f), axis=-1)  # [R, P, Q/2+1]
    out = jnp.fft.irfft2(prod, s=(p, q), axes=(1, 2))  # [R, P, Q]
    return out[:, offset:offset + out_hw[0], offset:offset + out_hw[1]]


def pool(x: jax.Array, factor: int) -> jax.Array:
    """Average pooling of [B, H, W, C] by ``factor`` (dividing H and W): [B, H/f, W/f, C]."""
    if factor == 1:
        return x
    b, h, w, c = x.shape
    return x.reshape(b, h // factor, factor, w // factor, factor, c).mean(axis=(2, 4))


def resize_logits(logits: jax.Array, hw) -> jax.Array:
    """Bilinear resize (half-pixel centres) of logits [B, R, h, w] to [B, R, hw[0], hw[1]]."""
    if tuple(logits.shape[2:]) == tuple(hw):
        return logits
    return jax.image.resize(logits, (*logits.shape[:2], *hw), "bilinear")


def pooled_pixel(pixel: jax.Array, factor: int) -> jax.Array:
    """Heightmap pixel (row, col) [..., 2] as a float position in the ``pool``-ed image (the
    centre of full pixel r is at (r + 0.5) / f - 0.5 there)."""
    pixel = jnp.asarray(pixel, jnp.float32)
    return pixel if factor == 1 else (pixel + 0.5) / factor - 0.5


def _square_padding(hw) -> tuple[tuple[int, int], tuple[int, int]]:
    side = max(hw)
    dh, dw = side - hw[0], side - hw[1]
    return (dh // 2, dh - dh // 2), (dw // 2, dw - dw // 2)


class PickNet(nn.Module):
    """Pick attention: x [B, H, W, 6] -> logits [B, pick_rotations, H, W]."""

    config: TransporterConfig

    @nn.compact
    def __call__(self, x):
        cfg = self.config
        fill = jnp.asarray(OUTSIDE_VALUE, x.dtype)
        full_hw = x.shape[1:3]
        x = pool(x, cfg.downsample)
        b, h, w, _ = x.shape
        fcn = make_fcn(cfg, 1, "add", "fcn")
        n_rot = cfg.pick_rotations
        if n_rot == 1:  # no rotation: no square padding needed
            logits = fcn(x)[None, ..., 0]  # [1, B, H, W]
            return resize_logits(jnp.moveaxis(logits, 0, 1).astype(jnp.float32), full_hw)
        (top, _), (left, _) = padding = _square_padding((h, w))
        xp = jax.vmap(lambda im: image_ops.pad(im, padding, fill))(x)  # [B, S, S, 6]
        angles = image_ops.rotation_angles(n_rot)
        rot = jax.vmap(lambda im: image_ops.rotate_many(im, angles, None, cfg.rotation_order,
                                                        fill))(xp)  # [B, R, S, S, 6]
        s = xp.shape[1]
        out = fcn(rot.reshape(b * n_rot, s, s, 6)).reshape(b, n_rot, s, s, 1)
        # Rotate each map back by -angle (Ravens fills the outside with logit 0).
        unrot = jax.vmap(jax.vmap(lambda m, a: image_ops.rotate(m, -a, None,
                                                                cfg.rotation_order, 0.0),
                                  (0, 0)), (0, None))(out, angles)
        logits = jnp.moveaxis(unrot, 1, 0)
        logits = logits[:, :, top:top + h, left:left + w, 0]  # [R, B, H, W]
        return resize_logits(jnp.moveaxis(logits, 0, 1).astype(jnp.float32), full_hw)


class PlaceNet(nn.Module):
    """Place transport: x [B, H, W, 6], pick pixel [B, 2] int (row, col) ->
    logits [B, place_rotations, H, W]."""

    config: TransporterConfig

    @nn.compact
    def __call__(self, x, pick_pixel):
        cfg = self.config
        fill = jnp.asarray(OUTSIDE_VALUE, x.dtype)
        full_hw = x.shape[1:3]
        x = pool(x, cfg.downsample)
        pick_pixel = pooled_pixel(pick_pixel, cfg.downsample)
        b, h, w, c = x.shape
        s, n_rot = cfg.crop_size, cfg.place_rotations
        key_in = jax.vmap(lambda im: image_ops.pad(im, cfg.pad, fill))(x)
        key = make_fcn(cfg, cfg.feature_dim, "conv", "key")(key_in)  # [B, H+2p, W+2p, K]
        angles = image_ops.rotation_angles(n_rot)
        crops = jax.vmap(lambda im, p: image_ops.rotated_crops(
            im, p, angles, s, cfg.rotation_order, fill))(x, pick_pixel)  # [B, R, S, S, 6]
        query = make_fcn(cfg, cfg.feature_dim, "conv", "query")(crops.reshape(b * n_rot, s, s, c))
        query = query.reshape(b, n_rot, s, s, cfg.feature_dim)
        offset = cfg.pad - s // 2
        if cfg.correlation == "fft":
            correlate = cross_correlate_fft
        else:
            correlate = functools.partial(cross_correlate, precision=cfg.correlation_precision)
        logits = jax.vmap(lambda k, q: correlate(k, q, (h, w), offset))(key, query)
        return resize_logits(logits, full_hw)


def init_variables(module: nn.Module, key: jax.Array, batch_size: int = 1,
                   load_clip: bool = True) -> dict:
    """Initialise a ``PickNet``/``PlaceNet`` at ``module.config.image_shape``.

    With the two-stream backbone and ``use_clip``, the CLIP trunks are then filled from
    ``two_stream.clip_weights`` (``two_stream.load_clip_weights``; errors if the file is missing
    or does not match) unless ``load_clip`` is False (shape-only uses).

    Returns:
      Flax variables {"params": ..., and "batch_stats" with CLIP}.
    """
    cfg = module.config
    x = jnp.zeros((batch_size, *cfg.image_shape, 6), jnp.float32)
    if isinstance(module, PlaceNet):
        pick = jnp.zeros((batch_size, 2), jnp.int32)
        variables = compiled_init.jitted_init(module)(key, x, pick)
    else:
        variables = compiled_init.jitted_init(module)(key, x)
    variables = dict(variables)
    if cfg.backbone == "two_stream" and cfg.two_stream.use_clip and load_clip:
        variables = two_stream.load_clip_weights(variables, cfg.two_stream)
    return variables
