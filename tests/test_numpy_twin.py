"""Every NumPy twin of a network computes what the torch network computes, and follows its weights."""

import copy
import pickle

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from torch import nn

from sb3_policy_shaping import BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.common import FeedbackEnsemble
from sb3_policy_shaping.common.torch_layers import MultiHeadLinear, ObservationNormalizer
from sb3_policy_shaping.numpy_twin import BufferValues, NumpyTwin, clip, layer_twin
from sb3_policy_shaping.teachers import QValueOracle

OBS_SPACE = spaces.Box(-1, 1, shape=(3, 2), dtype=np.float32)


class Case:
    """A network with a twin: ``module`` holds its weights, ``torch_out`` / ``twin_out`` compute its output."""

    def __init__(self, obj, module, torch_out, twin_out, observation_shape):
        self.obj, self.module, self.torch_out, self.twin_out = obj, module, torch_out, twin_out
        self.observation_shape = observation_shape


def ensemble_case(**kwargs):
    th.manual_seed(0)
    extractor = FlattenExtractor(OBS_SPACE)
    ensemble = FeedbackEnsemble(OBS_SPACE, spaces.Discrete(4), extractor, extractor.features_dim, **kwargs)
    ensemble.set_observation_statistics(np.random.default_rng(1).normal(2.0, 3.0, size=(50, 3, 2)))
    return Case(ensemble, ensemble, lambda e, obs: e(th.as_tensor(obs)).numpy(), lambda e, obs: e.numpy_twin(obs), (3, 2))


def policy_q_case(algo, **kwargs):
    model = algo("MlpPolicy", "CartPole-v1", seed=0, **kwargs)
    return Case(
        model.policy,
        model.policy,
        lambda policy, obs: policy.q_values(th.as_tensor(obs)).numpy(),
        lambda policy, obs: policy._q_twin(obs),
        (4,),
    )


def policy_feedback_case(algo):
    model = algo("MlpPolicy", "CartPole-v1", seed=0)
    return Case(
        model.policy,
        model.policy.feedback_net,
        lambda policy, obs: policy.feedback_net(th.as_tensor(obs)).numpy(),
        lambda policy, obs: policy.feedback_net.numpy_twin(obs),
        (4,),
    )


def qrdqn_q_case(algo):
    model = algo("MlpPolicy", "CartPole-v1", seed=0, policy_kwargs=dict(n_quantiles=7))
    # The twin gives the quantiles; q_values_numpy turns them into Q-values
    return Case(
        model.policy,
        model.policy,
        lambda policy, obs: policy.q_values(th.as_tensor(obs)).numpy(),
        lambda policy, obs: policy._q_values_from_twin(policy._q_twin(obs).astype(np.float64)),
        (4,),
    )


def oracle_case():
    oracle = QValueOracle(DQN("MlpPolicy", "CartPole-v1", seed=0, policy_kwargs=dict(net_arch=[16])))
    return Case(
        oracle,
        oracle.model.policy,
        lambda teacher, obs: teacher.model.policy.q_net(th.as_tensor(obs)).numpy(),
        lambda teacher, obs: teacher._q_twin(obs),
        (4,),
    )


CASES = {
    "ensemble": lambda: ensemble_case(),
    "ensemble-one-head-linear": lambda: ensemble_case(n_heads=1, net_arch=[]),
    "ensemble-head-layers": lambda: ensemble_case(n_heads=3, net_arch=[16], head_arch=[8, 4]),
    "ensemble-tanh": lambda: ensemble_case(n_heads=2, net_arch=[8, 8], head_arch=[6], activation_fn=nn.Tanh),
    "ensemble-no-standardisation": lambda: ensemble_case(normalize_observations=False),
    "boltzmann-dqn-q": lambda: policy_q_case(BoltzmannDQN),
    "boltzmann-dqn-q-no-hidden": lambda: policy_q_case(BoltzmannDQN, policy_kwargs=dict(net_arch=[])),
    "ps-dqn-q": lambda: policy_q_case(PolicyShapingDQN, policy_kwargs=dict(net_arch=[5])),
    "ps-dqn-ensemble": lambda: policy_feedback_case(PolicyShapingDQN),
    "tamer-h": lambda: policy_feedback_case(TamerDQN),
    "boltzmann-qrdqn-q": lambda: qrdqn_q_case(BoltzmannQRDQN),
    "ps-qrdqn-q": lambda: qrdqn_q_case(PolicyShapingQRDQN),
    "ps-qrdqn-ensemble": lambda: policy_feedback_case(PolicyShapingQRDQN),
    "oracle-q": oracle_case,
}


def observations(case: Case, n: int = 7, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, *case.observation_shape)).astype(np.float32)


