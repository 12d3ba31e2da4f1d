"""TD3 navigation training: smoke runs of every method, resume, stored actions and rewards, the
networks' inputs per method and the policy files."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

import models.rl.train as train_module
from cbfqp import presets
from cbfqp.actions import ActionBounds
from cbfqp.world_model import QuasiStaticModel
from cbfqp.wrappers import SafetyFilterWrapper
from envs import MultiRobotNavGymEnv
from models.checkpoint import tree_checksum
from models.experiments.methods import policy_method
from models.rl.networks import Actor, NetConfig, TwinCritic, env_options, network_inputs, to_tensors
from models.rl.policy import TD3Policy
from models.rl.replay import ReplayBuffer
from models.rl.td3 import normalise_action
from models.rl.train import METHODS, TrainConfig, method_net, replay_obs_fields, train
from models.rl.world_learner import WorldLearnerConfig, WorldModelLearner
from models.world.data import next_scan_in_frame
from models.world.world_model import DeepWorldModel
from models.world.world_model import load_checkpoint as load_world_checkpoint

SCENARIO = "train_4"
TIMING = {"env_s", "filter_s", "policy_s", "update_s", "world_s"}


def _tiny(out, **overrides) -> TrainConfig:
    base = dict(
        scenario=SCENARIO, episodes=2, max_episode_steps=12, random_steps=10, batch_size=8,
        update_every=1, checkpoint_every=1, out=out, threads=1, progress=False,
    )  # fmt: skip
    return TrainConfig(**(base | overrides))


def _rows(path) -> list[dict[str, str]]:
    with open(path) as handle:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(handle)]


def _buffer(out) -> ReplayBuffer:
    checkpoints = sorted((out / "checkpoint").glob("ep*"))
    return ReplayBuffer.load(checkpoints[-1] / "replay.npz")


@pytest.mark.parametrize("method", METHODS)
def test_every_method_trains_on_a_tiny_budget(tmp_path, method):
    progress = train(_tiny(tmp_path, method=method))
    assert progress["episode"] == 2 and len(_rows(tmp_path / "episodes.csv")) == 2
    policy = torch.load(tmp_path / "policy.pt", weights_only=True)
    assert policy["method"] == method and policy["format"] == "cbfqp-td3-policy"
    assert (tmp_path / "config.json").exists() and any((tmp_path / "tb").iterdir())
    assert 0 < len(_buffer(tmp_path)) <= 4 * progress["global_step"]  # active robots only


def test_resumed_run_equals_an_uninterrupted_one(tmp_path):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(_tiny(straight, episodes=3))
    train(_tiny(resumed, episodes=2))  # stops after episode 2 (the "kill")
    train(_tiny(resumed, episodes=3))  # picks up from the checkpoint
    assert _rows(straight / "episodes.csv") == _rows(resumed / "episodes.csv")
    a = torch.load(straight / "policy.pt", weights_only=True)["actor"]
    b = torch.load(resumed / "policy.pt", weights_only=True)["actor"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    x, y = _buffer(straight), _buffer(resumed)
    assert x.added == y.added
    np.testing.assert_array_equal(x._data["executed"], y._data["executed"])


@pytest.mark.parametrize(("r_c_weight", "proximity_weight"), [(1.0, 0.0), (0.25, 0.5)])
def test_stored_executed_action_is_what_the_env_received_and_joint_reward_is_r_g_plus_r_c(
    tmp_path, monkeypatch, r_c_weight, proximity_weight
):
    received, infos, reward_configs = [], [], []

    class RecordingEnv(MultiRobotNavGymEnv):
        def step(self, action):
            reward_configs.append(self.core.reward_config)
            received.append(
                (np.array(action, dtype=np.float64), ~(self.core.arrived | self.core.collided))
            )
            return super().step(action)

    class RecordingWrapper(SafetyFilterWrapper):
        def step(self, action):
            result = super().step(action)
            infos.append(result[4])
            return result

    monkeypatch.setattr(train_module, "MultiRobotNavGymEnv", RecordingEnv)
    monkeypatch.setattr(train_module, "SafetyFilterWrapper", RecordingWrapper)
    train(_tiny(tmp_path, method="rl_cbf_joint", episodes=1, random_steps=100,
                r_c_weight=r_c_weight, joint_proximity_weight=proximity_weight))  # fmt: skip
    bounds = ActionBounds()
    executed = np.concatenate(
        [normalise_action(a, bounds.low, bounds.high)[m] for a, m in received]
    )
    reward = np.concatenate(
        [
            (i["robot_reward"] + r_c_weight * i["cbf_r_c"])[m]
            for i, (_, m) in zip(infos, received, strict=True)
        ]
    )
    buffer = _buffer(tmp_path)
    assert any(np.asarray(i["cbf_interventions"]).any() for i in infos)  # the filter acted
    np.testing.assert_allclose(buffer._data["executed"][: len(buffer)], executed, atol=1e-6)
    np.testing.assert_allclose(buffer._data["reward"][: len(buffer)], reward, rtol=1e-6)
    assert all(float(np.asarray(i["reward_terms"]["collision"]).sum()) == 0.0 for i in infos)
    # r_g: the goal terms, and the proximity penalty only at the configured weight
    assert {(c.collision_penalty, c.proximity_weight) for c in reward_configs} == {
        (0.0, proximity_weight)
    }


def test_reward_weights_are_checked():
    with pytest.raises(ValueError, match="r_c_weight must be a finite number >= 0"):
        TrainConfig(method="rl_cbf_joint", r_c_weight=float("nan"))
    with pytest.raises(ValueError, match="joint_proximity_weight must be a finite number >= 0"):
        TrainConfig(method="rl_cbf_joint", joint_proximity_weight=-0.1)
    with pytest.raises(ValueError, match="applies to rl_cbf_joint only"):
        TrainConfig(method="rl_cbf_refine", joint_proximity_weight=0.2)


@pytest.mark.parametrize("critic_action", ["nominal", "executed"])
def test_the_critic_learns_on_the_configured_action(tmp_path, monkeypatch, critic_action):
    learned = []
    update = train_module.TD3.update

    def recording_update(self, obs, action, *args, **kwargs):
        learned.append(torch.as_tensor(action).detach().cpu().numpy().copy())
        return update(self, obs, action, *args, **kwargs)

    monkeypatch.setattr(train_module.TD3, "update", recording_update)
    train(_tiny(tmp_path, method="rl_cbf_joint", episodes=1, max_episode_steps=60,
                random_steps=50, critic_action=critic_action))  # fmt: skip
    buffer = _buffer(tmp_path)
    stored = {name: buffer._data[name][: len(buffer)] for name in ("nominal", "executed")}
    assert not np.allclose(stored["nominal"], stored["executed"])  # the filter acted
    rows = {name: {tuple(r) for r in stored[name].tolist()} for name in stored}
    batches = [{tuple(r) for r in batch.tolist()} for batch in learned]
    assert batches and all(batch <= rows[critic_action] for batch in batches)
    other = "executed" if critic_action == "nominal" else "nominal"
    assert any(not batch <= rows[other] for batch in batches)


def test_joint_critic_defaults_to_the_nominal_action_the_others_to_the_executed():
    assert TrainConfig(method="rl_cbf_joint").critic_action == "nominal"
    for method in ("rl", "rl_cbf_refine", "fdmca", "mnds"):
        assert TrainConfig(method=method).critic_action == "executed"
    assert TrainConfig(method="rl_cbf_joint", critic_action="executed").critic_action == "executed"


def test_config_is_a_typed_dataclass_with_documented_defaults():
    config = TrainConfig()
    assert config.method == "rl_cbf_joint" and config.episodes == 200
    assert dataclasses.is_dataclass(config.td3) and config.td3.policy_delay == 2


# method -> (name, shape of one robot's stack, dtype) of the network's observation input
INPUTS = {
    "rl": ("costmap", (4, 32, 32), np.bool_),
    "rl_cbf_refine": ("costmap", (4, 32, 32), np.bool_),
    "rl_cbf_joint": ("costmap", (4, 32, 32), np.bool_),
    "fdmca": ("scan", (3, 360), np.float32),
    "mnds": ("costmap", (10, 32, 32), np.bool_),
}


@pytest.mark.parametrize("method", METHODS)
def test_network_inputs_of_each_method_fit_its_env_networks_and_replay(method):
    net = TrainConfig(method=method).net
    key, shape, dtype = INPUTS[method]
    env = MultiRobotNavGymEnv(SCENARIO, **env_options(net))
    obs, _ = env.reset(seed=1)
    inputs = network_inputs(obs, net)
    assert set(inputs) == {key, "goal", "velocity"}
    assert inputs[key].shape == (4, *shape) and inputs[key].dtype == dtype
    assert inputs["goal"].shape == inputs["velocity"].shape == (4, 2)
    if key == "scan":  # ranges divided by the max range
        np.testing.assert_allclose(inputs["scan"], obs["scan"] / net.max_range, rtol=1e-6)
        assert inputs["scan"].min() >= 0.0 and inputs["scan"].max() == 1.0
    x = to_tensors(inputs)
    assert Actor(net)(x).shape == (4, 2)
    q1, q2 = TwinCritic(net)(x, torch.zeros(4, 2))
    assert q1.shape == q2.shape == (4,)
    buffer = ReplayBuffer(16, replay_obs_fields(net), {})
    buffer.start(inputs)  # the replay fields take the inputs as they are
    assert buffer.obs_fields[key].dtype == ("float16" if key == "scan" else "float32")
    wrong = MultiRobotNavGymEnv(SCENARIO, history=net.frames + 1).reset(seed=1)[0]
    with pytest.raises(ValueError, match="make the env with"):
        network_inputs(wrong, net)


def test_twin_critic_shares_its_trunk_unless_told_not_to():
    x = to_tensors({"costmap": np.ones((3, 4, 32, 32), np.float32), "goal": np.ones((3, 2),
                    np.float32), "velocity": np.zeros((3, 2), np.float32)})  # fmt: skip
    shared = TwinCritic(NetConfig())
    separate = TwinCritic(NetConfig(shared_critic_trunk=False))
    assert shared.trunk2 is None and separate.trunk2 is not None
    trunk_params = sum(p.numel() for p in shared.trunk.parameters())
    count = sum(p.numel() for p in separate.parameters()) - sum(
        p.numel() for p in shared.parameters()
    )
    assert count == trunk_params  # exactly one more trunk
    _, q2 = separate(x, torch.zeros(3, 2))
    q2.sum().backward()  # q2 reads the second trunk only
    assert all(p.grad is None for p in separate.trunk.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in separate.trunk2.parameters())


def test_the_3d_trunk_convolves_over_the_frames_and_round_trips_in_a_policy_file(tmp_path):
    net = NetConfig(conv="3d", channels=(4, 8, 16, 32))  # the lab's channels, pooled maps
    actor = Actor(net)
    assert isinstance(actor.trunk.maps[1], torch.nn.Conv3d)
    assert actor.trunk.maps[1].in_channels == 1
    side = 64 // 2 // 2**4
    assert actor.trunk.features == 32 * net.frames * side * side + 2 * net.embed
    g = torch.Generator().manual_seed(0)
    maps = (torch.rand(5, 4, 32, 32, generator=g) < 0.2).float()
    x = {"costmap": maps, "goal": torch.ones(5, 2), "velocity": torch.zeros(5, 2)}
    action = actor(x)
    assert action.shape == (5, 2) and bool((action.abs() <= 1).all())
    q1, q2 = TwinCritic(net)(x, action)
    assert q1.shape == q2.shape == (5,)
    path = TD3Policy(actor, net, {"method": "rl_cbf_joint"}).save(tmp_path / "policy.pt")
    loaded = TD3Policy.load(path)
    assert loaded.net == net
    torch.testing.assert_close(loaded.actor(x), action)
    with pytest.raises(ValueError, match=r"NetConfig\.conv"):
        NetConfig(conv="4d")


def test_method_fixes_its_net_fields_and_a_contradicting_net_raises():
    assert TrainConfig(method="rl").net == NetConfig()
    fdmca = TrainConfig(method="fdmca", net=NetConfig(embed=16)).net
    assert (fdmca.inputs, fdmca.frames, fdmca.hidden, fdmca.embed) == ("scan", 3, (128,), 16)
    assert TrainConfig(method="mnds").net.frames == 10
    assert method_net("mnds", TrainConfig(method="mnds").net) == TrainConfig(method="mnds").net
    assert TrainConfig(method="rl", net=NetConfig(frames=6)).net.frames == 6  # rl leaves K free
    with pytest.raises(ValueError, match=r"'mnds' takes net\.frames = 10, got 5"):
        TrainConfig(method="mnds", net=NetConfig(frames=5))
    with pytest.raises(ValueError, match=r"'rl_cbf_joint' takes net\.inputs = 'costmap'"):
        TrainConfig(net=NetConfig(inputs="scan"))
    with pytest.raises(ValueError, match=r"takes net\.hidden"):
        TrainConfig(method="fdmca", net=NetConfig(hidden=(64, 64)))
    with pytest.raises(ValueError, match="unknown method"):
        method_net("ppo")


@pytest.mark.parametrize("method", ["fdmca", "mnds"])
def test_baseline_policy_acts_in_its_env_and_round_trips(tmp_path, method):
    net = TrainConfig(method=method).net
    torch.manual_seed(0)
    policy = TD3Policy.load(TD3Policy(Actor(net), net, {"method": method}).save(tmp_path / "p.pt"))
    assert policy.method == method and policy.net == net
    assert policy.env_options == env_options(net) and policy.env_options["history"] == net.frames
    obs, _ = MultiRobotNavGymEnv(SCENARIO, **policy.env_options).reset(seed=2)
    actions = policy.act(obs)
    bounds = ActionBounds()
    assert (
        actions.shape == (4, 2) and np.all(actions >= bounds.low) and np.all(actions <= bounds.high)
    )
    again = TD3Policy.load(policy.save(tmp_path / "copy.pt"))
    np.testing.assert_array_equal(again.act(obs), actions)
    with pytest.raises(ValueError, match="make the env with"):  # the default history-4 env
        policy.act(MultiRobotNavGymEnv(SCENARIO).reset(seed=2)[0])


def test_policy_file_of_an_older_net_config_still_loads(tmp_path):
    net = NetConfig()
    TD3Policy(Actor(net), net, {"method": "rl"}).save(tmp_path / "new.pt")
    blob = torch.load(tmp_path / "new.pt", weights_only=True)
    new_fields = ("inputs", "beams", "max_range", "scan_channels", "scan_kernels", "scan_hidden")
    blob["net"] = {k: v for k, v in blob["net"].items() if k not in new_fields}
    blob["checksum"] = tree_checksum({k: v for k, v in blob.items() if k != "checksum"})
    torch.save(blob, tmp_path / "old.pt")
    assert TD3Policy.load(tmp_path / "old.pt").net == net


def test_trained_policy_loads_acts_in_the_box_and_round_trips(tmp_path):
    from models.policies import Policy

    train(_tiny(tmp_path, method="rl", episodes=1))
    policy = TD3Policy.load(tmp_path / "policy.pt")
    assert isinstance(policy, Policy) and policy.method == "rl"
    env = MultiRobotNavGymEnv(SCENARIO)
    obs, _ = env.reset(seed=3)
    actions = policy.act(obs)
    bounds = ActionBounds()
    assert actions.shape == (4, 2) and actions.dtype == np.float64
    assert np.all(actions >= bounds.low) and np.all(actions <= bounds.high)
    again = TD3Policy.load(policy.save(tmp_path / "copy.pt"))
    np.testing.assert_array_equal(again.act(obs), actions)
    with pytest.raises(ValueError, match="not a cbfqp TD3 policy"):
        torch.save({"format": "other"}, tmp_path / "bad.pt")
        TD3Policy.load(tmp_path / "bad.pt")
    blob = torch.load(tmp_path / "policy.pt", weights_only=True)
    name = next(iter(blob["actor"]))
    blob["actor"][name].view(-1)[0] = float("nan")
    blob["checksum"] = tree_checksum({k: v for k, v in blob.items() if k != "checksum"})
    torch.save(blob, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match="non-finite"):
        TD3Policy.load(tmp_path / "nan.pt")
    raw = (tmp_path / "policy.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="not a readable torch checkpoint"):
        TD3Policy.load(tmp_path / "cut.pt")


def test_cli_trains_and_evaluates_a_policy(tmp_path, capsys):
    from models.experiments.cli import main

    run = tmp_path / "run"
    argv = ["train", "--method", "rl_cbf_refine", "--scenario", SCENARIO, "--episodes", "1",
            "--max-episode-steps", "5", "--random-steps", "5", "--batch-size", "4",
            "--threads", "1", "--no-progress", "--out", str(run)]  # fmt: skip
    assert main(argv) == 0
    assert '"episodes": 1' in capsys.readouterr().out
    out = tmp_path / "eval"
    argv = ["evaluate", "--policy", str(run / "policy.pt"), "--scenarios", "empty_8",
            "--seeds", "1", "--out", str(out), "--no-gif", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    assert (out / "rl_cbf_refine" / "empty_8" / "summary.json").exists()
    assert not (out / "goal").exists()  # --policy alone evaluates only the policy
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["evaluate", "--policy", str(bad), "--out", str(out), "--no-gif"]) == 2


@pytest.mark.parametrize("method", ["mnds", "fdmca", "rl_cbf_joint"])
def test_policy_method_uses_the_training_layer_and_env(tmp_path, method):
    from models.experiments.methods import policy_method

    train(_tiny(tmp_path, method=method, episodes=1, max_episode_steps=4, random_steps=4))
    built = policy_method(tmp_path / "policy.pt")
    assert built.name == method
    assert (built.env_wrapper is not None) == (method == "rl_cbf_joint")
    expected = {"mnds": {"history": 10}, "fdmca": {"history": 3}, "rl_cbf_joint": {}}[method]
    assert {k: built.env_kwargs[k] for k in expected} == expected
    if method == "rl_cbf_joint":
        assert built.env_kwargs == {}  # the defaults: earlier results still resume
    env = MultiRobotNavGymEnv(SCENARIO, **built.env_kwargs)
    obs, _ = env.reset(seed=0)
    assert built.policy.act(obs).shape == (4, 2)


def _deep(out, **overrides) -> TrainConfig:
    world = WorldLearnerConfig(batch_size=8)
    return _tiny(out, method="rl_cbf_joint", world_model="deep", deep_from_episode=1,
                 world_update_every=1, world=world, **overrides)  # fmt: skip


def test_deep_world_model_takes_over_at_episode_m_and_the_run_resumes(tmp_path):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(_deep(straight, episodes=3))
    train(_deep(resumed, episodes=2))
    train(_deep(resumed, episodes=3))
    rows = _rows(straight / "episodes.csv")
    assert [r["world_model"] for r in rows] == ["quasi_static", "deep", "deep"]
    assert all(float(r["world_loss"]) > 0 for r in rows)
    assert rows == _rows(resumed / "episodes.csv")
    nets = [load_world_checkpoint(d / "world_model.pt")[0] for d in (straight, resumed)]
    a, b = (n.state_dict() for n in nets)
    assert all(torch.equal(a[k], b[k]) for k in a)
    initial = WorldModelLearner(WorldLearnerConfig(), 4, 64, seed=0).net.state_dict()
    assert not all(torch.equal(a[k], initial[k]) for k in a)  # it learned
    method = policy_method(straight / "policy.pt")
    assert method.env_wrapper.name == "cbf-single-deep"
    assert isinstance(method.env_wrapper.layer.world_model, DeepWorldModel)
    cascade = train_module.make_layer("cascade", world_model=method.env_wrapper.layer.world_model)
    first, backstop = (stage.world_model for stage in cascade.stages)
    assert first is method.env_wrapper.layer.world_model
    assert isinstance(backstop, QuasiStaticModel)
    (straight / "world_model.pt").unlink()
    with pytest.raises(ValueError, match=r"world_model\.pt"):
        policy_method(straight / "policy.pt")


def test_world_learner_fits_the_next_scan_of_a_moving_crowd():
    env = MultiRobotNavGymEnv("circle_crossing", history=4)
    obs, _ = env.reset(seed=3)
    core = env.core
    learner = WorldModelLearner(WorldLearnerConfig(batch_size=16, lr=3e-3), 4, 64, seed=0)
    for _ in range(20):
        poses = core.positions.copy(), core.headings.copy()
        next_obs, *_ = env.step(np.tile([0.5, 0.2], (core.num_robots, 1)))
        learner.add(obs["costmap"], obs["velocity"], next_scan_in_frame(core, *poses))
        obs = next_obs
    first = np.mean([learner.update() for _ in range(5)])
    for _ in range(150):
        learner.update()
    last = np.mean([learner.update() for _ in range(5)])
    assert last < 0.7 * first


def test_next_scan_in_frame_is_the_next_observation_when_the_robot_stays():
    env = MultiRobotNavGymEnv("sparse_4", history=4)
    env.reset(seed=0)
    core = env.core
    poses = core.positions.copy(), core.headings.copy()
    next_obs, *_ = env.step(np.zeros((core.num_robots, 2)))
    target = next_scan_in_frame(core, *poses)
    assert target.dtype == np.uint8 and target.shape == next_obs["costmap"][:, -1].shape
    # the same scan points, rasterised through world -> robot coordinates (the costmap from the
    # beams' own frame): rounding can move a point on a cell border into the next cell
    differ = (target != next_obs["costmap"][:, -1]).sum()
    assert target.sum() > 100 and differ <= 0.01 * target.sum()


def test_deep_world_model_needs_a_filtered_method():
    with pytest.raises(ValueError, match="unfiltered"):
        TrainConfig(method="rl", world_model="deep")


def test_policy_method_runs_a_policy_behind_another_layer(tmp_path):
    from cbfqp.cascade import CascadeFilter
    from cbfqp.safety_filter import SafetyFilter
    from models.experiments.cli import main

    train(_deep(tmp_path, episodes=1))
    path = tmp_path / "policy.pt"
    trained = policy_method(path)
    assert trained.name == "rl_cbf_joint" and trained.env_wrapper.name == "cbf-single-deep"
    cascade = policy_method(path, "cascade")
    assert cascade.name == "rl_cbf_joint+cascade"
    assert isinstance(cascade.env_wrapper.layer, CascadeFilter)
    first, backstop = (stage.world_model for stage in cascade.env_wrapper.layer.stages)
    assert isinstance(first, DeepWorldModel)  # the run's learned model, then the backstop
    assert isinstance(backstop, QuasiStaticModel)
    lean = policy_method(path, "lean")
    assert lean.name == "rl_cbf_joint+lean" and lean.env_wrapper.name == "cbf-lean-deep"
    stages = lean.env_wrapper.layer.stages
    assert [stage.config for stage in stages] == [s.config for s in presets.lean().stages]
    assert isinstance(stages[0].world_model, DeepWorldModel)
    assert isinstance(stages[1].world_model, QuasiStaticModel)
    single = policy_method(path, "single")
    assert single.name == "rl_cbf_joint+single"
    assert isinstance(single.env_wrapper.layer, SafetyFilter)
    none = policy_method(path, "none")
    assert none.name == "rl_cbf_joint+none" and none.env_wrapper is None
    with pytest.raises(ValueError, match="unknown policy layer 'brake'"):
        policy_method(path, "brake")
    out = tmp_path / "eval"
    argv = ["evaluate", "--policy", str(path), "--policy-layer", "cascade", "--scenarios",
            "empty_8", "--seeds", "1", "--out", str(out), "--no-gif", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    assert (out / "rl_cbf_joint+cascade" / "empty_8" / "summary.json").exists()


def test_make_layer_builds_each_kind_and_names_an_unknown_one():
    from cbfqp.safety_filter import SafetyFilter

    assert isinstance(train_module.make_layer("single"), SafetyFilter)
    for kind, reference in (("cascade", presets.paper_with_backstop()),
                            ("lean", presets.lean())):  # fmt: skip
        layer = train_module.make_layer(kind)
        assert [s.config for s in layer.stages] == [s.config for s in reference.stages]
        assert all(isinstance(s.world_model, QuasiStaticModel) for s in layer.stages)
    with pytest.raises(
        ValueError, match="unknown safety layer kind 'zone': one of single, cascade, lean"
    ):
        train_module.make_layer("zone")


def test_train_cli_names_an_unknown_scenario_without_a_traceback(capsys):
    from models.experiments.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--scenario", "nope", "--episodes", "1"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "cbfqp train: --scenario nope: unknown scenario 'nope'" in err
    assert "Traceback" not in err


def test_saturation_reads_a_runs_checkpoint(tmp_path, capsys):
    """``python -m models.rl.saturation`` on a tiny run: its figures, in their ranges, and a
    one-line error for a folder without a checkpoint."""
    from models.rl import saturation

    train(_tiny(tmp_path / "run", method="rl"))
    record = saturation.saturation(tmp_path / "run", samples=64)
    assert record["episode"] == 2 and 0.0 <= record["v_median"] <= 1.0
    assert 0.0 <= record["saturated"] <= 1.0
    assert set(record["q_at_speed"]) == {str(v) for v in saturation.SPEEDS}
    assert saturation.main([str(tmp_path / "run"), "--samples", "64"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| run | episode |") and json.loads(out[-1])[0]["episode"] == 2
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "config.json").write_text((tmp_path / "run" / "config.json").read_text())
    with pytest.raises(SystemExit) as exit_info:
        saturation.main([str(tmp_path / "empty")])
    assert exit_info.value.code == 2 and "no checkpoint" in capsys.readouterr().err
