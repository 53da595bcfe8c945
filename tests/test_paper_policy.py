"""PaperDDPGPolicy on real SB3 DDPG and Pendulum-v1: structure, training, acting, save/load, L2."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import DDPG
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

from biped_bench.agents.paper_policy import BatchNormActor, PaperDDPGPolicy, paper_policy_kwargs

torch.set_num_threads(1)  # two shared cores on the test machine


def _bns(module: nn.Module) -> list[nn.BatchNorm1d]:
    return [m for m in module.modules() if isinstance(m, nn.BatchNorm1d)]


def _make(net_arch: list[int] | None = None, seed: int = 0, **policy_kwargs) -> DDPG:
    kwargs = {**paper_policy_kwargs(), **policy_kwargs}
    if net_arch is not None:
        kwargs["net_arch"] = net_arch
    return DDPG(PaperDDPGPolicy, gym.make("Pendulum-v1"), learning_starts=100, batch_size=64, tau=0.001,
                policy_kwargs=kwargs, seed=seed, device="cpu")


class _ModeSpy(BaseCallback):
    """Records the actor's training flag at every environment step of ``learn``."""

    def __init__(self) -> None:
        super().__init__()
        self.modes: list[bool] = []

    def _on_step(self) -> bool:
        self.modes.append(self.model.actor.training or any(b.training for b in _bns(self.model.actor)))
        return True


@pytest.fixture(scope="module")
def trained() -> tuple[DDPG, _ModeSpy]:
    model = _make(net_arch=[32, 32])
    spy = _ModeSpy()
    model.learn(600, callback=spy)
    return model, spy


def _obs(n: int, seed: int = 1) -> np.ndarray:
    """``n`` Pendulum observations drawn from its observation space (a fixed seed)."""
    space = gym.make("Pendulum-v1").observation_space
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


def test_structure_and_optimizers():
    model = _make()  # the paper's 400-300
    pol = model.policy
    assert isinstance(pol.actor, BatchNormActor) and isinstance(pol.actor_target, BatchNormActor)
    # input BN + one per hidden layer; the output layer has none
    assert len(_bns(pol.actor)) == 3 and len(_bns(pol.actor_target)) == 3
    assert [b.num_features for b in _bns(pol.actor)] == [3, 400, 300]
    assert all(b.momentum == 0.1 and b.eps == 1e-5 and not b.affine for b in _bns(pol.actor))
    assert len(_bns(pol.critic)) == 0 and len(_bns(pol.critic_target)) == 0
    assert len(pol.critic.q_networks) == 1
    assert all(g["weight_decay"] == 0.01 for g in pol.critic.optimizer.param_groups)
    assert all(g["weight_decay"] == 0 for g in pol.actor.optimizer.param_groups)
    assert all(g["lr"] == 1e-3 for g in pol.critic.optimizer.param_groups + pol.actor.optimizer.param_groups)
    # the critic optimizer holds exactly the critic's parameters
    opt_ids = {id(p) for g in pol.critic.optimizer.param_groups for p in g["params"]}
    assert opt_ids == {id(p) for p in pol.critic.parameters()}
    # last layers U(-3e-3, 3e-3), hidden layers torch's default (much wider)
    a_lin = [m for m in pol.actor.mu if isinstance(m, nn.Linear)]
    c_lin = [m for m in pol.critic.q_networks[0] if isinstance(m, nn.Linear)]
    for last in (a_lin[-1], c_lin[-1]):
        assert last.weight.abs().max() <= 3e-3 and last.bias.abs().max() <= 3e-3
    assert a_lin[0].weight.abs().max() > 0.1 and c_lin[0].weight.abs().max() > 0.1
    # BN buffers are where SB3 TD3 looks for them
    assert len(model.actor_batch_norm_stats) == 6 and len(model.actor_batch_norm_stats_target) == 6
    assert model.critic_batch_norm_stats == []
    # option: no input BN
    assert len(_bns(_make(net_arch=[32, 32], bn_input=False).actor)) == 2


def test_weight_decay_in_optimizer_kwargs_refused():
    with pytest.raises(ValueError, match="critic_l2"):
        _make(net_arch=[8], optimizer_kwargs={"weight_decay": 0.1})


def test_learn_updates_bn_stats_and_copies_them_to_target(trained):
    model, spy = trained
    actor_bns, target_bns = _bns(model.actor), _bns(model.actor_target)
    for bn in actor_bns:
        assert bn.running_mean.abs().max() > 1e-3  # moved away from the initial zeros
        assert (bn.running_var - 1).abs().max() > 1e-3  # and from the initial ones
    # SB3 TD3 (policy_delay=1 in DDPG): polyak(actor BN stats -> target, tau=1.0) after every
    # update, i.e. an exact copy, while weights are polyak-averaged with tau=0.001.
    for a, t in zip(actor_bns, target_bns, strict=True):
        assert torch.equal(a.running_mean, t.running_mean) and torch.equal(a.running_var, t.running_var)
    assert model._n_updates > 400
    # one train-mode actor forward per update (actor loss); the target actor ran in eval mode
    # only (its own counter never moved: SB3 does not copy num_batches_tracked)
    assert all(int(b.num_batches_tracked) == model._n_updates for b in actor_bns)
    assert all(int(b.num_batches_tracked) == 0 for b in target_bns)
    a_w, t_w = model.actor.mu[1].weight, model.actor_target.mu[1].weight
    assert not torch.equal(a_w, t_w)
    # target moved a little toward the actor, far from a copy
    assert (a_w - t_w).abs().max() > 1e-4
    # eval mode at every environment step of learn (the collector sets it before acting)
    assert len(spy.modes) == 600 and not any(spy.modes)