def assert_twin_is_torch(case: Case, obj=None, atol: float = 2e-5) -> None:
    obj = case.obj if obj is None else obj
    obs = observations(case)
    with th.no_grad():
        expected = case.torch_out(obj, obs)
    twin = case.twin_out(obj, obs)
    assert twin is not None, "a CPU MLP has a NumPy twin"
    assert twin.shape == expected.shape
    assert np.allclose(twin, expected, atol=atol), np.abs(twin - expected).max()


@pytest.mark.parametrize("name", list(CASES))
def test_twin_computes_the_torch_network(name):
    case = CASES[name]()
    assert_twin_is_torch(case)
    # It follows the weights: an optimizer step (in place), then load_state_dict from another network
    parameters = list(case.module.parameters())
    optimizer = th.optim.SGD(parameters, lr=0.5)
    for parameter in parameters:
        parameter.grad = th.randn_like(parameter)
    optimizer.step()
    assert_twin_is_torch(case)
    with th.no_grad():
        state = {key: value + 0.25 * th.randn_like(value) for key, value in case.module.state_dict().items()}
    case.module.load_state_dict(state)
    assert_twin_is_torch(case)
    # load_state_dict(assign=True) replaces the tensors themselves
    with th.no_grad():
        state = {key: value + 0.25 for key, value in case.module.state_dict().items()}
    case.module.load_state_dict(state, assign=True)
    assert_twin_is_torch(case)
    # Casts replace every tensor: the twin is rebuilt on the new ones
    pointers = [parameter.data_ptr() for parameter in case.module.parameters()]
    case.module.double().float()
    assert pointers != [parameter.data_ptr() for parameter in case.module.parameters()]
    assert_twin_is_torch(case)
    # A copy has a twin of its own weights
    duplicate = copy.deepcopy(case.obj)
    with th.no_grad():
        for parameter in case.module.parameters():
            parameter.mul_(-1.0)
    assert_twin_is_torch(case)
    assert_twin_is_torch(case, duplicate)
    obs = observations(case)
    assert not np.allclose(case.twin_out(case.obj, obs), case.twin_out(duplicate, obs))


def test_twin_pickles_without_its_views():
    case = CASES["ensemble"]()
    case.twin_out(case.obj, observations(case))  # the twin is built
    restored = pickle.loads(pickle.dumps(case.obj))
    # The restored twin reads the restored network's own tensors (not copies of the views of the original's)
    with th.no_grad():
        for parameter in restored.parameters():
            parameter.mul_(0.5)
    assert_twin_is_torch(case, restored)
    assert not np.allclose(case.twin_out(case.obj, observations(case)), case.twin_out(restored, observations(case)))


def test_no_twin_for_images_or_unknown_layers():
    image_space = spaces.Box(0, 255, shape=(3, 36, 36), dtype=np.uint8)
    extractor = NatureCNN(image_space, features_dim=16)
    ensemble = FeedbackEnsemble(image_space, spaces.Discrete(4), extractor, 16)
    assert not ensemble.numpy_twin.available
    assert ensemble.numpy_twin(np.zeros((1, 3, 36, 36), dtype=np.uint8)) is None
    flat = FlattenExtractor(OBS_SPACE)
    assert not NumpyTwin(lambda: (flat, OBS_SPACE, [nn.Linear(6, 3), nn.GELU()])).available
    assert NumpyTwin(lambda: (flat, OBS_SPACE, [nn.Linear(6, 3), nn.ReLU()])).available
    assert not NumpyTwin(lambda: None).available and NumpyTwin(lambda: None)(np.zeros((1, 6))) is None
    assert layer_twin(nn.GELU()) is None
    # The layers of the feedback networks bring their own twins
    assert layer_twin(MultiHeadLinear(2, 3, 4)) is not None and layer_twin(ObservationNormalizer(3)) is not None


def test_multi_head_linear_twin_with_shared_and_own_inputs():
    th.manual_seed(0)
    layer = MultiHeadLinear(3, 4, 2)
    twin = layer_twin(layer)
    shared = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    own = np.random.default_rng(1).normal(size=(5, 3, 4)).astype(np.float32)
    with th.no_grad():
        assert np.allclose(twin(shared), layer(th.as_tensor(shared)).numpy(), atol=1e-6)
        assert np.allclose(twin(own), layer(th.as_tensor(own)).numpy(), atol=1e-6)


