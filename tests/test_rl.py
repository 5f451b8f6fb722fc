"""The DQN pieces and a short training run that demonstrably learns."""

import csv
import json

import numpy as np
import pytest
from conftest import EASY_WORLD, TINY_ARCH

from berry_edge.accelerator import Accelerator, DeviceSpec
from berry_edge.cli import main
from berry_edge.experiments.evaluate import Case, evaluate
from berry_edge.experiments.train import train
from berry_edge.hw.biterrors import FreshBitErrors, Site
from berry_edge.hw.quant import quantize
from berry_edge.nav.env import decode_depth, encode_depth
from berry_edge.nn.checkpoint import load_checkpoint, save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.nn.optim import Adam
from berry_edge.rl.config import TrainConfig
from berry_edge.rl.replay import NStep, ReplayBuffer
from berry_edge.rl.update import BerryPass, dqn_update, td_pass


def _obs(value: float) -> dict:
    return {"depth": np.full((1, 48, 48), value, np.float32), "goal": np.full(4, value, np.float32)}


def test_n_step_returns_bootstrap_and_terminal():
    ns = NStep(3, 0.5)
    out = []
    for k in range(4):
        out += ns.push(_obs(k), k, 1.0, _obs(k + 1), False, False)
    assert [a for _, a, *_ in out] == [0, 1]
    _, _, ret, nxt, disc = out[0]
    assert ret == pytest.approx(1 + 0.5 + 0.25) and disc == pytest.approx(0.125)
    assert nxt["goal"][0] == 3
    tail = ns.push(_obs(4), 4, 2.0, _obs(5), True, False)
    assert [a for _, a, *_ in tail] == [2, 3, 4]
    assert tail[-1][2] == pytest.approx(2.0) and tail[-1][4] == 0.0  # terminal: no bootstrap
    trunc = NStep(3, 0.5)
    (t,) = trunc.push(_obs(0), 0, 1.0, _obs(1), False, True)
    assert t[4] == pytest.approx(0.5), "a timeout bootstraps from the final observation"


def test_replay_stores_depth_within_half_a_code():
    depth = np.random.default_rng(0).random((1, 48, 48)).astype(np.float32)
    assert np.max(np.abs(decode_depth(encode_depth(depth)) - depth)) <= 0.5 / 255 + 1e-7
    buf = ReplayBuffer(4, (1, 48, 48), 4)
    for k in range(6):
        buf.add(_obs(k / 10), k, float(k), _obs(k / 10 + 0.05), 0.9)
    assert buf.size == 4
    batch = buf.sample(64, np.random.default_rng(1))
    assert set(batch["action"].tolist()) == {2, 3, 4, 5}  # the ring kept the newest four


def _batch(rng, size=16):
    obs = {"depth": rng.random((size, 1, 48, 48)).astype(np.float32),
           "goal": rng.standard_normal((size, 4)).astype(np.float32)}
    return {"obs": obs, "next_obs": {k: v[::-1].copy() for k, v in obs.items()},
            "action": rng.integers(0, 25, size),
            "ret": rng.standard_normal(size).astype(np.float32),
            "discount": np.full(size, 0.9, np.float32)}


def test_berry_perturbed_pass_perturbs_both_networks_and_keeps_masters_clean():
    net = Network(TINY_ARCH, seed=1).astype(np.float32)
    acc = Accelerator()
    acc.load(net)
    masters = {k: v.copy() for k, v in net.params().items()}
    seen = {"q": [], "target": []}
    berr = FreshBitErrors(0.05, seed=9, pass_key=0)

    def spy(codes, site):
        out = berr(codes, site)
        if site.buffer == "weights":
            seen[site.network].append((site.gemm, int(np.count_nonzero(out != codes))))
        else:
            assert np.array_equal(out, codes), "activations are not perturbed by default"
        return out

    batch = _batch(np.random.default_rng(2))
    clean_loss, _, clean_grads = td_pass(acc, batch, 1.0)
    loss, _, grads = td_pass(acc, batch, 1.0, spy)
    # two Q passes and one target pass, each reading the 3 GEMM layers in order
    assert [g for g, _ in seen["q"]] == [0, 1, 2] * 2
    assert [g for g, _ in seen["target"]] == [0, 1, 2]
    assert all(n > 0 for _, n in seen["q"] + seen["target"])
    assert loss != clean_loss
    assert any(not np.allclose(grads[k], clean_grads[k]) for k in grads)
    for k, v in net.params().items():
        assert np.array_equal(v, masters[k]), "a pass must not touch the master weights"
    # the same update draws the same pattern for both Q passes (argmax and Q(s, a)), the
    # target network and the next update their own
    w = acc.read_weights("q", 0)
    site = Site("q", "weights", 0, 0)
    same = FreshBitErrors(0.05, 9, pass_key=0)
    assert np.array_equal(berr(w, site), same(w, site))
    assert not np.array_equal(FreshBitErrors(0.05, 9, pass_key=1)(w, site), berr(w, site))
    assert not np.array_equal(berr(w, Site("target", "weights", 0, 0)), berr(w, site))


