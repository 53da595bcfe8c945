"""The paper's DDPG networks as a stable-baselines3 policy: batch-normalised actor, critic-only L2.

Kumar, Paul & Omkar (2018), "Bipedal Walking Robot using Deep Deterministic Policy Gradient",
code ``navuboy/ddpg_biped`` (``walker_controller/src/ddpg2/actor_network_bn.py`` and
``critic_network.py``, TensorFlow 1). SB3's DDPG is kept as it is; only the policy changes:

    DDPG(PaperDDPGPolicy, env, policy_kwargs=paper_policy_kwargs(), tau=0.001, batch_size=64, ...)

The algorithm-level settings (tau, batch size, noise, learning starts) live in the presets
(``presets.json``), not here. See :class:`PaperDDPGPolicy` for what matches the reference
code and what does not.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

__all__ = ["BatchNormActor", "PaperDDPGPolicy", "paper_policy_kwargs"]

# Reference values (navuboy/ddpg_biped).
PAPER_CRITIC_L2 = 0.01  # critic_network.py: L2 = 0.01, cost += L2 * tf.nn.l2_loss(var) for every var
PAPER_BN_MOMENTUM = 0.1  # actor_network_bn.py: batch_norm(decay=0.9) -> torch momentum = 1 - 0.9
PAPER_BN_EPS = 1e-5  # actor_network_bn.py: batch_norm(epsilon=1e-5), also torch's default
PAPER_FINAL_INIT = 3e-3  # W3, b3 ~ U(-3e-3, 3e-3) in both actor and critic


def _init_final_layer(layer: nn.Linear, bound: float | None) -> None:
    """Re-draw a last layer's weight and bias from U(-bound, bound) (no-op for ``None``)."""
    if bound is None:
        return
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)


