"""XLA:CPU cost analysis of the default preset's two-stream FCN (no CLIP, bfloat16), forward and
backward of a sum of squares, at the three inputs of one BC update at batch 8: the pick image,
the padded key image and the 288 rotated query crops; the whole FCN, its depth stream
(ResNet43_8s) and its RGB stream (light encoder and U-Net decoder) alone. Session 34, issue 12.
Output: flops_two_stream.txt beside this file."""
import sys, time
import hclm_jax, jax, jax.numpy as jnp
from hclm_jax.networks.two_stream import TwoStreamFCN, TwoStreamConfig, LightRGBEncoder, UNetDecoder
from hclm_jax.networks.resnet import ResNet43_8s, ResNet43Config
cfg = TwoStreamConfig(use_clip=False, dtype="bfloat16")
shapes = {"pick": (8, 320, 160), "key": (8, 384, 224), "query": (288, 64, 64)}
def cost(module, shape, ch):
    x = jnp.zeros((*shape, ch), jnp.float32)
    v = jax.eval_shape(module.init, jax.random.key(0), x)
    def loss(p, x):
        return jnp.sum(module.apply(p, x).astype(jnp.float32) ** 2)
    c = jax.jit(jax.value_and_grad(loss)).lower(v, x).compile()
    ca = c.cost_analysis(); ca = ca[0] if isinstance(ca, list) else ca
    return ca["flops"] / 1e9, ca["bytes accessed"] / 1e9
import flax.linen as nn
class RGBOnly(nn.Module):
    @nn.compact
    def __call__(self, x):
        f = LightRGBEncoder(32, jnp.bfloat16)(x)
        return UNetDecoder(64, 3, jnp.bfloat16)(f, x.shape[1:3])
for name, shp in shapes.items():
    t = time.time()
    full = cost(TwoStreamFCN(cfg, 3 if name != "pick" else 1, "conv" if name != "pick" else "add"), shp, 6)
    depth = cost(ResNet43_8s(ResNet43Config(64, "bfloat16"), 3), shp, 3)
    rgb = cost(RGBOnly(), shp, 3)
    print(name, "full GFLOP %.0f GB %.1f | depth %.0f %.1f | rgb %.0f %.1f (%.0fs)" % (*full, *depth, *rgb, time.time() - t), flush=True)