def test_target_bn_batch_stats_option():
    model = _make(net_arch=[16, 16], target_bn_batch_stats=True)
    model.learn(160)
    target_bns = _bns(model.actor_target)
    # the target actor now ran in train mode for every TD target
    assert model._n_updates > 0
    assert all(int(b.num_batches_tracked) == model._n_updates for b in target_bns)
    model.predict(_obs(1)[0])
    assert not model.actor_target.training and not any(b.training for b in target_bns)


def test_predict_is_deterministic_and_leaves_bn_stats(trained):
    model, _ = trained
    model.policy.set_training_mode(True)  # as train() leaves it; predict must switch to eval
    before = copy.deepcopy(model.policy.state_dict())
    obs = _obs(1)[0]
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = model.predict(obs, deterministic=True)
    assert a1.shape == (1,) and np.array_equal(a1, a2)
    assert not any(b.training for b in _bns(model.actor))
    after = model.policy.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_save_load_round_trip(trained, tmp_path):
    model, _ = trained
    obs = _obs(10, seed=2)
    expected, _ = model.predict(obs, deterministic=True)
    path = tmp_path / "paper_ddpg.zip"
    model.save(path)
    loaded = DDPG.load(path, device="cpu")
    assert isinstance(loaded.policy, PaperDDPGPolicy)
    got, _ = loaded.predict(obs, deterministic=True)
    assert expected.shape == (10, 1) and np.array_equal(expected, got)
    for a, b in zip(_bns(model.actor) + _bns(model.actor_target),
                    _bns(loaded.actor) + _bns(loaded.actor_target), strict=True):
        assert torch.equal(a.running_mean, b.running_mean) and torch.equal(a.running_var, b.running_var)
    assert all(g["weight_decay"] == 0.01 for g in loaded.critic.optimizer.param_groups)
    assert all(g["weight_decay"] == 0 for g in loaded.actor.optimizer.param_groups)
    # the loaded model still wires SB3's BN-stat copy to its own (new) buffers
    assert loaded.actor_batch_norm_stats[0].data_ptr() == _bns(loaded.actor)[0].running_mean.data_ptr()


def test_critic_l2_shrinks_critic_only():
    pol = _make(net_arch=[32, 32]).policy
    critic_before = [p.detach().clone() for p in pol.critic.parameters()]
    actor_before = [p.detach().clone() for p in pol.actor.parameters()]
    # A zero loss: gradients exist and are all zero, so only weight decay can move anything.
    for net in (pol.critic, pol.actor):
        net.optimizer.zero_grad()
        (sum(p.sum() for p in net.parameters()) * 0.0).backward()
        net.optimizer.step()
    norm = lambda ps: torch.sqrt(sum((p ** 2).sum() for p in ps))  # noqa: E731
    assert norm(list(pol.critic.parameters())) < norm(critic_before) - 1e-3
    assert all(torch.equal(a, b) for a, b in zip(pol.actor.parameters(), actor_before, strict=True))


def test_critic_l2_equals_reference_tf_loss():
    """Adam(weight_decay=0.01) == Adam on loss + 0.01 * tf.nn.l2_loss(v) (= sum(v**2)/2) over all critic vars."""
    pol = _make(net_arch=[32, 32]).policy
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(64, 3, generator=gen)
    act = torch.rand(64, 1, generator=gen) * 2 - 1
    y = torch.randn(64, 1, generator=gen)

    def reference(coef: float) -> list[torch.Tensor]:
        """Three Adam steps without weight decay on mse + coef * sum(v**2) / 2, from pol's start."""
        ref = copy.deepcopy(pol.critic)
        opt = torch.optim.Adam(ref.parameters(), lr=1e-3)
        for _ in range(3):
            loss = nn.functional.mse_loss(ref(obs, act)[0], y) + coef * sum((v ** 2).sum() / 2 for v in ref.parameters())
            opt.zero_grad()
            loss.backward()
            opt.step()
        return [p.detach() for p in ref.parameters()]

    same, doubled = reference(0.01), reference(0.02)  # computed before pol's critic moves
    for _ in range(3):
        loss = nn.functional.mse_loss(pol.critic(obs, act)[0], y)
        pol.critic.optimizer.zero_grad()
        loss.backward()
        pol.critic.optimizer.step()
    got = [p.detach() for p in pol.critic.parameters()]
    for p, q in zip(got, same, strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    # the test can tell: the TF loss without the /2 (gradient 0.02 w) lands elsewhere
    assert max((p - q).abs().max().item() for p, q in zip(got, doubled, strict=True)) > 1e-5