class BatchNormActor(Actor):
    """TD3/DDPG actor whose ``mu`` is [BN] -> (Linear -> BN -> act) per hidden layer -> Linear -> Tanh.

    Same constructor as SB3's :class:`~stable_baselines3.td3.policies.Actor`, plus:

    :param bn_input: batch-normalise the features (the observation) before the first layer.
    :param bn_affine: learn BN's scale and shift. ``False`` (the reference) keeps them at 1 and 0:
        in ``actor_network_bn.py`` gamma/beta exist but are not in the list the optimizer updates.
    :param bn_momentum: torch BatchNorm momentum (weight of the new batch in the running stats).
    :param bn_eps: BatchNorm epsilon added to the variance.
    :param final_init: last Linear's weight and bias drawn from U(-final_init, final_init);
        ``None`` keeps torch's default (U(+-1/sqrt(fan_in))).

    BN normalises each hidden layer's pre-activation. In train mode it uses the batch's
    statistics and updates ``running_mean``/``running_var``; in eval mode (SB3 puts the policy
    there for every rollout step and ``predict``) it uses the running statistics, so a batch of
    one observation works.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        bn_input: bool = True,
        bn_affine: bool = False,
        bn_momentum: float = PAPER_BN_MOMENTUM,
        bn_eps: float = PAPER_BN_EPS,
        final_init: float | None = PAPER_FINAL_INIT,
    ):
        super().__init__(observation_space, action_space, net_arch, features_extractor, features_dim,
                         activation_fn=activation_fn, normalize_images=normalize_images)
        self.bn_input = bn_input
        self.bn_affine = bn_affine
        self.bn_momentum = bn_momentum
        self.bn_eps = bn_eps
        self.final_init = final_init

        def bn(n: int) -> nn.BatchNorm1d:
            return nn.BatchNorm1d(n, eps=bn_eps, momentum=bn_momentum, affine=bn_affine)

        layers: list[nn.Module] = [bn(features_dim)] if bn_input else []
        last = features_dim
        for width in net_arch:
            # The Linear keeps its bias, as the reference does (b1, b2 before BN): in train mode
            # BN cancels it, in eval mode the running mean has absorbed it; kept for equivalence.
            layers += [nn.Linear(last, width), bn(width), activation_fn()]
            last = width
        out = nn.Linear(last, get_action_dim(self.action_space))
        _init_final_layer(out, final_init)
        layers += [out, nn.Tanh()]
        # Replaces the plain MLP that Actor.__init__ built (its parameters are dropped with it).
        self.mu = nn.Sequential(*layers)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(bn_input=self.bn_input, bn_affine=self.bn_affine, bn_momentum=self.bn_momentum,
                    bn_eps=self.bn_eps, final_init=self.final_init)
        return data


class PaperDDPGPolicy(TD3Policy):
    """TD3Policy with a :class:`BatchNormActor` and L2 weight decay on the critic only.

    For SB3's ``DDPG`` (one critic, ``policy_delay=1``, no target smoothing). Keyword arguments
    beyond :class:`~stable_baselines3.td3.policies.TD3Policy`'s (defaults are the reference's):

    :param critic_l2: the critic optimizer's ``weight_decay`` (dimensionless: ``critic_l2 * w``
        is added to the gradient of every critic parameter ``w``, biases included).
    :param bn_input: batch-normalise the observation at the actor's input.
    :param bn_affine: learn the actor BN's scale/shift (reference: no, fixed at 1 and 0).
    :param bn_momentum: actor BN momentum, torch convention (reference decay 0.9 -> 0.1).
    :param final_init: U(-final_init, final_init) for the last layer of actor and critic.
    :param target_bn_batch_stats: run the target actor in train mode during SB3's ``train()``,
        so the TD target normalises next observations with their own batch statistics (as the
        reference does). ``False`` (SB3's rule): the target actor stays in eval mode and uses
        running statistics copied from the actor after every update.

    The actor's optimizer never gets weight decay; passing ``weight_decay`` in
    ``optimizer_kwargs`` is refused, use ``critic_l2``.

    Versus the reference code (navuboy/ddpg_biped, read for this):

    Equivalent:
      - 400-300 hidden layers, ReLU, tanh actor output; Adam (TF and torch defaults agree:
        betas 0.9/0.999, eps 1e-8); lr 1e-3 for both nets (SB3 uses one ``learning_rate``).
      - Actor BN on the input (identity activation) and on each hidden pre-activation
        (Linear with bias -> BN -> ReLU), none on the output; decay 0.9 = torch momentum 0.1
        (not TF's default 0.999), epsilon 1e-5; BN scale/shift not trained (``bn_affine=False``).
      - Critic L2: the reference adds ``0.01 * tf.nn.l2_loss(v)`` for every critic variable,
        biases included, and ``l2_loss`` is ``sum(v**2) / 2``: gradient ``0.01 * v``, exactly
        Adam's ``weight_decay=0.01`` (coupled L2, not AdamW) on all critic parameters.
        No factor of 2 to correct for.
      - Last layers of actor and critic, weight and bias, U(-3e-3, 3e-3); hidden layers
        U(+-1/sqrt(fan_in)) for weight and bias, which is torch's ``nn.Linear`` default.
      - Acting uses BN running statistics (reference ``action()`` has ``is_training=False``);
        the actor loss uses batch statistics (``is_training=True``). Actor and critic target
        parameters are Polyak-averaged (reference: ``ExponentialMovingAverage(1 - tau)``).

    Different:
      - Critic input: SB3 feeds [obs, action] to the first layer; the reference feeds the action
        into the second layer (``W2 h1 + W2_action a``). Same widths; the first layer has
        ``act_dim`` more inputs and the fan-in of the init differs accordingly.
      - Target actor BN: by default eval mode with running stats copied (tau = 1) from the
        actor after each update (SB3 TD3's rule); the reference runs the target actor with
        ``is_training=True`` (batch stats of the next-state batch, its own running stats,
        which it never uses). ``target_bn_batch_stats=True`` reproduces the reference.
      - Running-stat updates: the reference evaluates the actor in train mode twice per step on
        the same batch (once for the critic's action gradient, once in its train op), so its
        running stats move twice per step; SB3 does one train-mode forward per update.
      - ``num_batches_tracked`` is not copied to the target (irrelevant unless momentum=None).
      - With ``bn_affine=True`` BN scale/shift are trained and Polyak-averaged into the target
        (standard BN, not the reference).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *args: Any,
        critic_l2: float = PAPER_CRITIC_L2,
        bn_input: bool = True,
        bn_affine: bool = False,
        bn_momentum: float = PAPER_BN_MOMENTUM,
        final_init: float | None = PAPER_FINAL_INIT,
        target_bn_batch_stats: bool = False,
        **kwargs: Any,
    ):
        if "weight_decay" in (kwargs.get("optimizer_kwargs") or {}):
            raise ValueError("PaperDDPGPolicy: set the critic's L2 with critic_l2; the actor gets none")
        # Set before TD3Policy.__init__, which calls _build -> make_actor/make_critic.
        self.critic_l2 = float(critic_l2)
        self.bn_input = bn_input
        self.bn_affine = bn_affine
        self.bn_momentum = bn_momentum
        self.final_init = final_init
        self.target_bn_batch_stats = target_bn_batch_stats
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> BatchNormActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return BatchNormActor(**actor_kwargs, bn_input=self.bn_input, bn_affine=self.bn_affine,
                              bn_momentum=self.bn_momentum, final_init=self.final_init).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        critic = super().make_critic(features_extractor)
        for q_net in critic.q_networks:
            last = [m for m in q_net.modules() if isinstance(m, nn.Linear)][-1]
            _init_final_layer(last, self.final_init)
        return critic

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # TD3Policy._build gives both optimizers the same optimizer_kwargs; rebuild only the
        # critic's with L2 (it has taken no step yet, so nothing is lost).
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **{**self.optimizer_kwargs, "weight_decay": self.critic_l2},
        )

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        if self.target_bn_batch_stats:
            # SB3 keeps the target actor in eval mode forever; the reference computes targets
            # with batch statistics. Back to eval with the rest when acting.
            self.actor_target.set_training_mode(mode)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(critic_l2=self.critic_l2, bn_input=self.bn_input, bn_affine=self.bn_affine,
                    bn_momentum=self.bn_momentum, final_init=self.final_init,
                    target_bn_batch_stats=self.target_bn_batch_stats)
        return data


def paper_policy_kwargs() -> dict[str, Any]:
    """``policy_kwargs`` for ``DDPG(PaperDDPGPolicy, env, policy_kwargs=...)``: the reference networks."""
    return dict(
        net_arch=[400, 300],
        activation_fn=nn.ReLU,
        n_critics=1,
        critic_l2=PAPER_CRITIC_L2,
        bn_input=True,
        bn_affine=False,
        bn_momentum=PAPER_BN_MOMENTUM,
        final_init=PAPER_FINAL_INIT,
        target_bn_batch_stats=False,
    )
