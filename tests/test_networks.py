"""Networks: transport cross-correlation, head shapes, CLIP RN50 trunk loading and freezing."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.networks import clip_rn50, two_stream
from hclm_jax.networks.resnet import ResNet43_8s, ResNet43Config
from hclm_jax.networks.transporter import (PickNet, PlaceNet, TransporterConfig,
                                           cross_correlate, cross_correlate_fft, init_variables,
                                           pool, pooled_pixel)
from hclm_jax.networks.two_stream import TwoStreamConfig
from param_init import numpy_variables

TINY_CLIP = dict(clip_width=8, clip_layers=(1, 2, 1, 1))


def fast_init(module, *args, seed=0):
    """He-normal kernels, zero biases, unit batch-norm statistics (``param_init``)."""
    return numpy_variables(module, *args, seed=seed)


def _param_count(tree):
    return sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(tree))


def _leaves_by_path(tree):
    return {jax.tree_util.keystr(p): x for p, x in jax.tree_util.tree_leaves_with_path(tree)}


# ---------------------------------------------------------------- transport cross-correlation


def test_cross_correlation_equals_brute_force():
    rng = np.random.default_rng(0)
    h, w, pad, s, k, r = 5, 4, 3, 4, 2, 3
    key = rng.normal(size=(h + 2 * pad, w + 2 * pad, k)).astype(np.float32)
    query = rng.normal(size=(r, s, s, k)).astype(np.float32)
    out = np.asarray(cross_correlate(jnp.asarray(key), jnp.asarray(query), (h, w), pad - s // 2))
    ref = np.zeros((r, h, w))
    for ri in range(r):
        for u in range(h):
            for v in range(w):
                for i in range(s):
                    for j in range(s):
                        # Query centre (s // 2, s // 2) sits on key pixel (u + pad, v + pad).
                        ref[ri, u, v] += key[u + pad - s // 2 + i, v + pad - s // 2 + j] @ query[ri, i, j]
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)


def test_fft_correlation_equals_the_convolution():
    """``correlation="fft"`` computes the same sum: brute-force-checked convolution at the
    cpu preset's sizes (key 192 x 112 x 3, 36 crops of 32 x 32), pad exactly crop / 2."""
    rng = np.random.default_rng(1)
    key = jnp.asarray(rng.normal(size=(160 + 32, 80 + 32, 3)), jnp.float32)
    query = jnp.asarray(rng.normal(size=(36, 32, 32, 3)), jnp.float32)
    conv = np.asarray(cross_correlate(key, query, (160, 80), 0))
    fft = np.asarray(cross_correlate_fft(key, query, (160, 80), 0))
    assert fft.shape == (36, 160, 80)
    np.testing.assert_allclose(fft, conv, atol=1e-5 * np.abs(conv).max())
    # A wider pad (offset > 0) too, on small sizes.
    key = jnp.asarray(rng.normal(size=(5 + 10, 4 + 10, 2)), jnp.float32)
    query = jnp.asarray(rng.normal(size=(3, 4, 4, 2)), jnp.float32)
    np.testing.assert_allclose(cross_correlate_fft(key, query, (5, 4), 3),
                               cross_correlate(key, query, (5, 4), 3), atol=1e-4)


