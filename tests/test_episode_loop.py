"""``rollout.episode_loop``, the one batched episode loop of evaluations, demo collection and
baselines (issue 14), with fake NumPy reset / act / step callables: no MJX, nothing compiled.

The fake world of seed s is done after ``s % 10`` executed steps (at once for 0); its policy
refuses to act (``valid`` False) at step ``s // 10 - 1`` when that is >= 0.
"""
import signal
from typing import NamedTuple

import numpy as np
import pytest

from hclm_jax.training import interrupts, rollout


class _State(NamedTuple):
    seed: np.ndarray  # int64 [B]
    steps: np.ndarray  # int64 [B]
    done: np.ndarray  # bool [B]


class _Fake:
    """reset / act / step / hooks of the fake worlds; ``log`` keeps what the loop asked for."""

    def __init__(self, with_valid=True):
        self.with_valid = with_valid
        self.resets, self.acts, self.steps, self.ends = [], [], [], []

    def reset(self, batch):
        self.resets.append(batch.tolist())
        steps = np.zeros(len(batch), np.int64)
        return _State(batch.copy(), steps, batch % 10 == 0), np.arange(len(batch)) + 100 * len(
            self.resets)

    def act(self, ctx, state, t):
        self.acts.append((np.asarray(ctx).tolist(), t.tolist()))
        refuse = np.asarray(state.seed) // 10 - 1
        valid = refuse != t
        return "action", (valid if self.with_valid else None), t

    def step(self, state, action, active):
        assert action == "action" and active.dtype == bool
        steps = np.asarray(state.steps) + active
        seed = np.asarray(state.seed)
        new = _State(seed, steps, np.asarray(state.done) | (steps >= seed % 10))
        return new, {"t": len(self.steps)}

    def on_step(self, state, action, aux, new, info, active):
        self.steps.append((aux.tolist(), active.tolist(), np.asarray(new.steps).tolist()))

    def on_end(self, episodes, worlds, state, invalid):
        for e, w, bad in zip(episodes, worlds, invalid):
            self.ends.append((int(e), int(w), int(np.asarray(state.seed)[w]),
                              int(np.asarray(state.steps)[w]), bool(bad)))

    def run(self, seeds, batch_size, max_steps):
        return rollout.episode_loop(seeds, batch_size, max_steps, self.reset, self.act, self.step,
                                    self.on_step, self.on_end)

    def ended(self):
        """{episode index: (seed, steps, invalid)}"""
        return {e: (seed, n, bad) for e, _, seed, n, bad in self.ends}


def test_ended_worlds_start_the_next_episodes_and_pools_are_padded():
    fake = _Fake()
    env_steps = fake.run([3, 1, 2, 0, 5], batch_size=2, max_steps=10)
    # Pools of two seeds, the last padded with a copy of its last seed (never run).
    assert fake.resets == [[3, 1], [2, 0], [5, 5]]
    assert fake.ended() == {0: (3, 3, False), 1: (1, 1, False), 2: (2, 2, False),
                            3: (0, 0, False), 4: (5, 5, False)}
    # World 1 ended seed 1 after one step and took seed 2 at once (a new pool); at step 3 seed
    # 3 (world 0) and seed 2 (world 1) ended, world 0 took seed 0 (done at its reset; then no
    # episode was left for it) and world 1 seed 5 (the last pool).
    assert [(w, seed) for _, w, seed, _, _ in fake.ends] == [(1, 1), (0, 3), (1, 2), (0, 0),
                                                              (1, 5)]
    assert env_steps == 3 + 1 + 2 + 0 + 5
    assert all(any(active) for _, active, _ in fake.steps)
    assert len(fake.steps) == 3 + 5  # the batch loop before refill: 3 + 2 + 5
    # The episode step t of each world restarts at 0 with each new episode.
    first = fake.acts[0][1]
    assert first == [0, 0] and fake.acts[1][1] == [1, 0]


def test_results_do_not_depend_on_the_batch_size():
    seeds = [7, 3, 25, 0, 4, 13, 9, 1, 2]
    out = {}
    for b in (1, 2, 4, 16):
        fake = _Fake()
        env_steps = fake.run(seeds, batch_size=b, max_steps=6)
        out[b] = (fake.ended(), env_steps)
    assert all(v == out[1] for v in out.values())
    ended, env_steps = out[1]
    assert sorted(ended) == list(range(len(seeds)))
    # 7 and 9 capped at 6 steps; 25 refused at step 1 (after 1 step); 13 refused at step 0.
    assert ended[0] == (7, 6, False) and ended[6] == (9, 6, False)
    assert ended[2] == (25, 1, True) and ended[5] == (13, 0, True)
    assert env_steps == 6 + 3 + 1 + 0 + 4 + 0 + 6 + 1 + 2


def test_each_world_keeps_its_episodes_context():
    """``ctx`` (e.g. policy keys) moves with the episode into the world that runs it."""
    fake = _Fake()
    fake.run([1, 4, 2, 3], batch_size=2, max_steps=10)
    # Pool 1's ctx: 100, 101; pool 2's: 200, 201. Seed 1 ends after 1 step, world 0 takes seed 2
    # (pool 2, entry 0, ctx 200); seed 4's world keeps ctx 101.
    assert fake.acts[0][0] == [100, 101] and fake.acts[1][0] == [200, 101]


def test_max_steps_caps_an_episode():
    fake = _Fake()
    env_steps = fake.run([7, 9, 3], batch_size=3, max_steps=4)
    assert fake.ended() == {0: (7, 4, False), 1: (9, 4, False), 2: (3, 3, False)}
    assert env_steps == 11 and len(fake.acts) == 4


def test_a_refusal_ends_the_episode_unexecuted():
    fake = _Fake()
    # Seed 25: done after 5 steps, refuses at step 1; seed 3: done after 3 steps.
    env_steps = fake.run([25, 3], batch_size=2, max_steps=10)
    assert fake.ended() == {0: (25, 1, True), 1: (3, 3, False)}
    assert env_steps == 4
    # Seed 13 refuses at step 0 only: alone, nothing is stepped at all.
    fake = _Fake()
    assert fake.run([13], batch_size=1, max_steps=10) == 0
    assert fake.steps == [] and fake.ended() == {0: (13, 0, True)}


def test_without_valid_every_running_episode_acts():
    fake = _Fake(with_valid=False)
    env_steps = fake.run([25, 3], batch_size=2, max_steps=10)
    assert fake.ended() == {0: (25, 5, False), 1: (3, 3, False)} and env_steps == 8


def test_interrupts_are_checked_once_per_step(monkeypatch):
    calls = []
    monkeypatch.setattr(interrupts, "check", lambda: calls.append(1))
    fake = _Fake()
    fake.run([2, 4], batch_size=2, max_steps=10)
    # once per step, at the passes that end episodes (seed 2's, then seed 4's) and at the last
    # pass, which finds none left
    assert len(calls) == len(fake.acts) + 3

    def stop_at_third():
        calls.append(1)
        if len(calls) == 3:
            raise interrupts.Stopped(signal.SIGTERM)

    calls.clear()
    monkeypatch.setattr(interrupts, "check", stop_at_third)
    fake = _Fake()
    with pytest.raises(interrupts.Stopped):
        fake.run([5, 5], batch_size=2, max_steps=10)
    assert len(fake.steps) == 2 and fake.ends == []


def test_bad_batch_size_and_no_seeds():
    with pytest.raises(ValueError, match="batch_size"):
        _Fake().run([1], batch_size=0, max_steps=1)
    fake = _Fake()
    assert fake.run([], batch_size=2, max_steps=3) == 0 and fake.resets == []
