"""The paper's DDPG on JAX: SBX's DDPG with a batch-normalised actor and critic-only L2.

The same networks and rules as :mod:`biped_bench.agents.paper_policy` (SB3, torch), written
as flax modules on SBX's extension points (its ``DDPG``, ``BaseJaxPolicy`` and the
``batch_stats`` train state its CrossQ uses), so that the updates are compiled and fused:
``train_freq=8, gradient_steps=8`` still makes one update per environment step, but runs the
8 in one XLA call. Use it through the preset ``ddpg/paper-jax``; :class:`PaperJaxDDPG` lists
what matches the reference code (navuboy/ddpg_biped, TensorFlow 1) and what differs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, ClassVar

import flax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule

from sbx.common.policies import BaseJaxPolicy, Flatten
from sbx.common.type_aliases import ReplayBufferSamplesNp, RLTrainState
from sbx.ddpg import DDPG

from biped_bench.agents.paper_policy import PAPER_BN_EPS, PAPER_CRITIC_L2, PAPER_FINAL_INIT

__all__ = ["PaperActor", "PaperCritic", "PaperJaxPolicy", "PaperJaxDDPG", "BatchNormRLTrainState",
           "PAPER_BN_DECAY"]

# actor_network_bn.py: batch_norm(decay=0.9). flax's momentum is TF's decay (the weight of the
# old running value), i.e. 1 - torch's momentum (0.1 in paper_policy).
PAPER_BN_DECAY = 0.9


class BatchNormRLTrainState(RLTrainState):  # type: ignore[misc]
    """SBX's train state (params, target params, optimiser) plus batch-norm running statistics."""

    batch_stats: flax.core.FrozenDict  # type: ignore[misc]


def _uniform(bound: float) -> Callable[..., jax.Array]:
    """An initializer drawing from U(-bound, bound)."""
    def init(key: jax.Array, shape: Sequence[int], dtype: Any = jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -bound, bound)
    return init


def _dense(width: int, fan_in: int, bound: float | None = None) -> nn.Dense:
    """A Dense layer with weight and bias from U(+-1/sqrt(fan_in)) (torch's nn.Linear default
    and the reference's ``variable(shape, f)``), or U(+-bound) where ``bound`` is given."""
    b = float(bound) if bound is not None else 1.0 / float(np.sqrt(fan_in))
    return nn.Dense(width, kernel_init=_uniform(b), bias_init=_uniform(b))


class PaperActor(nn.Module):
    """[BN] -> (Dense -> BN -> activation) per hidden layer -> Dense -> tanh.

    ``train=True``: BN normalises with the batch's mean and (biased) variance and moves the
    running statistics (``mutable=["batch_stats"]``); ``train=False``: the running ones.
    """

    net_arch: Sequence[int]
    action_dim: int
    activation_fn: Callable[[jnp.ndarray], jnp.ndarray] = nn.relu
    bn_input: bool = True
    bn_affine: bool = False
    bn_decay: float = PAPER_BN_DECAY
    bn_eps: float = PAPER_BN_EPS
    final_init: float | None = PAPER_FINAL_INIT

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        def bn(y: jnp.ndarray) -> jnp.ndarray:
            # Exact variance (not E[x^2] - E[x]^2), as TF's tf.nn.moments computes it.
            return nn.BatchNorm(use_running_average=not train, momentum=self.bn_decay, epsilon=self.bn_eps,
                                use_bias=self.bn_affine, use_scale=self.bn_affine, use_fast_variance=False)(y)

        x = Flatten()(x)
        if self.bn_input:
            x = bn(x)
        for width in self.net_arch:
            # The bias stays before BN, as in the reference (b1, b2): BN cancels it in training.
            x = self.activation_fn(bn(_dense(width, x.shape[-1])(x)))
        x = _dense(self.action_dim, x.shape[-1], self.final_init)(x)
        return nn.tanh(x)


class PaperCritic(nn.Module):
    """Q(s, a): [obs, action] -> (Dense -> activation) per hidden layer -> Dense(1); shape (batch, 1)."""

    net_arch: Sequence[int]
    activation_fn: Callable[[jnp.ndarray], jnp.ndarray] = nn.relu
    final_init: float | None = PAPER_FINAL_INIT

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        x = jnp.concatenate([Flatten()(obs), action], axis=-1)
        for width in self.net_arch:
            x = self.activation_fn(_dense(width, x.shape[-1])(x))
        return _dense(1, x.shape[-1], self.final_init)(x)


