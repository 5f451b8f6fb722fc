"""`berry-edge policy import`: SB3 DQN / PPO / A2C zips and torch state_dicts made here, tiny
(a few hundred training steps at most), their equivalence with the torch model, the int8
deployment's greedy actions, and the refusals. Skipped without torch or stable_baselines3."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
from torch import nn  # noqa: E402

import berry_edge  # noqa: E402
from berry_edge.accelerator import Accelerator  # noqa: E402
from berry_edge.cli import main  # noqa: E402
from berry_edge.constants import REPORT_SEED_BASE  # noqa: E402
from berry_edge.errors import BerryError  # noqa: E402
from berry_edge.experiments.policy_import import import_policy, int8_vs_float  # noqa: E402
from berry_edge.nav.env import (  # noqa: E402
    UavNavEnv,
    decode_depth,
    encode_depth,
    nonnegative_observations,
)
from berry_edge.nn.checkpoint import load_checkpoint  # noqa: E402
from berry_edge.nn.summary import load_policy  # noqa: E402
from berry_edge.rl.rollout import stack  # noqa: E402

NATURE_CNN_HEAD = ["conv2d", "relu", "conv2d", "relu", "conv2d", "relu", "flatten", "linear",
                   "relu", "concat", "linear", "relu", "linear", "relu", "linear"]
"""SB3's default MultiInputPolicy on the env: NatureCNN on the uint8 depth (its linear layer
and ReLU included), the goal concatenated, then the 64-64 MLP head and the output layer."""
AGREEMENT = 0.9
"""Least share of the fixed batch on which the int8 deployment's greedy action is the float
network's. Per-tensor int8 weights and per-sample int8 activations move every output by a
fraction of a percent of its range, so an action flips only where the float network's two
best outputs are closer than that: rare for a trained network, a few observations in twenty
for an untrained actor, whose logits are nearly uniform (SB3 initialises action_net with
gain 0.01). 0.9 holds for both and fails for a deployment that is wrong (a misplaced
scale, a transposed weight: about 1/25 agreement)."""


@pytest.fixture(scope="module")
def batch() -> dict[str, np.ndarray]:
    """A fixed batch: the first observations of 16 report missions and a few random steps
    of each, with the depth on the uint8 grid (what an SB3 model on the registered env sees,
    so that the float network and the model get the same input to the bit)."""
    env, rng, obs = UavNavEnv(), np.random.default_rng(0), []
    for i in range(16):
        o, _ = env.reset(seed=REPORT_SEED_BASE + i)
        obs.append(o)
        for _ in range(3):
            o, _, terminated, truncated, _ = env.step(int(rng.integers(25)))
            if terminated or truncated:
                break
            obs.append(o)
    out = stack(obs)
    out["depth"] = decode_depth(encode_depth(out["depth"]))
    return out


def _as_torch(obs: dict[str, np.ndarray], depth_codes: bool) -> dict[str, torch.Tensor]:
    depth = encode_depth(obs["depth"]) if depth_codes else obs["depth"]
    return {"depth": torch.as_tensor(depth).float(), "goal": torch.as_tensor(obs["goal"])}


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, object]:
    """Tiny SB3 models on the registered env (uint8 depth): a DQN trained 200 steps, an
    untrained PPO and A2C with ReLU (SB3's actor-critic default is Tanh, which the
    accelerator does not run), and a stock PPO (Tanh) for the refusal."""
    torch.set_num_threads(1)
    env = gym.make(berry_edge.ENV_ID)
    relu = {"activation_fn": nn.ReLU}
    made = {
        "dqn": sb3.DQN("MultiInputPolicy", env, learning_starts=50, buffer_size=500,
                       train_freq=4, device="cpu", seed=0),
        "ppo": sb3.PPO("MultiInputPolicy", env, n_steps=64, device="cpu", seed=0,
                       policy_kwargs=relu),
        "a2c": sb3.A2C("MultiInputPolicy", env, device="cpu", seed=1, policy_kwargs=relu),
        "ppo-tanh": sb3.PPO("MultiInputPolicy", env, n_steps=64, device="cpu", seed=0),
    }
    made["dqn"].learn(200)
    folder = tmp_path_factory.mktemp("sb3")
    for name, model in made.items():
        model.save(folder / f"{name}.zip")
    return {"folder": folder, **made}


def _deployed_agreement(net, batch) -> float:
    acc = Accelerator(None, nonnegative_inputs=nonnegative_observations())
    acc.load(net, inference=True)
    return float(np.mean(acc.q_values(batch).argmax(1) == net.forward(batch).argmax(1)))


def test_sb3_dqn_imports_its_q_network(models, batch):
    imported = import_policy(models["folder"] / "dqn.zip", "dqn")
    net = imported.network
    assert net.outputs == "q_values"
    assert [s["type"] for s in net.arch["layers"]] == NATURE_CNN_HEAD
    with torch.no_grad():
        want = models["dqn"].q_net(_as_torch(batch, depth_codes=True)).numpy()
    np.testing.assert_allclose(net.forward(batch), want, rtol=1e-4, atol=1e-5)
    assert _deployed_agreement(net, batch) >= AGREEMENT


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_sb3_actor_critic_imports_its_actor_logits(models, batch, algo):
    net = import_policy(models["folder"] / f"{algo}.zip", algo).network
    assert net.outputs == "logits"
    assert [s["type"] for s in net.arch["layers"]] == NATURE_CNN_HEAD
    policy = models[algo].policy
    with torch.no_grad():
        want = policy.get_distribution(_as_torch(batch, depth_codes=True)).distribution.logits
    got = net.forward(batch)
    # the distribution's logits are normalised (log-softmax): equal up to a per-row shift
    np.testing.assert_allclose(got - got.max(1, keepdims=True),
                               (want - want.max(1, keepdim=True)[0]).numpy(), atol=1e-5)
    greedy = models[algo].predict({k: encode_depth(v) if k == "depth" else v
                                   for k, v in batch.items()}, deterministic=True)[0]
    np.testing.assert_array_equal(got.argmax(1), greedy)
    assert _deployed_agreement(net, batch) >= AGREEMENT


class GoalNet(nn.Module):
    """A plain torch network the layer kinds express: conv, pool, goal concat after the
    flatten, two linear layers; `scale` is what it multiplies its depth input by."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(1, 4, 5, stride=2, padding=1)
        self.fc = nn.Linear(4 * 11 * 11 + 4, 16)
        self.out = nn.Linear(16, 25)

    def forward(self, depth: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        x = torch.max_pool2d(torch.relu(self.conv(depth)), 2).flatten(1)
        return self.out(torch.relu(self.fc(torch.cat([x, goal], 1))))


GOAL_NET_LAYERS = "conv2d:stride=2:padding=1,relu,maxpool2d,flatten,concat,linear,relu,linear"


@pytest.mark.parametrize("depth_scale", [1, 255])
def test_a_state_dict_imports_with_its_layer_list(tmp_path, batch, depth_scale):
    torch.manual_seed(0)
    model = GoalNet().eval()
    torch.save(model.state_dict(), tmp_path / "net.pt")
    imported = import_policy(tmp_path / "net.pt", "goalnet", GOAL_NET_LAYERS,
                             depth_scale=depth_scale)
    net = imported.network
    assert net.gemm_layers() == [0, 5, 7]
    given = _as_torch(batch, depth_codes=depth_scale == 255)
    with torch.no_grad():
        want = model(given["depth"], given["goal"]).numpy()
    np.testing.assert_allclose(net.forward(batch), want, rtol=1e-4, atol=1e-5)
    assert _deployed_agreement(net, batch) >= AGREEMENT


def test_the_import_writes_a_policy_file_with_its_paired_report(models, tmp_path, capsys):
    out = tmp_path / "dqn.npz"
    assert main(["policy", "import", str(models["folder"] / "dqn.zip"), "--out", str(out),
                 "--missions", "2", "--world", "sparse", "--json"]) == 0
    printed = capsys.readouterr().out
    assert '"int8_minus_float_points"' in printed
    record = load_checkpoint(out).train_config["imported"]
    report = record["int8_vs_float"]
    assert record["outputs"] == "q_values" and record["format"] == "stable-baselines3"
    assert report["missions"] == 2 and len(report["int8_wilson95"]) == 2
    assert -100 <= report["int8_minus_float_points"] <= 100
    assert load_policy(out).outputs == "q_values"


def test_a_state_dict_is_reported_against_its_float_network(tmp_path):
    """A state_dict has no torch model to fly: the float row is the imported network."""
    torch.manual_seed(1)
    torch.save(GoalNet().state_dict(), tmp_path / "net.pt")
    imported = import_policy(tmp_path / "net.pt", "goalnet", GOAL_NET_LAYERS)
    assert imported.reference is None and imported.source["max_abs_diff"] == 0.0
    report = int8_vs_float(imported, missions=3, world="sparse")
    assert report["seeds"] == f"{REPORT_SEED_BASE} + i, i < 3"
    assert 0 <= report["float_success"] <= 1 and 0 <= report["int8_success"] <= 1


@pytest.mark.parametrize(("make", "message"), [
    (lambda d, _: [str(d / "ppo-tanh.zip")],
     "unsupported layer mlp_extractor.policy_net.1: Tanh()"),
    (lambda _, t: [str(t), "--layers", "flatten,tanh,linear"], "unsupported layer 'tanh'"),
    (lambda _, t: [str(t), "--layers", "flatten,concat,linear,linear"],
     "unsupported layer norm: its weight has shape (16,)"),
    (lambda _, t: [str(t)], "give its layers with --layers"),
    (lambda d, _: [str(d / "dqn.zip"), "--layers", "linear"], "drop --layers, --outputs"),
])
def test_unsupported_models_are_one_line_and_exit_2(models, tmp_path, capsys, make, message):
    net = nn.Sequential(nn.Flatten(), nn.Linear(2308, 16), nn.LayerNorm(16), nn.Linear(16, 25))
    torch.save({k.replace("2.", "norm."): v for k, v in net.state_dict().items()},
               tmp_path / "norm.pt")
    args = make(models["folder"], tmp_path / "norm.pt")
    assert main(["policy", "import", *args, "--out", str(tmp_path / "p.npz")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "p.npz").exists()


def test_learn_refuses_an_actor_critic_warm_start(models, tmp_path, capsys):
    ppo = tmp_path / "ppo.npz"
    assert main(["policy", "import", str(models["folder"] / "ppo.zip"), "--out", str(ppo),
                 "--missions", "0"]) == 0
    capsys.readouterr()
    run = tmp_path / "run"
    assert main(["learn", "--chip", "chip2", "--vdd", "0.70", "--from", str(ppo),
                 "--steps", "50", "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "its outputs are an actor-critic policy's logits" in err and err.count("\n") == 1
    assert not run.exists()


def test_a_model_on_a_flattened_observation_is_refused(tmp_path):
    env = gym.wrappers.FlattenObservation(gym.make(berry_edge.ENV_ID,
                                                   depth_format="float32"))
    sb3.DQN("MlpPolicy", env, buffer_size=10, device="cpu").save(tmp_path / "flat.zip")
    with pytest.raises(BerryError, match="was the observation flattened"):
        import_policy(tmp_path / "flat.zip", "flat")


@pytest.mark.slow
def test_an_imported_dqn_is_evaluated_on_a_die_and_learns_on_it(models, tmp_path, capsys):
    """evaluate (and sweep, tune-vdd, reproduce --policy, which load a policy the same way)
    and learn take the imported file; learn puts its Q and target networks on the die."""
    dqn = tmp_path / "dqn.npz"
    assert main(["policy", "import", str(models["folder"] / "dqn.zip"), "--out", str(dqn),
                 "--missions", "0"]) == 0
    assert main(["evaluate", "--policy", str(dqn), "--chip", "chip2", "--vdd", "0.70",
                 "--maps", "1", "--episodes", "1", "--workers", "1", "--json"]) == 0
    assert '"success_rate"' in capsys.readouterr().out
    run = tmp_path / "learn"
    assert main(["learn", "--chip", "chip2", "--vdd", "0.70", "--from", str(dqn),
                 "--baseline", str(dqn), "--steps", "40", "--episodes", "1",
                 "--guard-window", "0", "--set", "learning_starts=32", "--workers", "1",
                 "--no-progress", "--out", str(run)]) == 0
    learned = load_checkpoint(run / "ondevice.npz").network
    assert learned.arch["layers"] == load_checkpoint(dqn).network.arch["layers"]