def _berry_errors(p: float, seed: int, update: int, perturb_activations: bool):
    """The corruptor of BERRY's perturbed pass, as `dqn_update` builds it for (p, seed,
    update): fresh patterns for the weights of 'q' and 'target', and for the activations
    only with perturb_activations."""
    return FreshBitErrors(p, seed, pass_key=update, activations=perturb_activations,
                          shared_activations=False)


@pytest.mark.parametrize("perturb_activations", [False, True])
def test_berry_update_steps_from_the_exact_average_of_clean_and_perturbed_gradients(
        perturb_activations):
    """The step `dqn_update` takes in BERRY mode is the Adam step on 0.5 x (clean TD-pass
    gradient + perturbed TD-pass gradient), the perturbed pass drawing the errors of that
    update; not the clean one, not the perturbed one, not another mix. (No gradient clipping
    here: max_grad_norm is far above the norm.)"""
    p, seed, update, lr = 0.05, 4, 7, 1e-2
    batch = _batch(np.random.default_rng(3))
    net = Network(TINY_ARCH, seed=1).astype(np.float32)
    acc = Accelerator()
    acc.load(net)
    before = {k: v.copy() for k, v in net.params().items()}
    clean_loss, clean_q, clean = td_pass(acc, batch, 1.0)
    errors = _berry_errors(p, seed, update, perturb_activations)
    perturbed_loss, perturbed_q, perturbed = td_pass(acc, batch, 1.0, errors)

    stats = dqn_update(acc, Adam(lr=lr), batch, update=update, delta=1.0, max_grad_norm=1e9,
                       weight_clip_std=None,
                       berry=BerryPass(p, perturb_activations, shared_activations=False),
                       seed=seed)
    after = acc.nets["q"].params()

    def adam_step(grads):
        params = {k: v.copy() for k, v in before.items()}
        Adam(lr=lr).step(params, grads)
        return params

    average = {k: 0.5 * (clean[k] + perturbed[k]) for k in clean}
    expected = adam_step(average)
    for k in after:
        np.testing.assert_allclose(after[k], expected[k], rtol=1e-6, atol=1e-9, err_msg=k)
    assert stats.loss == pytest.approx(0.5 * (clean_loss + perturbed_loss), rel=1e-6)
    assert stats.q_mean == pytest.approx(0.5 * (clean_q + perturbed_q), rel=1e-6)
    norm = float(np.sqrt(sum(float(np.vdot(g, g)) for g in average.values())))
    assert stats.grad_norm == pytest.approx(norm, rel=1e-6)
    # the check has the power to tell: the other candidate steps are far from the one taken
    assert clean_loss != perturbed_loss
    for weights in ((1.0, 0.0), (0.0, 1.0), (0.25, 0.75), (0.75, 0.25)):
        wrong = adam_step({k: weights[0] * clean[k] + weights[1] * perturbed[k] for k in clean})
        assert any(not np.allclose(after[k], wrong[k], rtol=1e-4, atol=1e-7) for k in after), \
            weights
    # the step was written back: the weight SRAM holds the codes of the new master weights
    assert np.array_equal(acc.read_weights("q", 0), quantize(after["0.W"]).codes)