class PaperJaxPolicy(BaseJaxPolicy):
    """The paper's actor and critic for :class:`PaperJaxDDPG` (keyword arguments as
    :class:`~biped_bench.agents.paper_policy.PaperDDPGPolicy`, with flax's ``bn_decay`` =
    1 - torch's ``bn_momentum``).

    :param critic_l2: coupled L2 on every critic parameter, biases included: ``critic_l2 * w``
        added to the gradient before Adam (torch Adam's ``weight_decay``; the reference's
        ``0.01 * tf.nn.l2_loss``). The actor gets none.
    :param target_bn_batch_stats: the target actor normalises next observations with their own
        batch statistics (the reference); ``False`` (SB3's rule, the default): with the actor's
        running statistics.
    """

    action_space: spaces.Box  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: Callable[[jnp.ndarray], jnp.ndarray] = nn.relu,
        critic_l2: float = PAPER_CRITIC_L2,
        bn_input: bool = True,
        bn_affine: bool = False,
        bn_decay: float = PAPER_BN_DECAY,
        bn_eps: float = PAPER_BN_EPS,
        final_init: float | None = PAPER_FINAL_INIT,
        target_bn_batch_stats: bool = False,
        n_critics: int = 1,
        use_sde: bool = False,
        optimizer_class: Callable[..., optax.GradientTransformation] = optax.adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        features_extractor_class: Any = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        share_features_extractor: bool = False,
    ):
        if n_critics != 1:
            raise ValueError(f"the paper's DDPG has one critic, not n_critics={n_critics}")
        if "weight_decay" in (optimizer_kwargs or {}):
            raise ValueError("PaperJaxPolicy: set the critic's L2 with critic_l2; the actor gets none")
        super().__init__(observation_space, action_space, features_extractor_class, features_extractor_kwargs,
                         optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs, squash_output=True)
        self.net_arch = list(net_arch or [400, 300])
        self.activation_fn = activation_fn
        self.critic_l2 = float(critic_l2)
        self.bn_input, self.bn_affine = bn_input, bn_affine
        self.bn_decay, self.bn_eps = float(bn_decay), float(bn_eps)
        self.final_init = final_init
        self.target_bn_batch_stats = bool(target_bn_batch_stats)
        self.n_critics = 1

    def build(self, key: jax.Array, lr_schedule: Schedule, qf_learning_rate: float) -> jax.Array:
        """Make the networks and their train states from ``key``; returns the key left over."""
        key, actor_key, qf_key = jax.random.split(key, 3)
        obs = jnp.array([self.observation_space.sample()])
        action = jnp.array([self.action_space.sample()])
        self.actor = PaperActor(net_arch=self.net_arch, action_dim=int(np.prod(self.action_space.shape)),
                                activation_fn=self.activation_fn, bn_input=self.bn_input, bn_affine=self.bn_affine,
                                bn_decay=self.bn_decay, bn_eps=self.bn_eps, final_init=self.final_init)
        variables = self.actor.init(actor_key, obs)
        params = {"params": variables["params"]}
        self.actor_state = BatchNormRLTrainState.create(
            apply_fn=self.actor.apply, params=params, target_params=params, batch_stats=variables["batch_stats"],
            tx=self.optimizer_class(learning_rate=lr_schedule(1), **self.optimizer_kwargs))  # type: ignore[call-arg]
        self.qf = PaperCritic(net_arch=self.net_arch, activation_fn=self.activation_fn, final_init=self.final_init)
        qf_params = self.qf.init(qf_key, obs, action)
        self.qf_state = RLTrainState.create(
            apply_fn=self.qf.apply, params=qf_params, target_params=qf_params,
            tx=optax.chain(optax.add_decayed_weights(self.critic_l2),
                           self.optimizer_class(learning_rate=qf_learning_rate, **self.optimizer_kwargs)))  # type: ignore[call-arg]
        return key

    def forward(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        return self._predict(obs, deterministic=deterministic)

    @staticmethod
    @jax.jit
    def select_action(actor_state: BatchNormRLTrainState, observations: jax.Array) -> jax.Array:
        """The actor in inference mode: BN with the running statistics."""
        return actor_state.apply_fn({**actor_state.params, "batch_stats": actor_state.batch_stats},
                                    observations, train=False)

    def _predict(self, observation: np.ndarray, deterministic: bool = True) -> np.ndarray:  # type: ignore[override]
        return PaperJaxPolicy.select_action(self.actor_state, observation)


class PaperJaxDDPG(DDPG):
    """SBX's DDPG trained with :class:`PaperJaxPolicy`: the paper's DDPG, compiled.

    One update, as SB3's DDPG with :class:`~biped_bench.agents.paper_policy.PaperDDPGPolicy`
    does it, in this order: the critic on ``(r + gamma (1 - done) Q'(s', mu'(s')) - Q(s, a))^2``
    (mean over the batch, plus the critic's L2), the target actor in inference mode; then the
    actor on ``-mean Q(s, mu(s))`` with ``mu`` in training mode (batch statistics, which move
    the running ones once per update); then Polyak averaging of both targets with ``tau``.
    ``gradient_steps`` updates run in one compiled ``fori_loop`` on as many batches.

    Versus the reference code (navuboy/ddpg_biped), beyond what ``PaperDDPGPolicy`` lists
    (critic input, target actor BN, running statistics moved once per update, not twice):
      - BN's running variance is the biased batch variance, as TF's (torch keeps the unbiased
        one, so the SB3 preset's running variance is larger by n/(n-1), 64/63).
      - Updates are fused ``train_freq`` at a time (the preset: 8): an update may use a batch
        drawn up to 7 environment steps before its time, from a buffer of up to a million.
      - Random numbers: JAX's generator for the initial weights, numpy's (SB3's buffer) for
        the batches, so a seed gives other weights than SB3's or TF's.
    """

    policy_aliases: ClassVar[dict[str, type[BaseJaxPolicy]]] = {"MlpPolicy": PaperJaxPolicy}  # type: ignore[assignment]
    policy: PaperJaxPolicy

    def train(self, gradient_steps: int, batch_size: int) -> None:
        assert self.replay_buffer is not None
        data = self.replay_buffer.sample(batch_size * gradient_steps, env=self._vec_normalize_env)
        discounts = (np.full((batch_size * gradient_steps,), self.gamma, dtype=np.float32) if data.discounts is None
                     else data.discounts.numpy().flatten())
        batch = ReplayBufferSamplesNp(data.observations.numpy(), data.actions.numpy(), data.next_observations.numpy(),
                                      data.dones.numpy().flatten(), data.rewards.numpy().flatten(), discounts)
        self.policy.qf_state, self.policy.actor_state, (actor_loss, qf_loss) = paper_updates(
            self.tau, gradient_steps, self.policy.target_bn_batch_stats, batch,
            self.policy.qf_state, self.policy.actor_state)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/actor_loss", actor_loss.item())
        self.logger.record("train/critic_loss", qf_loss.item())


def _actor_apply(state: BatchNormRLTrainState, params: Any, obs: jax.Array, train: bool):
    """The actor with ``params``; in training mode also the moved running statistics."""
    variables = {**params, "batch_stats": state.batch_stats}
    if not train:
        return state.apply_fn(variables, obs, train=False), state.batch_stats
    action, moved = state.apply_fn(variables, obs, train=True, mutable=["batch_stats"])
    return action, moved["batch_stats"]


def one_update(tau: float, target_bn_batch_stats: bool, batch: ReplayBufferSamplesNp,
               qf_state: RLTrainState, actor_state: BatchNormRLTrainState):
    """One DDPG update on one batch (see :class:`PaperJaxDDPG`); returns the new states and
    the two losses (actor, critic)."""
    obs, actions, next_obs, dones, rewards, discounts = batch
    next_actions, _ = _actor_apply(actor_state, actor_state.target_params, next_obs, target_bn_batch_stats)
    next_q = qf_state.apply_fn(qf_state.target_params, next_obs, next_actions)
    target_q = jax.lax.stop_gradient(rewards[:, None] + (1.0 - dones[:, None]) * discounts[:, None] * next_q)

    def critic_loss(params: Any) -> jax.Array:
        return jnp.mean((qf_state.apply_fn(params, obs, actions) - target_q) ** 2)

    qf_loss, grads = jax.value_and_grad(critic_loss)(qf_state.params)
    qf_state = qf_state.apply_gradients(grads=grads)

    def actor_loss(params: Any) -> tuple[jax.Array, Any]:
        action, stats = _actor_apply(actor_state, params, obs, True)
        return -jnp.mean(qf_state.apply_fn(qf_state.params, obs, action)), stats

    (pi_loss, stats), grads = jax.value_and_grad(actor_loss, has_aux=True)(actor_state.params)
    actor_state = actor_state.apply_gradients(grads=grads).replace(batch_stats=stats)
    qf_state = qf_state.replace(target_params=optax.incremental_update(qf_state.params, qf_state.target_params, tau))
    actor_state = actor_state.replace(
        target_params=optax.incremental_update(actor_state.params, actor_state.target_params, tau))
    return qf_state, actor_state, (pi_loss, qf_loss)


@partial(jax.jit, static_argnames=["gradient_steps", "target_bn_batch_stats"])
def paper_updates(tau: float, gradient_steps: int, target_bn_batch_stats: bool, data: ReplayBufferSamplesNp,
                  qf_state: RLTrainState, actor_state: BatchNormRLTrainState):
    """``gradient_steps`` updates in one compiled loop, update ``i`` on rows
    ``[i * batch, (i + 1) * batch)`` of ``data``; returns the states and the last losses."""
    batch_size = data.observations.shape[0] // gradient_steps

    def body(i: int, carry: tuple) -> tuple:
        qf, actor, _ = carry
        batch = ReplayBufferSamplesNp(*(jax.lax.dynamic_slice_in_dim(x, i * batch_size, batch_size) for x in data))
        return one_update(tau, target_bn_batch_stats, batch, qf, actor)

    zero = (jnp.array(0.0), jnp.array(0.0))
    return jax.lax.fori_loop(0, gradient_steps, body, (qf_state, actor_state, zero))
