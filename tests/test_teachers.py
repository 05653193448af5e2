import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import DQN

from sb3_policy_shaping import SPARSE_REACHER_ID
from sb3_policy_shaping.teachers import (
    REACHER_ORACLE_PATH,
    CallableTeacher,
    NoisyTeacher,
    QValueOracle,
    Teacher,
    as_teacher,
    reacher_oracle_card,
)
from sb3_policy_shaping.teachers.oracles import model_q_values
from sb3_policy_shaping.teachers.train_oracle import evaluate_greedy


class FixedQModel:
    """Stands in for a trained DQN: Q-values given in advance, looked up by the first observation entry."""

    def __init__(self, table: np.ndarray) -> None:
        env = gym.make("CartPole-v1")
        self.model = DQN("MlpPolicy", env)
        self.table = table

    def oracle(self, tolerance: float = 0.025) -> QValueOracle:
        oracle = QValueOracle(self.model, tolerance)
        oracle.q_values = lambda obs: self.table[np.asarray(obs)[:, 0].astype(int)]  # type: ignore[method-assign]
        return oracle


def test_q_value_oracle_rule():
    table = np.array(
        [
            [10.0, 9.8, 9.7, 0.0, 10.0],  # within 2.5% of 10: >= 9.75
            [-4.0, -4.09, -4.11, -8.0, -4.2],  # negative Q: within 2.5% of |-4|: >= -4.1
            [0.0, 0.0, -1e-9, 1.0, 0.0],  # only the best when max Q is ... 1.0: >= 0.975
        ]
    )
    oracle = FixedQModel(table).oracle()
    expected = np.array([[1, 1, 0, 0, 1], [1, 1, 0, 0, 0], [0, 0, 0, 1, 0]], dtype=bool)
    obs = np.array([[0, 0, 0, 0], [1, 0, 0, 0], [2, 0, 0, 0]], dtype=np.float32)
    assert (oracle.optimal_actions(obs) == expected).all()
    # label() works on batches: one action per observation
    for action in range(5):
        labels = oracle.label(obs, np.full(3, action))
        assert labels.dtype == np.float32
        assert (labels == expected[:, action]).all()
    # A zero tolerance keeps only the maxima
    strict = FixedQModel(table).oracle(tolerance=0.0)
    assert strict.optimal_actions(obs).sum(axis=1).tolist() == [2, 1, 1]


def test_q_value_oracle_reads_a_real_model():
    model = DQN("MlpPolicy", "CartPole-v1", seed=0)
    oracle = QValueOracle(model)
    obs = np.random.default_rng(0).normal(size=(8, 4)).astype(np.float32)
    q = oracle.q_values(obs)
    assert q.shape == (8, 2)
    # The NumPy twin answers as the torch network does
    assert oracle._q_twin is not None and oracle._q_twin.available
    assert np.allclose(q, model_q_values(model, obs).numpy(), atol=1e-5)
    best = q.argmax(axis=1)
    assert (oracle.label(obs, best) == 1).all()
    assert isinstance(oracle, Teacher)


def test_noisy_teacher_flip_rate_and_reproducibility():
    always_right = CallableTeacher(lambda obs, actions: np.ones(len(actions)))
    obs, actions = np.zeros((200_000, 1)), np.zeros(200_000)
    for p in (1.0, 0.75, 0.6, 0.0):
        labels = NoisyTeacher(always_right, correctness=p, seed=1).label(obs, actions)
        # 200k draws: the standard error of the flip rate is at most 0.0012
        assert abs((1 - labels.mean()) - (1 - p)) < 0.005
    first = NoisyTeacher(always_right, correctness=0.7, seed=42).label(obs[:1000], actions[:1000])
    second = NoisyTeacher(always_right, correctness=0.7, seed=42).label(obs[:1000], actions[:1000])
    other = NoisyTeacher(always_right, correctness=0.7, seed=43).label(obs[:1000], actions[:1000])
    assert (first == second).all() and not (first == other).all()
    # Flips are independent of the label: zeros become ones as often
    never_right = NoisyTeacher(lambda obs, actions: np.zeros(len(actions)), correctness=0.75, seed=0)
    assert abs(never_right.label(obs, actions).mean() - 0.25) < 0.005


def test_teacher_protocol_and_bad_teachers():
    teacher = as_teacher(lambda obs, actions: np.zeros(len(actions)))
    assert isinstance(teacher, CallableTeacher) and isinstance(teacher, Teacher)
    with pytest.raises(TypeError, match="teacher"):
        as_teacher(42)
    with pytest.raises(ValueError, match="correctness"):
        NoisyTeacher(teacher, correctness=1.2)
    with pytest.raises(ValueError, match="tolerance"):
        QValueOracle(DQN("MlpPolicy", "CartPole-v1"), tolerance=-0.1)


def test_bundled_oracle_card(reacher_oracle):
    """The card describes the bundled model: its seed, steps and DQN settings are the model's own."""
    card = reacher_oracle_card()
    assert REACHER_ORACLE_PATH.exists()
    assert card["env"] == SPARSE_REACHER_ID
    model = reacher_oracle.model
    assert model.seed == card["seed"] and model.num_timesteps == card["kept_checkpoint_step"] <= card["steps"]
    settings = dict(card["dqn_settings"])
    assert model.policy_kwargs == settings.pop("policy_kwargs")
    assert model.train_freq.frequency == settings.pop("train_freq")
    assert {name: getattr(model, name) for name in settings} == settings
    assert f"train_oracle --steps {card['steps']} --seed {card['seed']}" in card["command"]


def test_bundled_oracle_reaches_the_goal(reacher_oracle):
    """The README's figures: >= 85% of 100 fresh episodes reach the goal, mean sparse return >= 20."""
    figures = evaluate_greedy(reacher_oracle.model, n_episodes=100, first_seed=50_000)
    assert figures["reach_rate"] >= 0.85
    assert figures["mean_sparse_return"] >= 20.0
    # A random policy, for scale
    env = gym.make(SPARSE_REACHER_ID)
    random_return = 0.0
    for episode in range(100):
        env.reset(seed=50_000 + episode)
        for _ in range(50):
            random_return += env.step(env.action_space.sample())[1] / 100
    assert random_return < 1.0


def test_bundled_oracle_labels(reacher_oracle):
    env = gym.make(SPARSE_REACHER_ID)
    obs, _ = env.reset(seed=0)
    batch = np.stack([obs] * 5)
    labels = reacher_oracle.label(batch, np.arange(5))
    # The greedy action is always labelled optimal; not every action is
    assert labels[reacher_oracle.q_values(batch[:1]).argmax()] == 1.0
    assert 1 <= labels.sum() <= 5


def test_train_oracle_refuses_a_negative_distance_weight(tmp_path):
    from sb3_policy_shaping.teachers.train_oracle import main, train_oracle

    with pytest.raises(ValueError, match="distance_weight must be >= 0"):
        train_oracle(steps=10, output=tmp_path, distance_weight=-1.0)
    with pytest.raises(SystemExit):
        main(["--distance-weight", "-0.5", "--output", str(tmp_path)])
    assert not any(tmp_path.iterdir())


def test_train_oracle_will_not_overwrite_the_bundled_oracle_with_another_reward():
    from sb3_policy_shaping.teachers.oracles import ORACLE_DIR
    from sb3_policy_shaping.teachers.train_oracle import train_oracle

    with pytest.raises(ValueError, match="would overwrite the bundled oracle"):
        train_oracle(steps=10, distance_weight=0.0, output=ORACLE_DIR)