def test_berry_update_differs_from_a_classical_one():
    rng = np.random.default_rng(3)
    batch = _batch(rng)
    accs = []
    for p in (None, 0.05):
        net = Network(TINY_ARCH, seed=1).astype(np.float32)
        acc = Accelerator()
        acc.load(net)
        dqn_update(acc, Adam(lr=1e-2), batch, update=0, delta=1.0, max_grad_norm=10.0,
                   weight_clip_std=None, seed=4,
                   berry=None if p is None else BerryPass(p, activations=False))
        accs.append(acc)
    q0, q1 = (a.nets["q"].params() for a in accs)
    assert any(not np.array_equal(q0[k], q1[k]) for k in q0)
    # the step was written back: the weight SRAM holds the codes of the new master weights
    w = accs[1].nets["q"].layers[0].params["W"]
    assert np.array_equal(accs[1].read_weights("q", 0), quantize(w).codes)


@pytest.mark.slow
def test_short_training_learns(tmp_path, tiny_policy):
    cfg = TrainConfig(init_from=tiny_policy, world=EASY_WORLD, steps=4000, learning_starts=500,
                      buffer_size=10_000, eval_every=10**6, target_update=100,
                      exploration_fraction=0.5, lr=1e-3, seed=3)
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["updates"] == (4000 - 500) // 4
    for name in ("config.json", "metrics.csv", "eval.csv", "last.npz", "best.npz",
                 "learning_curve.png"):
        assert (tmp_path / "run" / name).is_file()
    assert json.loads((tmp_path / "run" / "config.json").read_text())["steps"] == 4000
    rates = {}
    for policy in (tiny_policy, str(tmp_path / "run" / "last.npz")):
        _, s = evaluate(Case(policy=policy, ber=0.0, world=EASY_WORLD, episodes=50), maps=2,
                        workers=1)
        rates[policy] = s["success_rate"]
    untrained, trained = rates.values()
    assert untrained < 0.4
    assert trained > untrained + 0.4, rates


def test_train_refuses_an_existing_run_and_bad_config(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "keep.txt").write_text("precious")
    assert main(["train", "--out", str(tmp_path / "run"), "--steps", "10"]) == 2
    assert (tmp_path / "run" / "keep.txt").read_text() == "precious"
    assert main(["train", "--out", str(tmp_path / "new"), "--ber", "2"]) == 2
    assert main(["train", "--out", str(tmp_path / "new"), "--set", "nonsense=1"]) == 2
    assert not (tmp_path / "new").exists()
    err = capsys.readouterr().err
    assert "already exists" in err and "--ber must be in [0, 1]" in err and "unknown field" in err


def test_berry_warmup_runs_classical_unclipped_updates_first(monkeypatch):
    import berry_edge.rl.agent as agent_module
    from berry_edge.rl.agent import DQNAgent

    calls = []

    def record(acc, opt, batch, **kw):
        calls.append((kw["berry"] and kw["berry"].p, kw["weight_clip_std"]))
        return None

    monkeypatch.setattr(agent_module, "dqn_update", record)
    net = Network(TINY_ARCH, seed=1).astype(np.float32)
    acc = Accelerator()
    acc.load(net)
    cfg = TrainConfig(weight_clip_std=3.0, batch_size=4, learning_starts=4, buffer_size=16)
    agent = DQNAgent(acc, cfg, seed=0, berry=BerryPass(0.01), berry_from_update=2)
    for k in range(8):
        agent.observe(0, _obs(k / 10), k, 1.0, _obs(k / 10), True, False)
    for _ in range(4):
        agent.update()
    assert calls == [(None, None), (None, None), (0.01, 3.0), (0.01, 3.0)]


def test_train_with_unsigned_decoding_builds_that_accelerator(monkeypatch, tmp_path, tiny_policy):
    import berry_edge.experiments.train as train_module

    made = []

    class Spy(Accelerator):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(train_module, "Accelerator", Spy)
    cfg = TrainConfig(mode="berry", perturb_activations=True,
                      device=DeviceSpec(unsigned_activations=True),
                      init_from=tiny_policy, world=EASY_WORLD, steps=160, learning_starts=96,
                      batch_size=8, eval_every=10**6, eval_episodes=2, seed=3)
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["updates"] > 0
    assert made and made[0].unsigned_activations and made[0].nonnegative_inputs == ("depth",)
    assert made[0].decode_masks  # the masks are built at load
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["unsigned_activations"] is True


