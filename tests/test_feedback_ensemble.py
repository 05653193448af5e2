import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor

from sb3_policy_shaping.common import FeedbackBuffer, FeedbackEnsemble
from sb3_policy_shaping.common.shaping import ensemble_mean, feedback_log_probs, head_probabilities

OBS_SPACE = spaces.Box(-1, 1, shape=(3, 2), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(4)


def make_ensemble(**kwargs) -> FeedbackEnsemble:
    extractor = FlattenExtractor(OBS_SPACE)
    return FeedbackEnsemble(OBS_SPACE, ACTION_SPACE, extractor, extractor.features_dim, **kwargs)


def test_heads_differ_and_pi_f_is_the_mean_over_heads():
    ensemble = make_ensemble(n_heads=5)
    obs = th.rand(4, 3, 2)
    with th.no_grad():
        logits = ensemble(obs)
    assert not th.allclose(logits[:, 0], logits[:, 1])
    expected = th.sigmoid(logits.double()).mean(dim=1)
    assert np.allclose(ensemble_mean(head_probabilities(logits.numpy())), expected.numpy(), atol=1e-7)
    assert np.allclose(feedback_log_probs(logits.numpy()), expected.log().numpy(), atol=1e-6)
    extreme = np.array([[[-1e4, 1e4, 0.0]], [[-60.0, 60.0, 3.0]]]).transpose(1, 0, 2)
    log_probs = feedback_log_probs(extreme)
    assert np.isfinite(log_probs).all()
    # Exact far below the clamping floor (1e-30): log(mean(sigmoid(-60), sigmoid(-1e4 -> -80))) for action 0
    assert log_probs[0, 0] == pytest.approx(np.log((1 / (1 + np.exp(60.0)) + 1 / (1 + np.exp(80.0))) / 2), rel=1e-9)


def test_ensemble_size_must_be_positive():
    with pytest.raises(ValueError, match="n_heads"):
        make_ensemble(n_heads=0)


def test_feedback_buffer_grows_and_samples():
    buffer = FeedbackBuffer(OBS_SPACE, ACTION_SPACE, initial_capacity=2)
    rng = np.random.default_rng(0)
    observations = rng.uniform(size=(9, 3, 2)).astype(np.float32)
    buffer.add(observations[:4], [0, 1, 2, 3], [1, 0, 0, 1], [0, 1, 2, 3])
    buffer.add(observations[4:], [3, 3, 3, 3, 3], [1, 1, 1, 1, 0], 4)
    assert len(buffer) == 9 and buffer.capacity >= 9
    assert buffer.positive_rate == pytest.approx(6 / 9)
    assert buffer.recent_positive_rate(5) == pytest.approx(4 / 5)
    assert np.array_equal(buffer.observations[:9], observations)
    samples = buffer.sample(64)
    assert samples.observations.shape == (64, 3, 2)
    # Each sampled observation goes with its own action and label
    for obs, action, label in zip(samples.observations.numpy(), samples.actions.numpy(), samples.labels.numpy()):
        index = int(np.argmax((observations == obs).all(axis=(1, 2))))
        assert buffer.actions[index] == action and buffer.labels[index] == label


def test_feedback_buffer_bad_input():
    buffer = FeedbackBuffer(OBS_SPACE, ACTION_SPACE)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(4)
    with pytest.raises(ValueError, match="labels must be 0 or 1"):
        buffer.add(np.zeros((1, 3, 2)), [0], [0.5], 0)
    with pytest.raises(ValueError, match="labels for"):
        buffer.add(np.zeros((2, 3, 2)), [0, 1], [1], 0)
    with pytest.raises(ValueError, match="Discrete"):
        FeedbackBuffer(OBS_SPACE, spaces.Box(-1, 1, (2,)))


def test_dict_feedback_buffer():
    space = spaces.Dict({"a": spaces.Box(0, 1, (2,)), "b": spaces.Discrete(3)})
    buffer = FeedbackBuffer(space, ACTION_SPACE)
    buffer.add({"a": np.ones((2, 2)), "b": np.array([1, 2])}, [0, 1], [1, 0], 0)
    samples = buffer.sample(5)
    assert set(samples.observations) == {"a", "b"}
    assert samples.observations["a"].shape == (5, 2)


def test_observation_standardisation():
    th.manual_seed(0)
    ensemble = make_ensemble(n_heads=3)
    normalizer = ensemble.observation_normalizer
    assert normalizer is not None and ensemble._layers[0] is normalizer
    rng = np.random.default_rng(0)
    # Features of very different scales, as angles and velocities
    data = (rng.normal(size=(500, 3, 2)) * np.array([0.1, 1.0, 10.0, 0.01, 3.0, 1.0]).reshape(3, 2) + 5.0).astype(np.float32)
    ensemble.set_observation_statistics(data)
    with th.no_grad():
        standardised = normalizer(th.as_tensor(data.reshape(500, -1))).numpy()
    assert np.allclose(standardised.mean(axis=0), 0.0, atol=1e-4)
    assert np.allclose(standardised.std(axis=0), 1.0, atol=1e-3)
    # Outliers are clipped, as VecNormalize does
    far = np.full((1, 3, 2), 1e6, dtype=np.float32)
    with th.no_grad():
        assert normalizer(th.as_tensor(far.reshape(1, -1))).max().item() == pytest.approx(10.0)
    # The NumPy twin sees the statistics, also after they change
    with th.no_grad():
        assert np.allclose(ensemble.numpy_twin(data[:9]), ensemble(th.as_tensor(data[:9])).numpy(), atol=1e-4)
    ensemble.set_observation_statistics(data[:50] * 2.0)
    with th.no_grad():
        assert np.allclose(ensemble.numpy_twin(data[:9]), ensemble(th.as_tensor(data[:9])).numpy(), atol=1e-4)
    # The statistics are buffers: saved and loaded with the network, never trained
    assert {"observation_normalizer.mean", "observation_normalizer.std"} <= set(ensemble.state_dict())
    assert list(normalizer.parameters()) == []
    other = make_ensemble(n_heads=3)
    other.load_state_dict(ensemble.state_dict())
    assert th.equal(other.observation_normalizer.std, normalizer.std)


def test_observation_standardisation_off_and_for_images():
    assert make_ensemble(normalize_observations=False).observation_normalizer is None
    from stable_baselines3.common.torch_layers import NatureCNN

    image_space = spaces.Box(0, 255, shape=(3, 36, 36), dtype=np.uint8)
    extractor = NatureCNN(image_space, features_dim=16)
    ensemble = FeedbackEnsemble(image_space, ACTION_SPACE, extractor, 16)
    assert ensemble.observation_normalizer is None
    ensemble.set_observation_statistics(np.zeros((2, 3, 36, 36)))  # nothing to set: no error
