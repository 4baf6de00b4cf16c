"""BC: labels and loss by hand, Ravens augmentation keeps labels on objects, a tiny overfit."""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.networks.resnet import ResNet43Config
from hclm_jax.networks.transporter import PickNet, PlaceNet, TransporterConfig
from param_init import numpy_variables

COLOURS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]], np.uint8)


def test_loss_equals_hand_computed_value():
    logits = jnp.array([[[0.0, 1.0], [2.0, 3.0]]])  # [R=1, H=2, W=2]
    label = bc.one_hot_label(jnp.array([1, 0]), 0, logits.shape)
    np.testing.assert_array_equal(label, [[[0, 0], [1, 0]]])
    # -log(e^2 / (e^0 + e^1 + e^2 + e^3)) = log(30.19287485) - 2
    expected = math.log(1 + math.e + math.e ** 2 + math.e ** 3) - 2.0
    assert abs(expected - 1.4401896985611953) < 1e-12
    np.testing.assert_allclose(bc.softmax_cross_entropy(logits, label), expected, rtol=1e-6)
    np.testing.assert_allclose(bc.action_loss(logits, jnp.array([1, 0]), 0), expected, rtol=1e-6)


def test_labels_over_rotations_and_argmax():
    label = bc.one_hot_label(jnp.array([0, 1]), 1, (2, 1, 2))
    assert float(label[1, 0, 1]) == 1.0 and float(label.sum()) == 1.0
    logits = jnp.zeros((3, 4, 5)).at[2, 1, 3].set(7.0)
    pixel, rot = bc.argmax_action(logits)
    assert pixel.tolist() == [1, 3] and int(rot) == 2
    # Uniform logits: the loss is log(R H W) whatever the label.
    np.testing.assert_allclose(bc.action_loss(jnp.zeros((3, 4, 5)), pixel, rot), math.log(60), rtol=1e-6)


def _squares_image(h, w, corners, size):
    img = np.zeros((h, w, 3), np.uint8)
    for colour, (r, c) in zip(COLOURS, corners):
        img[r:r + size, c:c + size] = colour
    return img


@pytest.fixture(scope="module")
def augment_batch():
    h, w, size = 64, 48, 10
    corners = [(5, 5), (30, 30), (48, 8)]
    rgb = jnp.asarray(_squares_image(h, w, corners, size))
    height = jnp.asarray((np.asarray(rgb).sum(-1) > 0) * 0.04, jnp.float32)
    # Pick on the red square, place on the blue one (centres).
    pixels = jnp.array([[9, 9], [52, 12]])
    keys = jax.random.split(jax.random.key(0), 32)
    cfg = bc.AugmentConfig()
    fn = jax.jit(jax.vmap(lambda k: bc.augment(k, {"rgb": rgb, "height": height}, pixels, cfg)))
    return (rgb, height, pixels), fn(keys)


def test_augmentation_keeps_labels_on_their_objects(augment_batch):
    (rgb, _, pixels), (images, new_pixels, transform, applied) = augment_batch
    assert images["rgb"].dtype == jnp.uint8 and images["height"].shape == (32, 64, 48)
    assert bool(applied.all())
    assert float(jnp.abs(transform.theta).max()) > math.radians(30)  # really rotated
    assert float(jnp.abs(transform.translation).max()) > 5
    for i in range(new_pixels.shape[0]):
        for j, colour in enumerate([COLOURS[0], COLOURS[2]]):
            u, v = new_pixels[i, j].tolist()
            assert 0 <= u < 64 and 0 <= v < 48
            np.testing.assert_array_equal(images["rgb"][i, u, v], colour)
            assert float(images["height"][i, u, v]) == pytest.approx(0.04)
    # Image and labels move alike: pixel (row, col) goes where the transform says.
    moved = jax.vmap(lambda t: t.apply_to_pixels(pixels.astype(jnp.float32)))(transform)
    np.testing.assert_array_equal(jnp.round(moved).astype(jnp.int32), new_pixels)


def test_augmentation_rejects_transforms_that_lose_labels():
    img = jnp.zeros((16, 16, 1))
    pixels = jnp.array([[0, 0], [15, 15]])  # opposite corners: hard to keep both
    cfg = bc.AugmentConfig(trans_sigma_fraction=50.0, max_tries=4)
    keys = jax.random.split(jax.random.key(3), 8)
    out, new, transform, applied = jax.vmap(lambda k: bc.augment(k, img, pixels, cfg))(keys)
    assert not bool(applied.any())  # every candidate pushed a label out: identity
    np.testing.assert_array_equal(new, jnp.broadcast_to(pixels, new.shape))
    np.testing.assert_array_equal(transform.theta, 0.0)
    cfg = bc.AugmentConfig(max_tries=8)
    _, new, _, applied = jax.vmap(lambda k: bc.augment(k, img, pixels, cfg))(keys)
    assert bool(((new >= 0) & (new < 16)).all())


def _fast_init(module, *args, seed=0):
    """Glorot-uniform kernels like Ravens', zero biases (``param_init``)."""
    return numpy_variables(module, *args, seed=seed, kernels="glorot", unit_norm=False)


def _update(net, opt, params, opt_state, x, pixels, *net_args):
    def loss_fn(p):
        logits = net.apply({"params": p}, x, *net_args)
        return jnp.mean(jax.vmap(bc.action_loss)(logits, pixels, jnp.zeros(x.shape[0], jnp.int32)))

    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss


@pytest.fixture(scope="module")
def tiny_dataset():
    """4 images 32 x 32 with 3 coloured squares at random places; pick label: the red square's
    centre, place label: the green square's centre."""
    rng = np.random.default_rng(0)
    imgs, picks, places = [], [], []
    for _ in range(4):
        corners = [tuple(rng.integers(0, 26, size=2)) for _ in range(3)]
        imgs.append(_squares_image(32, 32, corners, 6))
        picks.append([corners[0][0] + 3, corners[0][1] + 3])
        places.append([corners[1][0] + 3, corners[1][1] + 3])
    rgb = jnp.asarray(np.stack(imgs))
    height = jnp.asarray((np.stack(imgs).sum(-1) > 0) * 0.04, jnp.float32)
    return (workspace.network_input(rgb, height), jnp.asarray(picks, jnp.int32),
            jnp.asarray(places, jnp.int32))


def _overfit(net, x, labels, net_args=(), max_steps=400):
    """Adam (default BC lr 1e-4) on the whole tiny batch until every argmax is the label."""
    params = _fast_init(net, x, *net_args)["params"]
    opt = bc.make_optimizer(bc.BCConfig().learning_rate, params)
    opt_state = opt.init(params)
    step = jax.jit(functools.partial(_update, net, opt))
    predict = jax.jit(lambda p: jax.vmap(bc.argmax_action)(net.apply({"params": p}, x, *net_args))[0])
    accuracy, steps = 0.0, 0
    while steps < max_steps and accuracy < 1.0:
        for _ in range(25):
            params, opt_state, loss = step(params, opt_state, x, labels, *net_args)
        steps += 25
        accuracy = float(jnp.mean(jnp.all(predict(params) == labels, axis=-1)))
    return accuracy, steps, float(loss)


def test_bc_pick_overfits_tiny_dataset(tiny_dataset):
    x, picks, _ = tiny_dataset
    net = PickNet(TransporterConfig(resnet=ResNet43Config(width=8), image_shape=(32, 32)))
    accuracy, steps, loss = _overfit(net, x, picks)
    assert accuracy == 1.0, (steps, loss)


def test_bc_place_overfits_tiny_dataset(tiny_dataset):
    x, picks, places = tiny_dataset
    cfg = TransporterConfig(resnet=ResNet43Config(width=4), image_shape=(32, 32),
                            place_rotations=1, crop_size=8, pad=4)
    accuracy, steps, loss = _overfit(PlaceNet(cfg), x, places, (picks,))
    assert accuracy == 1.0, (steps, loss)


def test_flat_adam_gives_the_per_leaf_adams_updates_and_keeps_frozen_leaves():
    """``make_optimizer(..., flat=True)`` (``BCConfig.flat_optimizer``): the same parameters as
    one Adam per leaf after several steps, the CLIP trunk's leaves untouched and without state,
    and one (mu, nu) pair of vectors instead of one per leaf."""
    rng = np.random.default_rng(0)
    params = {"head": {"kernel": jnp.asarray(rng.normal(size=(3, 3, 4, 5)), jnp.float32),
                       "bias": jnp.asarray(rng.normal(size=(5,)), jnp.float32)},
              "clip_trunk": {"conv": {"kernel": jnp.asarray(rng.normal(size=(2, 7)), jnp.float32)}},
              "other": {"w": jnp.asarray(rng.normal(size=(6,)), jnp.float32)}}
    runs = {}
    for flat in (False, True):
        opt = bc.make_optimizer(1e-2, params, flat)
        p, state = params, opt.init(params)
        for i in range(4):
            grads = jax.tree.map(lambda a: jnp.asarray(
                np.random.default_rng(i).normal(size=a.shape), jnp.float32), p)
            updates, state = opt.update(grads, state, p)
            p = optax.apply_updates(p, updates)
        runs[flat] = (p, state)
    for a, b in zip(jax.tree.leaves(runs[False][0]), jax.tree.leaves(runs[True][0])):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(runs[True][0]["clip_trunk"]["conv"]["kernel"],
                                  params["clip_trunk"]["conv"]["kernel"])
    assert not np.allclose(runs[True][0]["head"]["bias"], params["head"]["bias"])
    trained = 3 * 3 * 4 * 5 + 5 + 6
    flat_state = [x for x in jax.tree.leaves(runs[True][1]) if x.ndim > 0]
    assert sorted(x.size for x in flat_state) == [trained, trained]
    assert len([x for x in jax.tree.leaves(runs[False][1]) if x.ndim > 0]) == 2 * 3


def test_flat_optimizer_is_a_checked_config_field():
    assert bc.BCConfig(flat_optimizer=True).flat_optimizer
    with pytest.raises(ValueError, match="flat_optimizer"):
        bc.BCConfig(flat_optimizer="yes")


def test_the_default_preset_uses_the_flat_adam_and_the_cpu_presets_do_not():
    from hclm_jax.training import bc_train

    assert bc_train.preset_config("default", method="two-stream").bc.flat_optimizer
    assert not bc_train.preset_config("cpu", method="two-stream").bc.flat_optimizer
    assert not bc_train.preset_config("small").bc.flat_optimizer