def test_unsigned_decoding_without_activation_errors_is_refused():
    from berry_edge.errors import BerryError

    for cfg in (TrainConfig(device=DeviceSpec(unsigned_activations=True)),
                TrainConfig(mode="berry", perturb_activations=False,
                            device=DeviceSpec(unsigned_activations=True))):
        with pytest.raises(BerryError, match="perturb-activations"):
            cfg.validate()


def test_berry_run_never_keeps_a_warmup_checkpoint(monkeypatch, tmp_path, tiny_policy):
    import berry_edge.experiments.train as train_module

    rates = iter([0.9, 0.9, 0.5, 0.6, 0.4, 0.4, 0.4, 0.4])
    monkeypatch.setattr(train_module, "selection_success", lambda acc, cfg: (next(rates), 0.0))
    cfg = TrainConfig(mode="berry", init_from=tiny_policy, world=EASY_WORLD, steps=160,
                      learning_starts=96, batch_size=8, eval_every=4, berry_warmup_updates=8,
                      seed=3, selection="error_free")
    summary = train(cfg, tmp_path / "run", progress=False)
    with (tmp_path / "run" / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert summary["updates"] >= 16
    assert [(int(r["update"]), r["best"]) for r in rows[:4]] == [
        (4, "0"), (8, "0"), (12, "1"), (16, "1")]
    assert summary["best_selection_success"] == 0.6


def test_robust_selection_keeps_the_best_mean_and_the_error_free_best_apart(
        monkeypatch, tmp_path, tiny_policy):
    """A berry run (selection auto = robust) keeps as best.npz the evaluation with the best
    mean of error-free and faulty success, and as best-error-free.npz the one with the best
    error-free success; each file holds the weights of its evaluation."""
    import berry_edge.experiments.train as train_module

    clean = iter([0.9, 0.5, 0.8, 0.4])
    faulty = iter([0.1, 0.7, 0.6, 0.2])
    seen = []

    def clean_rate(acc, cfg):
        seen.append({k: v.copy() for k, v in acc.nets["q"].params().items()})
        return next(clean), 0.0

    monkeypatch.setattr(train_module, "selection_success", clean_rate)
    monkeypatch.setattr(train_module, "faulty_selection_success", lambda acc, cfg: next(faulty))
    cfg = TrainConfig(mode="berry", init_from=tiny_policy, world=EASY_WORLD, steps=160,
                      learning_starts=96, batch_size=8, eval_every=4, seed=3)
    assert cfg.robust_selection
    train(cfg, tmp_path / "run", progress=False)
    with (tmp_path / "run" / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))[:4]
    assert [float(r["score"]) for r in rows] == pytest.approx([0.5, 0.6, 0.7, 0.3])
    assert [r["best"] for r in rows] == ["1", "1", "1", "0"]
    assert [r["best_error_free"] for r in rows] == ["1", "0", "0", "0"]
    best = load_checkpoint(tmp_path / "run" / "best.npz").network.params()
    error_free = load_checkpoint(tmp_path / "run" / "best-error-free.npz").network.params()
    assert all(np.array_equal(best[k], seen[2][k]) for k in best)
    assert all(np.array_equal(error_free[k], seen[0][k]) for k in error_free)
    assert not TrainConfig(mode="classical").robust_selection


def test_selection_rules_are_checked():
    from berry_edge.errors import BerryError

    with pytest.raises(BerryError, match="selection must be"):
        TrainConfig(selection="best").validate()
    with pytest.raises(BerryError, match="needs --mode berry"):
        TrainConfig(mode="classical", selection="robust").validate()


def test_a_config_recorded_before_the_paper_faithful_fields_runs_as_it_did():
    """config.json / policy metadata without quantization_aware are older runs: they ran
    quantization-aware, with per-sample activation flips and error-free selection."""
    old = TrainConfig(mode="berry").to_dict()
    for key in ("quantization_aware", "shared_activation_errors", "selection"):
        del old[key]
    cfg = TrainConfig.from_dict(old)
    assert (cfg.quantization_aware, cfg.shared_activation_errors, cfg.selection) == (
        True, False, "error_free")
    fresh = TrainConfig.from_dict(TrainConfig(mode="berry").to_dict())
    assert (fresh.quantization_aware, fresh.shared_activation_errors, fresh.selection) == (
        False, True, "auto")


