from typing import Any, ClassVar

from sb3_contrib import QRDQN
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policy_shaping import paper
from sb3_policy_shaping.boltzmann_qrdqn.policies import BoltzmannQRDQNPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_policy_shaping.checks import check_positive_int
from sb3_policy_shaping.common.boltzmann import NO_EPSILON_GREEDY, BoltzmannExplorationMixin, make_discrete_env
from sb3_policy_shaping.common.policies import policy_aliases_of


class BoltzmannQRDQN(BoltzmannExplorationMixin, QRDQN):
    """
    sb3-contrib's QR-DQN with Boltzmann exploration over Q = the mean of the quantiles (eq. 4): the baseline of
    ``PolicyShapingQRDQN``, as ``BoltzmannDQN`` is that of ``PolicyShapingDQN``. QR-DQN's own targets are kept (no
    Double-Q). The Q-network's optimizer is Adam with ``fused=True`` where torch has it (see
    ``BoltzmannExplorationMixin``).

    QR-DQN: https://arxiv.org/abs/1710.10044

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param temperature_initial: T_0, the Boltzmann temperature at step 0 (> 0)
    :param temperature_final: T_min, the temperature it decays to (> 0)
    :param temperature_decay: time constant of the decay, in environment steps (> 0)
    :param learning_rate: QR-DQN's learning rate (the paper's DQN value, 1e-4, by default)
    :param target_update_interval: steps between target network updates (the paper's 2500 by default)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param kwargs: the other parameters of ``QRDQN`` (``buffer_size``, ``policy_kwargs``, ``seed``, ...), except the
        epsilon-greedy ones
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: BoltzmannQRDQNPolicy
    policy_partner: type = BoltzmannQRDQNPolicy

    def __init__(
        self,
        policy: str | type[BoltzmannQRDQNPolicy],
        env: GymEnv | str,
        temperature_initial: float = paper.TEMPERATURE_INITIAL,
        temperature_final: float = paper.TEMPERATURE_FINAL,
        temperature_decay: float = paper.TEMPERATURE_DECAY,
        learning_rate: float | Schedule = paper.DQN_LEARNING_RATE,
        target_update_interval: int = paper.TARGET_UPDATE_INTERVAL,
        verbose: int = 0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self._init_boltzmann(temperature_initial, temperature_final, temperature_decay, kwargs.get("policy_kwargs"))
        check_positive_int(target_update_interval, "target_update_interval")
        if kwargs.get("policy_kwargs") is not None:  # QRDQN adds its optimizer to policy_kwargs: not to the user's dict
            kwargs["policy_kwargs"] = dict(kwargs["policy_kwargs"])
        super().__init__(
            policy,
            make_discrete_env(env, verbose),
            **NO_EPSILON_GREEDY,
            learning_rate=learning_rate,
            target_update_interval=target_update_interval,
            verbose=verbose,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