def test_downsampled_heads_keep_the_heightmap_interface():
    """``downsample=2``: the nets run at half resolution, logits come back at [H, W]; pooling
    averages 2 x 2 blocks and a heightmap pixel maps to its centre in the pooled image."""
    cfg = TransporterConfig(resnet=ResNet43Config(width=4), image_shape=(16, 8),
                            place_rotations=4, crop_size=4, pad=2, downsample=2,
                            correlation="fft")
    assert cfg.net_shape == (8, 4)
    x = jax.random.normal(jax.random.key(1), (2, 16, 8, 6))
    pick_net, place_net = PickNet(cfg), PlaceNet(cfg)
    logits = jax.jit(pick_net.apply)(fast_init(pick_net, x), x)
    assert logits.shape == (2, 1, 16, 8) and bool(jnp.all(jnp.isfinite(logits)))
    pick = jnp.array([[0, 0], [15, 7]])
    logits = jax.jit(place_net.apply)(fast_init(place_net, x, pick), x, pick)
    assert logits.shape == (2, 4, 16, 8) and bool(jnp.all(jnp.isfinite(logits)))
    np.testing.assert_allclose(pool(x, 2)[0, 0, 0], x[0, :2, :2].mean(axis=(0, 1)), rtol=1e-6)
    np.testing.assert_allclose(pooled_pixel(jnp.array([0, 3]), 2), [-0.25, 1.25])
    with pytest.raises(ValueError, match="downsample"):
        TransporterConfig(image_shape=(16, 8), downsample=3)
    with pytest.raises(ValueError, match="correlation"):
        TransporterConfig(correlation="fast")


# ---------------------------------------------------------------------------- head shapes


@pytest.mark.parametrize("backbone", ["resnet43", "two_stream"])
def test_full_size_shapes(backbone):
    cfg = TransporterConfig(backbone=backbone)
    x = jax.ShapeDtypeStruct((2, *workspace.IMAGE_SHAPE, 6), jnp.float32)
    pick = jax.ShapeDtypeStruct((2, 2), jnp.int32)
    v = jax.eval_shape(PickNet(cfg).init, jax.random.key(0), x)
    assert jax.eval_shape(PickNet(cfg).apply, v, x).shape == (2, 1, 320, 160)
    v = jax.eval_shape(PlaceNet(cfg).init, jax.random.key(0), x, pick)
    assert jax.eval_shape(PlaceNet(cfg).apply, v, x, pick).shape == (2, 36, 320, 160)
    if backbone == "two_stream":
        # Key and query nets each hold one full RN50 trunk, all of it marked frozen.
        frozen = jax.tree_util.tree_leaves(two_stream.frozen_mask(v["params"]))
        n_frozen = sum(int(np.prod(x.shape)) for x, f in
                       zip(jax.tree_util.tree_leaves(v["params"]), frozen) if f)
        assert n_frozen == 2 * 23_527_264


def test_resnet43_tiny_apply_and_bottleneck():
    net = ResNet43_8s(ResNet43Config(width=4), out_dim=2)
    x = jnp.ones((1, 12, 20, 6))
    v = fast_init(net, x)
    out, bott = jax.eval_shape(lambda v, x: net.apply(v, x, return_bottleneck=True), v, x)
    assert out.shape == (1, 12, 20, 2) and bott.shape == (1, 2, 3, 32)
    out = jax.jit(net.apply)(v, jnp.ones((1, 13, 7, 6)))  # not multiples of 8
    assert out.shape == (1, 13, 7, 2) and bool(jnp.all(jnp.isfinite(out)))


def test_tiny_heads_run():
    cfg = TransporterConfig(resnet=ResNet43Config(width=4), image_shape=(16, 8), pick_rotations=3,
                            place_rotations=4, crop_size=8, pad=4)
    x = jax.random.normal(jax.random.key(1), (2, 16, 8, 6))
    pick_net, place_net = PickNet(cfg), PlaceNet(cfg)
    logits = jax.jit(pick_net.apply)(fast_init(pick_net, x), x)
    assert logits.shape == (2, 3, 16, 8) and bool(jnp.all(jnp.isfinite(logits)))
    pick = jnp.array([[0, 0], [15, 7]])
    logits = jax.jit(place_net.apply)(fast_init(place_net, x, pick), x, pick)
    assert logits.shape == (2, 4, 16, 8) and bool(jnp.all(jnp.isfinite(logits)))


# ------------------------------------------------------------------------ CLIP RN50 trunk