def test_float_clean_pass_is_the_float_networks_td_gradient():
    """The paper's classical step: with `clean=FloatPasses`, dqn_update takes the Adam step
    on the gradient of the float networks' TD loss (Double DQN target from the float
    target network), then writes the post-training-quantized codes of the new weights;
    it differs from the quantization-aware step through the int8 accelerator."""
    from berry_edge.nn.losses import huber_loss
    from berry_edge.rl.float_pass import FloatPasses

    batch = _batch(np.random.default_rng(8))
    lr = 1e-2
    steps = {}
    for clean in ("float", "int8"):
        net = Network(TINY_ARCH, seed=2).astype(np.float32)
        acc = Accelerator()
        acc.load(net)
        passes = FloatPasses(acc) if clean == "float" else None
        dqn_update(acc, Adam(lr=lr), batch, update=0, delta=1.0, max_grad_norm=1e9,
                   weight_clip_std=None, berry=None, seed=0, clean=passes)
        steps[clean] = acc
    ref_q, ref_t = Network(TINY_ARCH, seed=2).astype(np.float32), None
    ref_t = ref_q.clone()
    before = {k: v.copy() for k, v in ref_q.params().items()}
    rows = np.arange(batch["action"].size)
    best = np.argmax(ref_q.forward(batch["next_obs"]), axis=1)
    y = batch["ret"] + batch["discount"] * ref_t.forward(batch["next_obs"])[rows, best]
    q = ref_q.forward(batch["obs"])
    _, dq_sa = huber_loss(q[rows, batch["action"]], y.astype(np.float32), 1.0)
    dq = np.zeros_like(q)
    dq[rows, batch["action"]] = dq_sa
    ref_q.backward(dq)
    Adam(lr=lr).step(before, ref_q.grads())
    after = steps["float"].nets["q"].params()
    for k in after:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)
    assert np.array_equal(steps["float"].read_weights("q", 0), quantize(after["0.W"]).codes)
    int8 = steps["int8"].nets["q"].params()
    assert any(not np.array_equal(after[k], int8[k]) for k in after)
    with pytest.raises(ValueError, match="no SRAM"):
        FloatPasses(steps["float"]).forward(batch["obs"], "q", FreshBitErrors(0.1, 0))


def test_td_target_is_double_dqn_not_the_target_networks_max():
    """y = R + discount x Q_target(s', argmax_a Q(s', a)): the online network picks, the
    target network values. With Q and target different, the plain-DQN target
    (max_a Q_target(s', a)) gives another loss, so the test can tell them apart."""
    from berry_edge.nn.losses import huber_loss
    from berry_edge.rl.float_pass import FloatPasses

    batch = _batch(np.random.default_rng(11))
    q, target = (Network(TINY_ARCH, seed=s).astype(np.float32) for s in (5, 6))
    acc = Accelerator()
    acc.load(q, target)
    loss, _, _ = td_pass(FloatPasses(acc), batch, 1.0)
    rows, action = np.arange(batch["action"].size), batch["action"]
    q_next, t_next = q.forward(batch["next_obs"]), target.forward(batch["next_obs"])
    q_sa = q.forward(batch["obs"])[rows, action]

    def loss_with(next_value):
        y = (batch["ret"] + batch["discount"] * next_value).astype(np.float32)
        return huber_loss(q_sa, y, 1.0)[0]

    double = loss_with(t_next[rows, np.argmax(q_next, axis=1)])
    plain = loss_with(t_next.max(axis=1))
    assert loss == pytest.approx(double, rel=1e-6)
    assert abs(plain - double) > 1e-3 * abs(double)


def test_train_refuses_an_actor_critic_warm_start(tmp_path):
    """An imported PPO / A2C actor (outputs: logits) cannot seed DQN training."""
    from berry_edge.errors import BerryError
    from berry_edge.experiments.train import initial_network

    actor = tmp_path / "actor.npz"
    save_checkpoint(actor, Network({**TINY_ARCH, "outputs": "logits"}))
    with pytest.raises(BerryError, match="not Q-values"):
        initial_network(TrainConfig(init_from=str(actor)))
