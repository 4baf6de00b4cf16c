"""Learning test of BC (issue 11): a Transporter trained by behaviour cloning on a few oracle demos
of a clean task picks where the demos pick on held-out demo frames and solves test episodes; the
same network with learning switched off (its initial weights, as if every gradient were zero)
does neither, so the test fails when learning breaks.

Pick accuracy counts held-out frames whose greedy pick lies within 2.5 cm of the demo's pick;
place-red-in-green has up to three red blocks, so a correct pick of another red block counts as
a miss (measured with learning: 5 of 7 frames, and 4 of 4 test episodes solved).

One env compile serves the demos and the test episodes (same batch size); the network is the
``cpu`` preset's structure (36 place rotations, FFT transport correlation) at a quarter of the
resolution and width 8, so that its updates cost about 0.1 s on 2 cores.
"""
import dataclasses

import jax
import numpy as np
import pytest

from hclm_jax.algorithms import bc
from hclm_jax.env import tasks
from hclm_jax.env.env import Env
from hclm_jax.networks.resnet import ResNet43Config
from hclm_jax.networks.transporter import TransporterConfig
from hclm_jax.training import bc_train, demos, rollout, seeds

TASK = "place-red-in-green"
N_TRAIN, N_HELD_OUT = 8, 4  # demo episodes
UPDATES = 600
TEST_EPISODES = 4
BATCH = 4  # envs at once, demos and test
PICK_TOLERANCE_PX = 8  # 2.5 cm: the pick lands on the block the demo picked
NET = TransporterConfig(resnet=ResNet43Config(width=8), crop_size=16, pad=8, downsample=4,
                        correlation="fft")
CONFIG = bc_train.TrainConfig(task=TASK, method="transporter", network=NET, n_demos=N_TRAIN,
                              steps=UPDATES, batch_size=1, log_every=100, eval_every=100,
                              bc=bc.BCConfig(learning_rate=1e-3))


@pytest.fixture(scope="module")
def env_and_demos():
    env = Env(tasks.make(TASK))
    res = demos.collect_demos(env, N_TRAIN + N_HELD_OUT, BATCH)
    assert res.complete, "the oracle must solve the demo episodes"
    episodes = [{k: np.asarray(v) for k, v in dataclasses.asdict(ep).items()}
                if dataclasses.is_dataclass(ep) else ep for ep in res.episodes]
    return env, episodes


def _transitions(episodes) -> dict:
    return {k: np.concatenate([np.asarray(ep[k]) for ep in episodes]) for k in
            bc_train.TRANSITION_KEYS}


def _train(env, episodes, learning: bool) -> tuple[float, float]:
    """(share of held-out frames picked within ``PICK_TOLERANCE_PX`` of the demo's pick, test
    success rate) after ``UPDATES`` BC updates."""
    train, held = _transitions(episodes[:N_TRAIN]), _transitions(episodes[N_TRAIN:])
    nets = bc_train.make_networks(NET, CONFIG.bc.learning_rate)
    state = bc_train.init_train_state(nets, jax.random.key(0))
    chunk = bc_train.make_chunk_fn(nets, CONFIG)
    data = bc_train.device_data(train)
    for i in range(UPDATES // CONFIG.log_every if learning else 0):
        state, metrics = chunk(state, data, jax.random.fold_in(jax.random.key(1), i))
        assert all(np.isfinite(float(v)) for v in metrics.values())
    agent = bc_train.TransporterAgent.from_state(NET, state)
    action = agent.act(held["rgb"], held["height"])
    dist = np.linalg.norm(np.asarray(action.p0) - held["p0"], axis=-1)
    out = rollout.run_episodes(env, bc_train.params_policy(NET), seeds.test_seeds(TEST_EPISODES),
                               BATCH, params=agent.variables)
    return float(np.mean(dist <= PICK_TOLERANCE_PX)), float(np.mean(out.success))


@pytest.mark.parametrize("learning", [True, False], ids=["learning-on", "learning-off"])
def test_bc_learns_to_pick_and_place_from_a_few_demos(env_and_demos, learning):
    pick_accuracy, success = _train(*env_and_demos, learning)
    if learning:
        assert pick_accuracy >= 0.5 and success >= 0.5, (pick_accuracy, success)
    else:  # the check above can fail: without learning it is not met
        assert pick_accuracy < 0.5 and success < 0.5, (pick_accuracy, success)