@pytest.mark.parametrize("cls", [BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, TamerDQN])
def test_predict_on_numpy_observations_skips_the_tensors_and_answers_as_sb3(cls, monkeypatch):
    from stable_baselines3.common.policies import BasePolicy

    from .conftest import first_action_teacher

    feedback = {} if cls in (BoltzmannDQN, BoltzmannQRDQN) else dict(teacher=first_action_teacher, feedback_stop=100)
    model = cls("MlpPolicy", "CartPole-v1", learning_starts=10, seed=0, **feedback)
    model.learn(200)
    policy = model.policy
    observations = np.random.default_rng(0).normal(size=(7, 4)).astype(np.float32)
    # SB3's own path (through a tensor), then the policy's
    expected = BasePolicy.predict(policy, observations, deterministic=True)[0]
    np.random.seed(3)
    expected_sampled = BasePolicy.predict(policy, observations)[0]
    expected_single = BasePolicy.predict(policy, observations[0], deterministic=True)[0]
    monkeypatch.setattr(policy, "obs_to_tensor", lambda *args: pytest.fail("the NumPy path made a tensor"))
    actions, state = policy.predict(observations, deterministic=True)
    assert state is None and actions.dtype == expected.dtype and actions.shape == (7,) and (actions == expected).all()
    np.random.seed(3)
    assert (policy.predict(observations)[0] == expected_sampled).all()
    single = policy.predict(observations[0], deterministic=True)[0]
    assert single.shape == expected_single.shape == () and single == expected_single
    # A wrong shape is refused as SB3 refuses it
    with pytest.raises(ValueError, match="observation shape"):
        policy.predict(np.zeros((3, 5), dtype=np.float32))
    # A policy put in training mode acts in evaluation mode, as SB3's predict leaves it
    policy.set_training_mode(True)
    policy.predict(observations)
    assert not policy.training and not any(module.training for module in policy.modules())


def test_clip_is_numpys():
    rng = np.random.default_rng(0)
    values = rng.normal(scale=100.0, size=(7, 5, 3))
    values[0, 0, 0], values[1, 2, 1], values[2, 1, 2] = np.nan, np.inf, -np.inf
    for low, high in [(-80.0, 80.0), (0.0, 0.0), (rng.normal(size=(7, 1, 1)) - 1.0, rng.normal(size=(7, 1, 1)) + 1.0)]:
        expected = np.clip(values, low, high)
        result = clip(values, low, high)
        assert result.dtype == expected.dtype
        np.testing.assert_array_equal(result, expected)  # (NaN where np.clip gives NaN)
    float32 = values.astype(np.float32)
    assert clip(float32, -10.0, 10.0).dtype == np.float32


def test_buffer_values_read_and_write_the_buffers_and_follow_them():
    module = nn.Module()
    module.register_buffer("temperature", th.tensor(2.0))
    values = BufferValues(module)
    assert values.get("temperature") == 2.0
    values.set("temperature", 0.1)
    # Written as fill_ writes it (rounded to float32), and seen by the tensor
    assert module.temperature.item() == th.tensor(0.1).item() == values.get("temperature")
    module.temperature.fill_(3.0)
    assert values.get("temperature") == 3.0
    # A buffer replaced, cast or given new storage is followed
    module.load_state_dict({"temperature": th.tensor(4.0)}, assign=True)
    assert values.get("temperature") == 4.0
    module.double()
    values.set("temperature", 0.1)
    assert module.temperature.dtype == th.float64 and module.temperature.item() == 0.1
    module.temperature.data = th.tensor(5.0, dtype=th.float64)
    assert values.get("temperature") == 5.0
    values.set("temperature", 6.0)
    assert module.temperature.item() == 6.0
    # A copy (or an unpickled module) has its own views
    module.buffer_values = values
    twin = copy.deepcopy(module)
    twin.buffer_values.set("temperature", 7.0)
    assert twin.temperature.item() == 7.0 and module.temperature.item() == 6.0
    unpickled = pickle.loads(pickle.dumps(module))
    unpickled.buffer_values.set("temperature", 8.0)
    assert unpickled.temperature.item() == 8.0 and module.temperature.item() == 6.0
    with pytest.raises(KeyError):
        values.get("beta")


def test_the_policies_schedules_go_through_their_buffers():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", seed=0)
    model.learn(20)
    policy = model.policy
    assert policy.temperature.item() == pytest.approx(model.temperature, rel=1e-6)
    assert policy.beta.item() == pytest.approx(model.beta, rel=1e-6)
    # What a user writes into the buffers is what acting uses
    observation = model.env.reset()
    q_values = policy.q_values_numpy(observation)
    for temperature in (2.0, 0.01):
        policy.temperature.fill_(temperature)
        expected = (q_values - q_values.max(axis=1, keepdims=True)) / np.float32(temperature)
        np.testing.assert_allclose(policy.action_logits(observation), expected, rtol=1e-12)