def _random_state_dict(width, layers, rng, extra=True):
    sd = {}
    for k, shape in clip_rn50.expected_state_dict_shapes(width, layers).items():
        if k.endswith("running_var"):
            sd[k] = rng.uniform(0.5, 1.5, size=shape)
        elif k.endswith("weight") and len(shape) == 4:
            sd[k] = rng.normal(size=shape) / np.sqrt(np.prod(shape[1:]))
        else:
            sd[k] = rng.normal(size=shape) * 0.1
        sd[k] = sd[k].astype(np.float16)  # OpenAI ships fp16
    if extra:  # ignored parts of the checkpoint
        sd["visual.bn1.num_batches_tracked"] = np.array(0)
        sd["visual.attnpool.positional_embedding"] = rng.normal(size=(2, 32 * width))
        sd["token_embedding.weight"] = rng.normal(size=(3, 4))
    return sd


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "tiny_rn50.npz"
    sd = _random_state_dict(TINY_CLIP["clip_width"], TINY_CLIP["clip_layers"],
                            np.random.default_rng(0))
    np.savez(path, **sd)
    return path, {k: v.astype(np.float32) for k, v in sd.items()}


def _np_conv(x, w, stride=1, pad=0):
    """PyTorch Conv2d semantics: x [C, H, W], w [O, C, kh, kw]."""
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    kh, kw = w.shape[2:]
    ho = (xp.shape[1] - kh) // stride + 1
    wo = (xp.shape[2] - kw) // stride + 1
    out = np.zeros((w.shape[0], ho, wo))
    for i in range(kh):
        for j in range(kw):
            patch = xp[:, i:i + stride * ho:stride, j:j + stride * wo:stride]
            out += np.einsum("oc,chw->ohw", w[:, :, i, j], patch)
    return out


def _np_bn(x, sd, name):
    g = lambda s: sd[f"{name}.{s}"][:, None, None]  # noqa: E731
    return (x - g("running_mean")) / np.sqrt(g("running_var") + 1e-5) * g("weight") + g("bias")


