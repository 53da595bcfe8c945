"""ddpg/paper-jax (PaperJaxDDPG): batch norm in training mode for updates and inference mode for
acting, critic-only L2, bit-for-bit save/resume and seeding, and one update equal to SB3's
PaperDDPGPolicy from the same weights and batch."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("sbx")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402
from stable_baselines3 import DDPG  # noqa: E402
from stable_baselines3.common.type_aliases import ReplayBufferSamples  # noqa: E402

from biped_bench import agents  # noqa: E402
from biped_bench.agents.paper_jax import PaperJaxDDPG, PaperJaxPolicy, paper_updates  # noqa: E402
from biped_bench.agents.paper_policy import PaperDDPGPolicy, paper_policy_kwargs  # noqa: E402
from sbx.common.type_aliases import ReplayBufferSamplesNp  # noqa: E402

torch.set_num_threads(1)  # two shared cores on the test machine


def _make(seed: int = 0, net_arch: list[int] | None = None) -> PaperJaxDDPG:
    """The paper-jax preset on Pendulum-v1 (small nets for time unless given)."""
    config = agents.resolve("ddpg", "paper-jax", {"learning_starts": 100, "net_arch": net_arch or [32, 32]})
    return agents.build_model("ddpg", config, gym.make("Pendulum-v1"), seed=seed, total_steps=2000)


def _leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _same(a, b) -> bool:
    la, lb = _leaves(a), _leaves(b)
    return len(la) == len(lb) > 0 and all(x.dtype == y.dtype and np.array_equal(x, y) for x, y in zip(la, lb))


def _batch(n: int, obs_dim: int = 3, act_dim: int = 1, seed: int = 0) -> ReplayBufferSamplesNp:
    rng = np.random.default_rng(seed)
    f = np.float32
    return ReplayBufferSamplesNp(rng.normal(0, 2, (n, obs_dim)).astype(f), rng.uniform(-1, 1, (n, act_dim)).astype(f),
                                 rng.normal(0, 2, (n, obs_dim)).astype(f), (rng.random(n) < 0.1).astype(f),
                                 rng.normal(0, 1, n).astype(f), np.full(n, 0.99, f))


@pytest.fixture(scope="module")
def trained() -> PaperJaxDDPG:
    model = _make()
    model.learn(400)
    return model


def test_preset_builds_the_papers_networks():
    model = _make(net_arch=[400, 300])
    assert type(model) is PaperJaxDDPG and type(model.policy) is PaperJaxPolicy
    assert (model.batch_size, model.tau, model.learning_starts, model.train_freq.frequency, model.gradient_steps) \
        == (64, 0.001, 100, 8, 8)
    params = model.policy.actor_state.params["params"]
    assert [params[f"Dense_{i}"]["kernel"].shape for i in range(3)] == [(3, 400), (400, 300), (300, 1)]
    # input BN + one per hidden layer, not affine (the reference trains no scale/shift)
    assert sorted(model.policy.actor_state.batch_stats) == ["BatchNorm_0", "BatchNorm_1", "BatchNorm_2"]
    assert not any(k.startswith("BatchNorm") for k in params)
    qf = model.policy.qf_state.params["params"]
    assert [qf[f"Dense_{i}"]["kernel"].shape for i in range(3)] == [(4, 400), (400, 300), (300, 1)]
    # last layers U(-3e-3, 3e-3); hidden U(+-1/sqrt(fan_in))
    assert np.abs(np.asarray(params["Dense_2"]["kernel"])).max() <= 3e-3
    assert 0.9 / np.sqrt(400) < np.abs(np.asarray(params["Dense_1"]["kernel"])).max() <= 1 / np.sqrt(400)
    # the targets start as copies
    assert _same(model.policy.actor_state.params, model.policy.actor_state.target_params)
    assert _same(model.policy.qf_state.params, model.policy.qf_state.target_params)


def test_critic_l2_applies_to_the_critic_only():
    pol = _make().policy
    zero = lambda tree: jax.tree_util.tree_map(jnp.zeros_like, tree)  # noqa: E731
    # A zero loss gradient: only weight decay can move anything.
    qf = pol.qf_state.apply_gradients(grads=zero(pol.qf_state.params))
    actor = pol.actor_state.apply_gradients(grads=zero(pol.actor_state.params))
    norm = lambda tree: float(np.sqrt(sum((x.astype(np.float64) ** 2).sum() for x in _leaves(tree))))  # noqa: E731
    assert norm(qf.params) < norm(pol.qf_state.params) - 1e-3
    assert _same(actor.params, pol.actor_state.params)


def test_critic_l2_equals_the_reference_loss():
    """Adam with coupled L2 0.01 == plain Adam on mse + 0.01 * tf.nn.l2_loss(v) (sum(v**2)/2) over all critic
    variables, biases included; 0.02 would differ."""
    pol = _make().policy
    b = _batch(64)
    y = jnp.asarray(b.rewards[:, None])

    def mse(params):
        return jnp.mean((pol.qf_state.apply_fn(params, b.observations, b.actions) - y) ** 2)

    def reference(coef: float):
        params, opt = pol.qf_state.params, optax.adam(1e-3)
        state = opt.init(params)
        for _ in range(3):
            loss = lambda p: mse(p) + coef * sum((v ** 2).sum() / 2 for v in jax.tree_util.tree_leaves(p))  # noqa: E731
            updates, state = opt.update(jax.grad(loss)(params), state, params)
            params = optax.apply_updates(params, updates)
        return params

    qf = pol.qf_state
    for _ in range(3):
        qf = qf.apply_gradients(grads=jax.grad(mse)(qf.params))
    for got, same, doubled in zip(_leaves(qf.params), _leaves(reference(0.01)), _leaves(reference(0.02))):
        np.testing.assert_allclose(got, same, rtol=1e-5, atol=1e-7)
    assert not all(np.allclose(g, d, rtol=1e-5, atol=1e-7) for g, d in zip(_leaves(qf.params), _leaves(reference(0.02))))


def test_updates_use_batch_statistics_once_and_acting_the_running_ones(trained):
    pol = trained.policy
    state = pol.actor_state
    b = _batch(64, seed=3)
    variables = {**state.params, "batch_stats": state.batch_stats}
    running = np.asarray(pol.actor.apply(variables, b.observations, train=False))
    batch_mode, _ = pol.actor.apply(variables, b.observations, train=True, mutable=["batch_stats"])
    # acting: predict (and select_action) is inference mode, and leaves the statistics alone
    acted, _ = trained.predict(b.observations, deterministic=True)
    np.testing.assert_array_equal(np.asarray(PaperJaxPolicy.select_action(state, b.observations)), running)
    np.testing.assert_array_equal(acted, pol.unscale_action(np.clip(running, -1, 1)))  # to Pendulum's +-2
    assert not np.allclose(running, np.asarray(batch_mode), atol=1e-3)
    assert _same(pol.actor_state.batch_stats, state.batch_stats)

    # one update: the input BN's running mean and (biased) variance move once, by the batch's
    for target_bn_batch_stats in (False, True):
        _, moved, _ = paper_updates(0.001, 1, target_bn_batch_stats, b, pol.qf_state, state)
        old = state.batch_stats["BatchNorm_0"]
        new = moved.batch_stats["BatchNorm_0"]
        np.testing.assert_allclose(new["mean"], 0.9 * np.asarray(old["mean"]) + 0.1 * b.observations.mean(0), rtol=1e-6)
        np.testing.assert_allclose(new["var"], 0.9 * np.asarray(old["var"]) + 0.1 * b.observations.var(0), rtol=1e-6)
    # two fused updates on two halves == two single updates one after the other
    qf1, a1, _ = paper_updates(0.001, 1, False, ReplayBufferSamplesNp(*(x[:32] for x in b)), pol.qf_state, state)
    qf1, a1, _ = paper_updates(0.001, 1, False, ReplayBufferSamplesNp(*(x[32:] for x in b)), qf1, a1)
    qf2, a2, _ = paper_updates(0.001, 2, False, b, pol.qf_state, state)
    for x, y in zip(_leaves((qf1, a1)), _leaves((qf2, a2))):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)


def test_training_moves_the_running_statistics(trained):
    stats = trained.policy.actor_state.batch_stats["BatchNorm_0"]
    assert trained._n_updates > 0
    assert not np.allclose(stats["mean"], 0) and not np.allclose(stats["var"], 1)


def test_save_load_and_resume_bit_for_bit(trained, tmp_path):
    trained.save(tmp_path / "model.zip")
    trained.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = agents.load_model("ddpg", "sbx", tmp_path / "model.zip", "paper", env=gym.make("Pendulum-v1"))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert type(loaded) is PaperJaxDDPG
    for a, b in ((trained.policy.actor_state, loaded.policy.actor_state),
                 (trained.policy.qf_state, loaded.policy.qf_state)):
        # params, targets, batch-norm statistics, Adam's moments and step count
        assert _same(a.params, b.params) and _same(a.target_params, b.target_params)
        assert _same(a.opt_state, b.opt_state) and int(a.step) == int(b.step) > 0
    assert _same(trained.policy.actor_state.batch_stats, loaded.policy.actor_state.batch_stats)
    # the same next updates from the same batches
    for model in (trained, loaded):
        np.random.seed(11)  # SB3's buffer samples with numpy's global generator
        model.train(gradient_steps=8, batch_size=64)
    assert _same(trained.policy.actor_state, loaded.policy.actor_state)
    assert _same(trained.policy.qf_state, loaded.policy.qf_state)


def test_seeded_run_repeats_bit_for_bit():
    # one after the other: SB3 seeds numpy's global generator when it builds a model
    a = _make(seed=5)
    a.learn(300)
    b = _make(seed=5)
    b.learn(300)
    assert _same(a.policy.actor_state, b.policy.actor_state) and _same(a.policy.qf_state, b.policy.qf_state)
    c = _make(seed=6)
    assert not _same(c.policy.actor_state.params, _make(seed=5).policy.actor_state.params)


def test_one_update_equals_sb3_paper_policy():
    """From the same weights and batch, one PaperJaxDDPG update lands where SB3's DDPG with
    PaperDDPGPolicy does (float32 rounding apart); only BN's running variance differs, by
    design: torch keeps the unbiased batch variance, TF and flax the biased one."""
    env = gym.make("Pendulum-v1")
    sb3 = DDPG(PaperDDPGPolicy, env, learning_rate=1e-3, batch_size=64, tau=0.001, learning_starts=0,
               policy_kwargs={**paper_policy_kwargs(), "net_arch": [32, 32]}, seed=0, device="cpu")
    sb3.set_logger(agents.quiet_logger())
    jx = _make()
    pol = jx.policy
    lin = lambda m: {"kernel": jnp.asarray(m.weight.detach().numpy().T), "bias": jnp.asarray(m.bias.detach().numpy())}  # noqa: E731
    linears = lambda net: [m for m in net.modules() if isinstance(m, torch.nn.Linear)]  # noqa: E731
    bns = [m for m in sb3.actor.mu if isinstance(m, torch.nn.BatchNorm1d)]
    actor = {"params": {f"Dense_{i}": lin(m) for i, m in enumerate(linears(sb3.actor.mu))}}
    actor_t = {"params": {f"Dense_{i}": lin(m) for i, m in enumerate(linears(sb3.actor_target.mu))}}
    critic = {"params": {f"Dense_{i}": lin(m) for i, m in enumerate(linears(sb3.critic.q_networks[0]))}}
    critic_t = {"params": {f"Dense_{i}": lin(m) for i, m in enumerate(linears(sb3.critic_target.q_networks[0]))}}
    stats = {f"BatchNorm_{j}": {"mean": jnp.asarray(m.running_mean.numpy()), "var": jnp.asarray(m.running_var.numpy())}
             for j, m in enumerate(bns)}
    actor_state = pol.actor_state.replace(params=actor, target_params=actor_t, batch_stats=stats,
                                          opt_state=pol.actor_state.tx.init(actor))
    qf_state = pol.qf_state.replace(params=critic, target_params=critic_t, opt_state=pol.qf_state.tx.init(critic))

    b = _batch(64, seed=4)
    samples = ReplayBufferSamples(*(torch.as_tensor(x) for x in (b.observations, b.actions, b.next_observations,
                                                                    b.dones[:, None], b.rewards[:, None])))
    sb3.replay_buffer.sample = lambda *a, **k: samples  # the same batch for SB3's own train()
    sb3.train(gradient_steps=1, batch_size=64)
    qf_state, actor_state, _ = paper_updates(0.001, 1, False, b, qf_state, actor_state)

    for got, want in [(actor_state.params, linears(sb3.actor.mu)), (actor_state.target_params, linears(sb3.actor_target.mu)),
                      (qf_state.params, linears(sb3.critic.q_networks[0])),
                      (qf_state.target_params, linears(sb3.critic_target.q_networks[0]))]:
        for i, m in enumerate(want):
            np.testing.assert_allclose(got["params"][f"Dense_{i}"]["kernel"], m.weight.detach().numpy().T, atol=2e-6)
            np.testing.assert_allclose(got["params"][f"Dense_{i}"]["bias"], m.bias.detach().numpy(), atol=2e-6)
    n = 64
    for j, m in enumerate(bns):
        new = actor_state.batch_stats[f"BatchNorm_{j}"]
        np.testing.assert_allclose(new["mean"], m.running_mean.numpy(), rtol=1e-5, atol=1e-6)
        # torch: 0.9 old + 0.1 unbiased; flax: 0.9 old + 0.1 biased = torch's less 0.1 * var_batch / (n - 1)
        old_var = np.asarray(stats[f"BatchNorm_{j}"]["var"])
        batch_var_unbiased = (m.running_var.numpy() - 0.9 * old_var) / 0.1
        np.testing.assert_allclose(new["var"], 0.9 * old_var + 0.1 * batch_var_unbiased * (n - 1) / n, rtol=1e-4, atol=1e-6)


def test_cli_killed_paper_jax_run_resumes_with_its_statistics(tmp_path):
    """The real CLI: a paper-jax run killed after a checkpoint resumes from that checkpoint (its
    optimiser and batch-norm state: test_save_load_and_resume_bit_for_bit), finishes without a
    gap, and exports its running statistics."""
    import json

    from biped_bench.agents.policy import POLICY_NPZ
    from tests.conftest import assert_gap_free, run_cli, train_and_kill
    from tests.test_train import only_run, read

    out = tmp_path / "runs"
    args = ["--backend", "mujoco", "--preset", "paper-jax", "--steps", "640", "--seed", "3", "--out", str(out),
            "--set", "learning_starts=100", "--set", "net_arch=[32,32]", "--eval-every", "320",
            "--eval-episodes", "1", "--checkpoint-every", "160", "--no-progress"]
    train_and_kill(args, out, after_steps=320)
    run = only_run(out)
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    saved = agents.load_model("ddpg", "sbx", run / "checkpoints" / latest["checkpoint"] / "model.zip", "paper")
    assert saved._n_updates > 0
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert json.loads((run / "status.json").read_text())["timesteps"] == 640
    assert_gap_free(read(run / "progress.csv"), 640)
    final = agents.load_model("ddpg", "sbx", run / "model.zip", "paper")
    # the optimiser state went on from the checkpoint's: Adam has counted every update of the run
    assert final._n_updates > saved._n_updates > 0
    assert int(final.policy.actor_state.step) == int(final.policy.qf_state.step) == final._n_updates
    stats = final.policy.actor_state.batch_stats
    with np.load(run / POLICY_NPZ, allow_pickle=False) as npz:
        policy = json.loads((run / "policy.json").read_text())
        exported = [(npz[x["running_mean"]], npz[x["running_var"]]) for x in policy["layers"] if x["type"] == "batch_norm"]
    for (mean, var), key in zip(exported, sorted(stats), strict=True):
        assert np.array_equal(mean, np.asarray(stats[key]["mean"])) and np.array_equal(var, np.asarray(stats[key]["var"]))
