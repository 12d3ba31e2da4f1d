"""Replay memory: packed maps round-trip exactly, s' stored once, ring validity, save / load."""

from __future__ import annotations

import numpy as np
import pytest

from models.rl.replay import Field, ReplayBuffer

OBS = {"costmap": Field((4, 64, 64), binary=True), "goal": Field((2,))}
FIELDS = {"action": Field((2,)), "reward": Field(()), "done": Field(())}


def _obs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "costmap": (rng.random((n, 4, 64, 64)) < 0.1).astype(np.float32),
        "goal": rng.normal(size=(n, 2)).astype(np.float32),
    }


def _fill(buffer: ReplayBuffer, rng: np.random.Generator, steps: int, n: int = 3) -> list:
    """Run one episode of ``n`` robots; returns the (obs, next_obs, reward) of each transition."""
    obs = _obs(rng, n)
    slots = buffer.start(obs)
    history = []
    for _ in range(steps):
        nxt = _obs(rng, n)
        reward = rng.normal(size=n)
        slots = buffer.add(slots, nxt, action=rng.uniform(-1, 1, (n, 2)), reward=reward,
                           done=np.zeros(n))  # fmt: skip
        history += [(obs["costmap"][k], nxt["costmap"][k], reward[k]) for k in range(n)]
        obs = nxt
    return history


def test_packed_maps_round_trip_exactly_and_next_obs_is_the_next_state():
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(100, OBS, FIELDS, seed=1)
    history = _fill(buffer, rng, steps=10)
    batch = buffer.sample(64)
    assert batch["obs/costmap"].dtype == np.float32 and batch["obs/costmap"].shape == (
        64,
        4,
        64,
        64,
    )
    by_reward = {float(np.float32(r)): (s, s2) for s, s2, r in history}
    for k in range(64):
        s, s2 = by_reward[float(batch["reward"][k])]
        np.testing.assert_array_equal(batch["obs/costmap"][k], s)
        np.testing.assert_array_equal(batch["next_obs/costmap"][k], s2)


def test_each_step_stores_one_observation_and_maps_take_one_bit_per_cell():
    buffer = ReplayBuffer(1000, OBS, FIELDS)
    _fill(buffer, np.random.default_rng(0), steps=5, n=4)
    assert buffer.obs_written == 4 * 6  # the start plus one per step, not two per transition
    assert buffer._obs["costmap"].shape[1:] == (4, 64, 8)  # 2,048 bytes per observation


def test_wrapped_ring_never_samples_an_overwritten_observation():
    rng = np.random.default_rng(3)
    buffer = ReplayBuffer(20, OBS, FIELDS, seed=0, slack_slots=2)
    history = []
    for _ in range(6):  # episodes of 4 steps, 2 robots: the ring wraps several times
        history += _fill(buffer, rng, steps=4, n=2)
    by_reward = {float(np.float32(r)): (s, s2) for s, s2, r in history[-20:]}
    batch = buffer.sample(200)
    for k in range(200):
        s, s2 = by_reward[float(batch["reward"][k])]  # only the 20 newest
        np.testing.assert_array_equal(batch["obs/costmap"][k], s)
        np.testing.assert_array_equal(batch["next_obs/costmap"][k], s2)


def test_save_load_restores_contents_and_sampling_state(tmp_path):
    buffer = ReplayBuffer(50, OBS, FIELDS, seed=7)
    _fill(buffer, np.random.default_rng(0), steps=8)
    path = buffer.save(tmp_path / "replay.npz")
    loaded = ReplayBuffer.load(path)
    a, b = buffer.sample(16), loaded.sample(16)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_bad_input_names_the_field():
    buffer = ReplayBuffer(10, OBS, FIELDS)
    with pytest.raises(ValueError, match="costmap"):
        buffer.start({"costmap": np.full((1, 4, 64, 64), 0.5), "goal": np.zeros((1, 2))})
    slots = buffer.start({"costmap": np.zeros((1, 4, 64, 64)), "goal": np.zeros((1, 2))})
    with pytest.raises(ValueError, match="expected fields"):
        buffer.add(slots, {"costmap": np.zeros((1, 4, 64, 64)), "goal": np.zeros((1, 2))},
                   action=np.zeros((1, 2)))  # fmt: skip
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(10, OBS, FIELDS).sample(1)


@pytest.mark.parametrize("shape", [(4, 32, 32), (4, 64, 64), (3, 13), (5,), (2, 8, 9)])
@pytest.mark.parametrize("dtype", ["float32", "bool"])
def test_the_lookup_table_unpacks_what_unpackbits_gives(shape: tuple[int, ...], dtype: str):
    rng = np.random.default_rng(3)
    f = Field(shape, dtype=dtype, binary=True)
    values = rng.random((7, *shape)) < 0.4
    packed = f.pack(values, "map")
    unpacked = f.unpack(packed)
    expected = np.unpackbits(packed, axis=-1, count=shape[-1]).astype(dtype)
    assert unpacked.dtype == np.dtype(dtype) and unpacked.shape == (7, *shape)
    np.testing.assert_array_equal(unpacked, expected)
    np.testing.assert_array_equal(unpacked, values)