def _np_avgpool(x, s):
    if s == 1:
        return x
    c, h, w = x.shape
    x = x[:, :h // s * s, :w // s * s]
    return x.reshape(c, h // s, s, w // s, s).mean(axis=(2, 4))


def _np_clip_trunk(x, sd, layers):
    """Reference forward pass written from OpenAI's ModifiedResNet in PyTorch layout."""
    relu = lambda a: np.maximum(a, 0)  # noqa: E731
    for i, stride in [(1, 2), (2, 1), (3, 1)]:
        x = relu(_np_bn(_np_conv(x, sd[f"visual.conv{i}.weight"], stride, 1), sd, f"visual.bn{i}"))
    feats = [x]
    x = _np_avgpool(x, 2)
    for li, n in enumerate(layers, start=1):
        for bi in range(n):
            b = f"visual.layer{li}.{bi}"
            stride = 2 if li > 1 and bi == 0 else 1
            y = relu(_np_bn(_np_conv(x, sd[f"{b}.conv1.weight"]), sd, f"{b}.bn1"))
            y = relu(_np_bn(_np_conv(y, sd[f"{b}.conv2.weight"], 1, 1), sd, f"{b}.bn2"))
            y = _np_bn(_np_conv(_np_avgpool(y, stride), sd[f"{b}.conv3.weight"]), sd, f"{b}.bn3")
            if f"{b}.downsample.0.weight" in sd:
                x = _np_bn(_np_conv(_np_avgpool(x, stride), sd[f"{b}.downsample.0.weight"]), sd,
                           f"{b}.downsample.1")
            x = relu(y + x)
        feats.append(x)
    return feats


def test_clip_trunk_matches_pytorch_layout_reference(clip_file):
    path, sd = clip_file
    variables = clip_rn50.load_trunk_variables(path, TINY_CLIP["clip_width"], TINY_CLIP["clip_layers"])
    trunk = clip_rn50.ModifiedResNetTrunk(TINY_CLIP["clip_width"], TINY_CLIP["clip_layers"])
    x = np.random.default_rng(1).normal(size=(34, 38, 3)).astype(np.float32)  # odd sizes: floors
    feats = trunk.apply(variables, jnp.asarray(x)[None])
    ref = _np_clip_trunk(x.transpose(2, 0, 1), sd, TINY_CLIP["clip_layers"])
    assert [f.shape[1:3] for f in feats] == [(17, 19), (8, 9), (4, 4), (2, 2), (1, 1)]
    for f, r in zip(feats, ref):
        np.testing.assert_allclose(np.asarray(f[0]).transpose(2, 0, 1), r, rtol=1e-4, atol=1e-4)


def test_converter_matches_full_rn50_tree():
    trunk = clip_rn50.ModifiedResNetTrunk()
    want = jax.eval_shape(trunk.init, jax.random.key(0), jnp.zeros((1, 64, 64, 3)))
    sd = {k: np.zeros(s, np.float16) for k, s in clip_rn50.expected_state_dict_shapes().items()}
    got = clip_rn50.convert_state_dict(sd)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    assert all(a.shape == b.shape for a, b in zip(jax.tree_util.tree_leaves(got),
                                                  jax.tree_util.tree_leaves(want)))
    assert _param_count(want["params"]) == 23_527_264


def test_clip_loader_refuses_wrong_files(clip_file, tmp_path):
    path, sd = clip_file
    w, layers = TINY_CLIP["clip_width"], TINY_CLIP["clip_layers"]
    with pytest.raises(FileNotFoundError, match="not found.*npz"):
        clip_rn50.load_trunk_variables(tmp_path / "missing.npz", w, layers)
    with pytest.raises(ValueError, match=r"width=16.*looks like width=8, layers=\(1, 2, 1, 1\)"):
        clip_rn50.load_trunk_variables(path, 16, layers)
    bad = dict(sd)
    bad["visual.layer2.0.conv2.weight"] = np.zeros((16, 16, 1, 1), np.float32)
    np.savez(tmp_path / "bad_shape.npz", **bad)
    with pytest.raises(ValueError, match=r"layer2\.0\.conv2\.weight: expected \(16, 16, 3, 3\)"):
        clip_rn50.load_trunk_variables(tmp_path / "bad_shape.npz", w, layers)
    np.savez(tmp_path / "other.npz", **{"encoder.weight": np.zeros(3)})
    with pytest.raises(ValueError, match="expected keys.*OpenAI RN50 layout"):
        clip_rn50.load_trunk_variables(tmp_path / "other.npz", w, layers)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        clip_rn50.load_trunk_variables(tmp_path / "junk.npz", w, layers)
    with pytest.raises(ValueError, match="use_clip=True needs clip_weights"):
        two_stream.load_clip_weights({"params": {}}, TwoStreamConfig())


def test_clip_cli_checks_file(clip_file, capsys):
    clip_rn50.main([str(clip_file[0])])
    assert "width=8 layers=(1, 2, 1, 1)" in capsys.readouterr().out


@pytest.fixture(scope="module")
def clip_pick(clip_file):
    ts = TwoStreamConfig(clip_weights=str(clip_file[0]), decoder_width=4, depth_width=4,
                         **TINY_CLIP)
    cfg = TransporterConfig(backbone="two_stream", two_stream=ts, image_shape=(32, 32))
    net = PickNet(cfg)
    return net, two_stream.load_clip_weights(fast_init(net, jnp.zeros((1, 32, 32, 6))), ts)


def test_init_variables_loads_clip_by_config(clip_file):
    # Traced only (eval_shape): the file is read and checked, nothing is compiled.
    ts = TwoStreamConfig(clip_weights=str(clip_file[0]), decoder_width=4, depth_width=4,
                         **TINY_CLIP)
    net = PlaceNet(TransporterConfig(backbone="two_stream", two_stream=ts))
    v = jax.eval_shape(lambda k: init_variables(net, k), jax.random.key(0))
    assert set(v) == {"params", "batch_stats"}
    assert set(v["params"]["key"]) == {"clip_trunk", "rgb_decoder", "depth_stream", "fuse"}
    with pytest.raises(ValueError, match=r"width=16.*looks like width=8"):
        bad = PlaceNet(TransporterConfig(backbone="two_stream", two_stream=dataclasses.replace(
            ts, clip_width=16)))
        jax.eval_shape(lambda k: init_variables(bad, k), jax.random.key(0))
    with pytest.raises(FileNotFoundError, match="use_clip=False"):
        missing = PickNet(TransporterConfig(backbone="two_stream", two_stream=dataclasses.replace(
            ts, clip_weights="/nonexistent/RN50.npz")))
        jax.eval_shape(lambda k: init_variables(missing, k), jax.random.key(0))


def test_clip_weights_loaded_into_network(clip_pick, clip_file):
    _, variables = clip_pick
    ref = clip_rn50.load_trunk_variables(clip_file[0], TINY_CLIP["clip_width"],
                                         TINY_CLIP["clip_layers"])
    for coll in ("params", "batch_stats"):
        got = variables[coll]["fcn"][clip_rn50.TRUNK_NAME]
        jax.tree_util.tree_map(np.testing.assert_array_equal, got, ref[coll])


def test_frozen_clip_gets_no_gradient_state_or_update(clip_pick):
    net, variables = clip_pick
    params, rest = variables["params"], {k: v for k, v in variables.items() if k != "params"}
    x = jax.random.normal(jax.random.key(2), (2, 32, 32, 6))
    pixels = jnp.array([[3, 4], [20, 30]])

    def loss_fn(p):
        logits = net.apply({"params": p, **rest}, x)
        return jnp.mean(jax.vmap(bc.action_loss)(logits, pixels, jnp.zeros(2, jnp.int32)))

    grads = jax.jit(jax.grad(loss_fn))(params)
    mask = two_stream.frozen_mask(params)
    frozen_g = [g for g, f in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(mask)) if f]
    train_g = [g for g, f in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(mask)) if not f]
    assert frozen_g and all(float(jnp.abs(g).max()) == 0.0 for g in frozen_g)
    assert any(float(jnp.abs(g).max()) > 0.0 for g in train_g)

    opt = bc.make_optimizer(1e-3, params)
    state = opt.init(params)
    n_train = _param_count(params["fcn"]) - _param_count(params["fcn"][clip_rn50.TRUNK_NAME])
    # Adam's two moments for trainable params only (plus scalar step counts).
    assert _param_count(state) - n_train * 2 < 10
    updates, state = opt.update(grads, state, params)
    new = optax.apply_updates(params, updates)
    old_l, new_l, g_l = _leaves_by_path(params), _leaves_by_path(new), _leaves_by_path(grads)
    for k in old_l:
        same = bool(jnp.array_equal(old_l[k], new_l[k]))
        if clip_rn50.TRUNK_NAME in k:
            assert same, k
        elif float(jnp.abs(g_l[k]).max()) > 0:  # (biases of the logits have zero gradient)
            assert not same, k


def test_equal_modules_share_one_compiled_init():
    """``compiled_init.jitted_init``: a second initialisation of an equal module (another key,
    another module object of the same config) reuses the compiled init; the values still follow
    the key."""
    import flax.linen as nn

    from hclm_jax.networks import compiled_init

    x = jnp.zeros((1, 3))
    init = compiled_init.jitted_init(nn.Dense(4))
    assert compiled_init.jitted_init(nn.Dense(4)) is init
    assert compiled_init.jitted_init(nn.Dense(5)) is not init
    a = init(jax.random.key(0), x)["params"]["kernel"]
    b = compiled_init.jitted_init(nn.Dense(4))(jax.random.key(1), x)["params"]["kernel"]
    assert init._cache_size() == 1 and not np.allclose(a, b)
