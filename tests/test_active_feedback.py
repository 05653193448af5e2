"""Fewer labels, well chosen: the heads' own views of the labels, active queries, and consistency="auto"."""

import pickle

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_policy_shaping import PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.common import TeacherFeedbackCallback
from sb3_policy_shaping.common import consistency as consistency_module
from sb3_policy_shaping.common.bootstrap import bootstrap_weights
from sb3_policy_shaping.common.consistency import ConsistencyEstimator, neighbour_pairs, pair_posterior
from sb3_policy_shaping.common.feedback_buffer import FeedbackBuffer
from sb3_policy_shaping.common.queries import QuerySchedule
from sb3_policy_shaping.common.shaping import consistency_loss, head_probabilities
from sb3_policy_shaping.teachers import TeacherPanel

# ---------------------------------------------------------------------------------------------------------------------
# Each head's view of the labels


def test_bootstrap_views_are_fixed_independent_and_keep_the_loss_scale():
    indices = np.arange(40_000)
    weights = bootstrap_weights(indices, 5, 0.5, seed=7)
    assert weights.shape == (40_000, 5) and weights.dtype == np.float32
    assert set(np.unique(weights)) == {0.0, 2.0}
    in_view = weights > 0
    # Each head sees about half the labels, the weights keep a mean of 1, and two heads' views are independent
    np.testing.assert_allclose(in_view.mean(axis=0), 0.5, atol=0.01)
    assert weights.mean() == pytest.approx(1.0, abs=0.01)
    assert (in_view[:, 0] == in_view[:, 1]).mean() == pytest.approx(0.5, abs=0.01)
    # The same label always gets the same view (whatever batch it comes in), another seed another view
    shuffled = np.random.default_rng(0).permutation(indices)[:1000]
    np.testing.assert_array_equal(bootstrap_weights(shuffled, 5, 0.5, seed=7), weights[shuffled])
    assert (bootstrap_weights(indices, 5, 0.5, seed=8) != weights).mean() > 0.4
    assert (bootstrap_weights(indices, 3, 0.8, seed=7) > 0).mean() == pytest.approx(0.8, abs=0.01)
    np.testing.assert_array_equal(bootstrap_weights(indices[:10], 5, 1.0, seed=7), np.ones((10, 5)))
    np.testing.assert_array_equal(bootstrap_weights(indices[:10], 1, 0.5, seed=7), np.ones((10, 1)))


def test_the_views_are_on_by_default_only_where_their_spread_is_used():
    assert PolicyShapingDQN("MlpPolicy", "CartPole-v1").feedback_bootstrap == 1.0
    queried = dict(feedback_query="uncertainty", feedback_budget=100)
    assert PolicyShapingDQN("MlpPolicy", "CartPole-v1", **queried).feedback_bootstrap == 0.5
    assert PolicyShapingDQN("MlpPolicy", "CartPole-v1", feedback_query="random", feedback_budget=100).feedback_bootstrap == 1.0
    assert PolicyShapingDQN("MlpPolicy", "CartPole-v1", feedback_bootstrap=0.7, **queried).feedback_bootstrap == 0.7


def test_weighted_consistency_loss_and_one_consistency_per_label():
    logits = th.tensor([[0.3, -1.2], [2.0, 0.5], [-0.7, 0.1]], dtype=th.float64)
    labels = th.tensor([[1.0], [0.0], [1.0]], dtype=th.float64)
    weights = th.tensor([[2.0, 0.0], [0.0, 2.0], [2.0, 2.0]], dtype=th.float64)
    per_label = th.stack([consistency_loss(logits[i : i + 1, j], labels[i], 0.7) for i in range(3) for j in range(2)])
    expected = (per_label * weights.reshape(-1)).mean()
    assert consistency_loss(logits, labels, 0.7, weights).item() == pytest.approx(expected.item())
    consistency = th.tensor([[0.9], [0.6], [0.75]], dtype=th.float64)
    expected = th.stack([consistency_loss(logits[i], labels[i], float(consistency[i])) for i in range(3)]).mean()
    assert consistency_loss(logits, labels, consistency).item() == pytest.approx(expected.item())


def ensemble_spreads(feedback_bootstrap: float, seed: int) -> tuple[float, float]:
    """
    Train the ensemble on noisy labels about observations near 0 (CartPole, the pole's angle decides); the
    heads' spread on the labelled (observation, action) pairs, and on the same pairs moved along the cart's
    position, which no label was about.
    """
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", seed=seed, feedback_bootstrap=feedback_bootstrap, consistency=0.75)
    rng = np.random.default_rng(seed)
    observations = (rng.normal(size=(500, 4)) * [0.05, 0.3, 0.05, 0.3]).astype(np.float32)
    actions = rng.integers(0, 2, 500)
    labels = ((observations[:, 2] > 0) == (actions == 1)).astype(np.float32)
    labels = np.where(rng.random(500) < 0.25, 1.0 - labels, labels).astype(np.float32)
    model.feedback_buffer.add(observations, actions, labels, np.arange(500))
    for _ in range(50):
        model.train_feedback()

    def spread(obs: np.ndarray) -> float:
        head_probs = head_probabilities(model.policy.feedback_net(th.as_tensor(obs)).detach().numpy())
        return float(head_probs[np.arange(len(actions)), :, actions].std(axis=1).mean())

    far = observations.copy()
    far[:, 0] += 1.0
    return spread(observations), spread(far)


def test_the_ensemble_spread_is_larger_far_from_the_labels():
    for seed in range(3):
        near, far = ensemble_spreads(0.5, seed)
        assert far > 2.0 * near, (seed, near, far)
        # Heads that all train on every label agree to three decimals even where no label was (the paper's ensemble)
        same_view_near, same_view_far = ensemble_spreads(1.0, seed)
        assert near > 10.0 * same_view_near and far > 5.0 * same_view_far, (seed, near, same_view_near)


# ---------------------------------------------------------------------------------------------------------------------
# Active queries


def run_schedule(schedule: QuerySchedule, scores_of=None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    asked, all_scores = [], []
    for start in range(0, schedule.period, n_envs):
        timesteps = np.arange(start, min(start + n_envs, schedule.period))
        scores = None if scores_of is None else scores_of(timesteps, rng)
        mask = schedule.select(timesteps, scores)
        asked.append(timesteps[mask])
        all_scores.append(np.zeros(len(timesteps)) if scores is None else scores)
    return np.concatenate(asked), np.concatenate(all_scores)


@pytest.mark.parametrize("budget", [1, 250, 2500])
def test_random_queries_spend_exactly_the_budget_uniformly(budget):
    asked, _ = run_schedule(QuerySchedule("random", budget, 10_000, seed=3), n_envs=4)
    assert len(asked) == len(set(asked.tolist())) == budget
    if budget >= 250:
        assert np.mean(asked < 5000) == pytest.approx(0.5, abs=0.1)
    another, _ = run_schedule(QuerySchedule("random", budget, 10_000, seed=4), n_envs=4)
    assert budget == 1 or not np.array_equal(asked, another)


def test_every_step_queries_stop_at_the_budget():
    schedule = QuerySchedule("every_step", 300, 1000)
    asked, _ = run_schedule(schedule, n_envs=8)
    np.testing.assert_array_equal(asked, np.arange(300))
    assert schedule.budget_left == 0
    unlimited = QuerySchedule("every_step", None, 1000)
    assert len(run_schedule(unlimited)[0]) == 1000 and unlimited.budget_left is None


@pytest.mark.parametrize("budget", [100, 1000, 2500])
def test_uncertainty_queries_ask_where_the_heads_disagree_most_spread_over_the_period(budget):
    schedule = QuerySchedule("uncertainty", budget, 10_000, seed=0)
    asked, scores = run_schedule(schedule, lambda timesteps, rng: rng.random(len(timesteps)))
    assert len(asked) <= budget and schedule.queries == len(asked) and schedule.budget_left == budget - len(asked)
    assert len(asked) == budget  # one query per block: the budget is spent by the end of the period
    # Past the warm-up, queries go to the steps of highest disagreement of their block (uniform scores: the
    # percentile of the step asked about among those of its block)
    block = 10_000 // budget
    chosen = asked[int(0.1 * budget) :]
    percentiles = [np.mean(scores[(t // block) * block : (t // block + 1) * block] <= scores[t]) for t in chosen]
    random_choice = (block + 1) / (2 * block)  # the mean percentile of a step drawn at random in a block
    assert np.mean(percentiles) > random_choice + 0.1, np.mean(percentiles)
    # ... spread over the period: each quarter gets about a quarter of the budget
    quarters = np.bincount(asked // 2500, minlength=4) / len(asked)
    np.testing.assert_allclose(quarters, 0.25, atol=0.08)


def test_uncertainty_queries_without_scores_are_random_and_never_past_the_budget():
    schedule = QuerySchedule("uncertainty", 200, 4000, seed=0)
    asked, _ = run_schedule(schedule, None, n_envs=3)
    assert len(asked) == 200 and len(set((asked // 20).tolist())) == 200  # one step at random in each block
    # Scores that rise all the time cannot make it go past the budget or spend it early
    schedule = QuerySchedule("uncertainty", 200, 4000, seed=0)
    asked, _ = run_schedule(schedule, lambda timesteps, rng: timesteps.astype(float), n_envs=3)
    assert len(asked) == 200 and np.mean(asked < 2000) == pytest.approx(0.5, abs=0.02)


def test_query_schedule_bad_input():
    with pytest.raises(ValueError, match="feedback_query must be one of"):
        QuerySchedule("often", 10, 100)
    with pytest.raises(ValueError, match=r"feedback_budget must be at most the feedback period \(feedback_stop = 100"):
        QuerySchedule("random", 101, 100)
    with pytest.raises(ValueError, match="feedback_query='uncertainty' needs a budget"):
        QuerySchedule("uncertainty", None, 100)
    with pytest.raises(ValueError, match="budget: give the query strategy too"):
        TeacherFeedbackCallback(lambda obs, actions: np.ones(len(actions)), budget=10)
    with pytest.raises(ValueError, match=r"budget must be at most the feedback period \(feedback_stop = 50"):
        TeacherFeedbackCallback(lambda obs, actions: np.ones(len(actions)), feedback_stop=50, query="random", budget=60)
    with pytest.raises(ValueError, match="query must be one of"):
        TeacherFeedbackCallback(lambda obs, actions: np.ones(len(actions)), query="often", budget=6)


class CountingTeacher:
    def __init__(self) -> None:
        self.asked: list[int] = []

    def label(self, observations, actions):
        self.asked.append(len(actions))
        return (np.asarray(actions) == 0).astype(np.float32)


def logged_values(tmp_path):
    """What the CSV logger in ``tmp_path`` wrote, by key."""
    import pandas as pd

    return pd.read_csv(tmp_path / "progress.csv")


@pytest.mark.parametrize("query", ["random", "uncertainty"])
def test_a_model_asks_its_teacher_only_within_its_budget(query, tmp_path):
    teacher = CountingTeacher()
    model = PolicyShapingDQN(
        "MlpPolicy", "CartPole-v1", teacher=teacher, seed=0, feedback_stop=600, feedback_query=query, feedback_budget=60
    )
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(800, log_interval=1)
    assert sum(teacher.asked) == len(model.feedback_buffer) == model.query_schedule.queries
    assert 50 <= len(model.feedback_buffer) <= 60 and model.query_schedule.budget_left == 60 - len(model.feedback_buffer)
    assert model.feedback_buffer.timesteps[: len(model.feedback_buffer)].max() < 600
    progress = logged_values(tmp_path)
    # (logged while feedback comes)
    assert progress["feedback/queries"].dropna().iloc[-1] == len(model.feedback_buffer)
    assert progress["feedback/budget_left"].dropna().iloc[-1] == 60 - len(model.feedback_buffer)
    assert progress["feedback/labels"].dropna().iloc[-1] == len(model.feedback_buffer)
    assert progress["feedback/budget_left"].dropna().is_monotonic_decreasing


def test_uncertainty_queries_use_the_disagreement_acting_computed(monkeypatch):
    teacher = CountingTeacher()
    model = PolicyShapingDQN(
        "MlpPolicy",
        "CartPole-v1",
        teacher=teacher,
        seed=1,
        feedback_stop=3000,
        feedback_query="uncertainty",
        feedback_budget=300,
    )
    seen: list[tuple[np.ndarray | None, np.ndarray]] = []
    select = model.query_schedule.select

    def recording_select(timesteps, scores=None):
        asked = select(timesteps, scores)
        seen.append((None if scores is None else scores.copy(), asked.copy()))
        return asked

    monkeypatch.setattr(model.query_schedule, "select", recording_select)
    forward_passes = []
    twin = model.policy.feedback_net.numpy_twin
    monkeypatch.setattr(model.policy.feedback_net, "numpy_twin", lambda obs: forward_passes.append(1) or twin(obs))
    model.learn(3000)
    # Scores come once the ensemble has trained, from the one forward pass acting makes per step
    with_scores = [(scores, asked) for scores, asked in seen if scores is not None]
    assert len(with_scores) > 2500 and len(forward_passes) == len(with_scores)
    scores = np.concatenate([s for s, _ in with_scores])
    asked = np.concatenate([a for _, a in with_scores])
    # Each query's score against those of its block of 10 steps (what it competed with): queries go to the
    # highest ones, where a random choice would be at 0.5 on average
    percentiles = [np.mean(scores[i - i % 10 : i - i % 10 + 10] <= scores[i]) for i in np.flatnonzero(asked)]
    assert np.mean(percentiles) > 0.7, np.mean(percentiles)
    # The score is the heads' spread on the action taken: checked on the last step
    outputs, actions = model._step_feedback_outputs, model._step_actions
    probs = head_probabilities(outputs)[0, :, actions[0]]
    assert model.query_scores()[0] == pytest.approx(probs.std())


def test_a_callback_may_bring_its_own_queries_and_a_new_run_gets_its_budget_again():
    teacher = CountingTeacher()
    model = TamerDQN("MlpPolicy", "CartPole-v1", seed=0, feedback_stop=400)
    callback = TeacherFeedbackCallback(teacher, feedback_stop=400, query="random", budget=25)
    model.learn(500, callback=callback)
    assert len(model.feedback_buffer) == 25 and callback.query_schedule.budget_left == 0
    model.learn(500, callback=callback)  # reset_num_timesteps=True: a new run
    assert len(model.feedback_buffer) == 50
    # A continued run goes on spending the callback's own budget (here: none left)
    model.learn(200, callback=callback, reset_num_timesteps=False)
    assert len(model.feedback_buffer) == 50 and callback.query_schedule.budget_left == 0
    with pytest.raises(ValueError, match="query: TamerDQN has no feedback ensemble"):
        model.learn(10, callback=TeacherFeedbackCallback(teacher, feedback_stop=400, query="uncertainty", budget=5))


def test_a_saved_model_keeps_its_views_estimates_and_budget(tmp_path):
    model = PolicyShapingDQN(
        "MlpPolicy",
        "CartPole-v1",
        teacher=CountingTeacher(),
        seed=0,
        feedback_stop=300,
        feedback_query="random",
        feedback_budget=100,
        consistency="auto",
    )
    model.learn(200)
    model.save(tmp_path / "model")
    loaded = PolicyShapingDQN.load(tmp_path / "model")
    assert loaded.bootstrap_seed == model.bootstrap_seed
    assert loaded.query_schedule.queries == model.query_schedule.queries
    np.testing.assert_array_equal(loaded.query_schedule._chosen, model.query_schedule._chosen)
    np.testing.assert_allclose(loaded.consistency_estimator.estimates(), model.consistency_estimator.estimates())
    assert loaded.consistency_estimator.n_pairs == model.consistency_estimator.n_pairs > 0
    np.testing.assert_array_equal(loaded.consistency_estimator.pair_counts, model.consistency_estimator.pair_counts)


# ---------------------------------------------------------------------------------------------------------------------
# consistency="auto"


LIAR_WARNING = "trainer 'liar' agree with the other labels of the same states less often than chance"


def synthetic_labels(consistency: list[float], n: int, seed: int, n_actions: int = 3):
    """
    Labels of trainers of known consistency on (observation, action) pairs of a smooth task: observations uniform
    in the unit square, action ``a`` optimal where the observation lies on one side of a line of its own.
    """
    rng = np.random.default_rng(seed)
    observations = rng.random((n, 2)).astype(np.float32)
    actions = rng.integers(0, n_actions, n)
    angle = np.pi * actions / n_actions
    optimal = observations[:, 0] * np.cos(angle) + observations[:, 1] * np.sin(angle) > 0.6
    trainers = rng.integers(0, len(consistency), n)
    right = rng.random(n) < np.asarray(consistency)[trainers]
    labels = np.where(right, optimal, ~optimal).astype(np.float64)
    return observations, actions, trainers, labels


def estimate(consistency: list[float], n: int, seed: int, prior: float = 0.8, batch: int = 100) -> ConsistencyEstimator:
    observations, actions, trainers, labels = synthetic_labels(consistency, n, seed)
    estimator = ConsistencyEstimator(prior=prior)
    # As in training: the labels arrive in batches, each paired with the earlier ones, then EM over every pair
    for end in range(batch, n + 1, batch):
        estimator.add_labels(observations[:end], actions[:end], labels[:end], trainers[:end])
        estimator.update()
    return estimator


@pytest.mark.parametrize("consistency", [[0.6], [0.75], [0.9], [0.9, 0.7, 0.55]])
def test_the_estimator_finds_known_consistencies(consistency):
    estimator = estimate(consistency, 5000 * len(consistency), seed=0)
    np.testing.assert_allclose(estimator.estimates(len(consistency)), consistency, atol=0.03)
    assert estimator.loss_consistency(np.arange(len(consistency))).min() >= 0.5
    # The prior is a starting point, not a bias: from 0.95 the estimates end in the same place
    from_high = estimate(consistency, 5000 * len(consistency), seed=0, prior=0.95)
    np.testing.assert_allclose(from_high.estimates(), consistency, atol=0.03)


def brute_force_pairs(observations, actions, start, radius, neighbours):
    scale = observations.std(axis=0) + 1e-8
    pairs = []
    for i in range(start, len(actions)):
        earlier = [j for j in range(i) if actions[j] == actions[i]]
        distances = [np.sqrt(np.mean(((observations[i] - observations[j]) / scale) ** 2)) for j in earlier]
        order = np.argsort(distances, kind="stable")[:neighbours]
        pairs += [(i, earlier[k]) for k in order if distances[k] <= radius]
    return sorted(pairs)


def test_neighbour_pairs_are_the_nearest_earlier_labels_of_the_same_action(monkeypatch):
    observations = np.array([[0.0], [0.01], [0.02], [0.5], [0.021], [0.0]])
    actions = np.array([0, 0, 1, 0, 0, 1])
    # Labels 4 and 5 are new: 4 pairs with 1 and 0 (action 0, nearest first; not 3, too far); 5 with 2 (action 1)
    later, earlier = neighbour_pairs(observations, actions, start=4, radius=0.2, neighbours=2)
    assert sorted(zip(later.tolist(), earlier.tolist())) == [(4, 0), (4, 1), (5, 2)]
    # At most `neighbours` per label, never a later one, never itself; nothing within a radius too small
    later, earlier = neighbour_pairs(observations, actions, start=0, radius=0.2, neighbours=1)
    assert sorted(zip(later.tolist(), earlier.tolist())) == [(1, 0), (4, 1), (5, 2)]
    assert len(neighbour_pairs(observations, actions, start=0, radius=1e-4, neighbours=5)[0]) == 0
    assert len(neighbour_pairs(observations, actions, start=6, radius=1.0, neighbours=5)[0]) == 0  # nothing new
    # The radius is per dimension of the standardised observations: scaling one of them changes nothing
    scaled = np.concatenate([observations, 1000.0 * observations], axis=1)
    later2, earlier2 = neighbour_pairs(scaled, actions, start=4, radius=0.2, neighbours=2)
    assert sorted(zip(later2.tolist(), earlier2.tolist())) == [(4, 0), (4, 1), (5, 2)]
    # Many labels, searched in blocks of the distance matrix (made small here): the same pairs as a brute force
    rng = np.random.default_rng(0)
    observations, actions = rng.random((300, 3)), rng.integers(0, 3, 300)
    monkeypatch.setattr(consistency_module, "SEARCH_BLOCK", 50)
    for start, at_least in ((0, 150), (120, 80), (299, 1)):
        later, earlier = neighbour_pairs(observations, actions, start=start, radius=0.3, neighbours=3)
        expected = brute_force_pairs(observations, actions, start, 0.3, 3)
        assert sorted(zip(later.tolist(), earlier.tolist())) == expected and len(expected) >= at_least


def test_the_posterior_is_bayes_rule():
    # Rate 0.5, both labels of trainers with C = 0.8: two positives give 0.64 / (0.64 + 0.04); a positive and a
    # negative leave the rate; C = 0.5 for both leaves the rate whatever the labels
    posterior = pair_posterior(
        np.array([1, 1, 1, 0]), np.array([1, 0, 1, 0]), np.array([0.8, 0.8, 0.5, 0.8]), np.array([0.8, 0.8, 0.5, 0.8]), 0.5
    )
    np.testing.assert_allclose(posterior, [0.64 / 0.68, 0.5, 0.5, 0.04 / 0.68])
    # A rate of optimal actions of 0.2, a positive label of a trainer with C = 0.9 and a negative one of a trainer
    # with C = 0.5: 0.2 * 0.9 / (0.2 * 0.9 + 0.8 * 0.1)
    posterior = pair_posterior(np.array([1]), np.array([0]), np.array([0.9]), np.array([0.5]), 0.2)
    np.testing.assert_allclose(posterior, [0.18 / 0.26])


def test_a_worse_than_chance_trainer_is_flagged_not_learnt_from_in_reverse():
    estimator = estimate([0.85, 0.3], 10_000, seed=2)
    estimates = estimator.estimates(2)
    assert estimates[0] == pytest.approx(0.85, abs=0.03) and estimates[1] == pytest.approx(0.3, abs=0.05)
    with pytest.warns(UserWarning, match=LIAR_WARNING):
        messages = estimator.check_better_than_chance(["honest", "liar"])
    assert len(messages) == 1 and estimator.check_better_than_chance(["honest", "liar"]) == []  # said once
    np.testing.assert_allclose(estimator.loss_consistency(np.array([0, 1])), [estimates[0], 0.5])


def test_the_mirror_image_is_ruled_out():
    # Every label's meaning flipped fits the pairs as well: EM started there (C = 0.15 and 0.7 for trainers at 0.85
    # and 0.3, a rate of optimal actions flipped too) must come back to the side where the two together are right
    # more often than wrong
    observations, actions, trainers, labels = synthetic_labels([0.85, 0.3], 10_000, seed=2)
    estimator = ConsistencyEstimator()
    estimator.add_labels(observations, actions, labels, trainers)
    estimator._started[:] = True
    estimator._estimates = np.array([0.15, 0.7])
    estimator.optimal_rate = 0.7
    estimator.update()
    np.testing.assert_allclose(estimator.estimates(), [0.85, 0.3], atol=0.05)
    # A lone trainer starts at EM_START whatever the prior (EM cannot leave C = 0.5): 0.6 comes out at 0.6, a lone
    # liar at 0.3 as its mirror image 0.7 (the pairs cannot tell them apart)
    for consistency, expected in ((0.6, 0.6), (0.3, 0.7)):
        assert estimate([consistency], 5000, seed=3, prior=0.5).estimates(1)[0] == pytest.approx(expected, abs=0.03)


def test_the_prior_holds_until_enough_labels_are_paired():
    estimator = ConsistencyEstimator(prior=0.8, min_labels=200, radius=0.01)
    n = 300
    observations = np.arange(n, dtype=np.float64).reshape(-1, 1) // 2  # labels two by two on one state (only)
    actions = np.zeros(n, dtype=int)
    labels = np.tile([0.0, 1.0], n // 2)  # which disagree: C = 0.5
    trainers = np.zeros(n, dtype=int)
    estimator.add_labels(observations[:100], actions[:100], labels[:100], trainers[:100])
    estimator.update()
    # 100 paired labels (50 pairs) say C is low: estimated lower, but the loss keeps the prior ...
    assert estimator.n_pairs == 50 and estimator.paired_labels()[0] == 100 and estimator.estimates(1)[0] < 0.7
    assert estimator.loss_consistency(np.array([0]))[0] == 0.8
    # ... until 200 are paired: then the estimate (at least 0.5)
    estimator.add_labels(observations, actions, labels, trainers)
    estimator.update()
    assert estimator.paired_labels()[0] == n
    assert estimator.loss_consistency(np.array([0]))[0] == pytest.approx(max(estimator.estimates(1)[0], 0.5))


def test_the_estimator_stays_at_its_prior_without_pairs():
    estimator = ConsistencyEstimator(prior=0.7)
    rng = np.random.default_rng(0)
    # Observations too far apart to pair (the labels say nothing about their trainer's consistency then)
    observations = rng.normal(size=(500, 20))
    estimator.add_labels(observations, rng.integers(0, 2, 500), rng.integers(0, 2, 500), np.zeros(500, dtype=int))
    estimator.update()
    assert estimator.n_pairs == 0 and len(estimator) == 500
    assert estimator.estimates(1)[0] == pytest.approx(0.7, abs=1e-9) and estimator.pooled_estimate() == 0.7
    for name, value in (("prior", 1.0), ("radius", 0.0), ("neighbours", 0), ("prior_strength", -1.0)):
        with pytest.raises(ValueError, match=name):
            ConsistencyEstimator(**{name: value})


def test_another_buffer_keeps_the_estimates_as_a_starting_point():
    observations, actions, trainers, labels = synthetic_labels([0.9, 0.6], 4000, seed=4)
    estimator = ConsistencyEstimator()
    estimator.add_labels(observations, actions, labels, trainers)
    estimator.update()
    before = estimator.estimates()
    estimator.reset()
    assert len(estimator) == 0 and estimator.n_pairs == 0
    # A few pairs of the new buffer move the estimates a little from where they were (the prior's new centre)
    estimator.add_labels(observations[:60], actions[:60], labels[:60], trainers[:60])
    estimator.update()
    assert 0 < estimator.n_pairs < 20
    np.testing.assert_allclose(estimator.estimates(), before, atol=0.05)


def test_an_estimator_saved_before_the_pairs_keeps_its_estimates_and_pairs_again():
    old = ConsistencyEstimator.__new__(ConsistencyEstimator)
    old.__dict__.update(
        {
            "prior": 0.8,
            "prior_strength": 20.0,
            "burn_in": 2000,
            "min_labels": 200,
            "predictions": np.full(300, 0.9),
            "trained_on": np.zeros(300, dtype=np.int64),
            "_estimates": np.array([0.66]),
            "_counts": np.array([300]),
            "warned": set(),
        }
    )
    restored = pickle.loads(pickle.dumps(old))  # (pickled with the old state, unpickled by today's class)
    assert restored.estimates()[0] == 0.66 and len(restored) == 0 and not hasattr(restored, "predictions")
    assert restored.loss_consistency(np.array([0]))[0] == 0.66  # its 300 counted labels still count
    # The first pairs start from the old estimate, not from EM_START; many more take it to the truth
    observations, actions, trainers, labels = synthetic_labels([0.9], 3000, seed=1)
    restored.add_labels(observations[:40], actions[:40], labels[:40], trainers[:40])
    restored.update()
    moved = restored.estimates()[0]
    assert restored.n_pairs > 0 and abs(moved - 0.66) < 0.04 and abs(moved - 0.66) < abs(moved - consistency_module.EM_START)
    restored.add_labels(observations, actions, labels, trainers)
    restored.update()
    assert restored.n_pairs > 1000 and restored.estimates()[0] == pytest.approx(0.9, abs=0.03)


def test_automatic_consistency_per_trainer_is_logged(tmp_path):
    def teacher(correctness, seed):
        rng = np.random.default_rng(seed)

        def label(observations, actions):
            right = (np.asarray(actions) == (np.asarray(observations)[:, 2] > 0)).astype(np.float32)
            return np.where(rng.random(len(right)) < correctness, right, 1.0 - right).astype(np.float32)

        return label

    panel = TeacherPanel([teacher(0.95, 0), teacher(0.6, 1)])
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=panel, seed=0, consistency="auto", feedback_stop=4000)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(4000, log_interval=1)
    estimates = model.consistency_estimates()
    assert list(estimates) == model.feedback_buffer.trainer_names and len(estimates) == 2
    first, second = estimates.values()
    assert first > second + 0.1 and 0.5 <= second < 1.0
    progress = logged_values(tmp_path)
    names = model.feedback_buffer.trainer_names
    assert {"feedback/consistency", f"feedback/consistency/{names[0]}", f"feedback/consistency/{names[1]}"} <= set(progress)
    with pytest.raises(ValueError, match=r"consistency_estimates: consistency is 1\.0, not 'auto'"):
        PolicyShapingDQN("MlpPolicy", "CartPole-v1").consistency_estimates()


def test_a_model_warns_of_a_worse_than_chance_trainer_when_it_trains_without_logs():
    # The warning comes with the training that moved the estimates, not with the logs (here there are none)
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", seed=0, consistency="auto")
    rng = np.random.default_rng(0)
    with pytest.warns(UserWarning, match=LIAR_WARNING):
        for _ in range(20):
            observations = rng.normal(size=(500, 4)).astype(np.float32)
            actions = rng.integers(0, 2, 500)
            right = (actions == (observations[:, 2] > 0)).astype(np.float32)
            model.feedback_buffer.add(observations[:400], actions[:400], right[:400], 0, "honest")
            model.feedback_buffer.add(observations[400:], actions[400:], 1.0 - right[400:], 0, "liar")
            model.train_feedback(20)
    assert model.consistency_estimates()["liar"] < 0.5 < model.consistency_estimates()["honest"]


def labelled_cartpole_model(consistency, n: int = 600, seed: int = 0) -> PolicyShapingDQN:
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", seed=seed, consistency=consistency)
    rng = np.random.default_rng(seed)
    observations = np.repeat(rng.normal(size=(n // 6, 4)), 6, axis=0).astype(np.float32)  # each state 6 times
    model.feedback_buffer.add(observations, rng.integers(0, 2, n), rng.integers(0, 2, n).astype(np.float32), 0)
    return model


def test_a_buffer_put_in_place_is_paired_anew():
    model = labelled_cartpole_model("auto")
    rng = np.random.default_rng(1)
    model.train_feedback(1)
    estimator = model.consistency_estimator
    assert len(estimator) == 600 and estimator.n_pairs > 500
    # Another buffer of the same size, whose observations are far apart: its labels have no pairs
    other = FeedbackBuffer(model.observation_space, model.action_space)
    far = rng.normal(size=(600, 4)).astype(np.float32)
    other.add(far, rng.integers(0, 2, 600), rng.integers(0, 2, 600).astype(np.float32), 0)
    model.feedback_buffer = other
    model.train_feedback(1)
    assert len(estimator) == 600 and estimator.n_pairs < 50


def test_a_label_given_again_is_estimated_afresh():
    model = labelled_cartpole_model("auto")
    model.train_feedback(1)
    estimator = model.consistency_estimator
    pairs_before = estimator.n_pairs
    resets = []
    reset = estimator.reset
    estimator.reset = lambda: (resets.append(1), reset())[1]
    model.train_feedback(1)  # nothing new: the estimates stand
    assert resets == []
    buffer = model.feedback_buffer
    positives = buffer.positive_rate * len(buffer)
    buffer.relabel(0, 1 - buffer.labels[0])  # the same step and action, labelled again
    assert buffer.positive_rate * len(buffer) == positives + (1 if buffer.labels[0] == 1 else -1)
    model.train_feedback(1)
    assert resets == [1] and len(estimator) == 600 and estimator.n_pairs == pairs_before  # paired anew, same pairs
    with pytest.raises(IndexError):
        buffer.relabel(600, 1)
    with pytest.raises(ValueError, match="label must be 0 or 1"):
        buffer.relabel(0, 0.5)


def test_a_buffer_with_fewer_trainers_after_another():
    observations, actions, trainers, labels = synthetic_labels([0.9, 0.7, 0.6], 3000, seed=5)
    estimator = ConsistencyEstimator()
    estimator.add_labels(observations, actions, labels, trainers)
    estimator.update()
    before = estimator.estimates()
    estimator.reset()
    keep = trainers < 2  # the third trainer is not in the new buffer
    estimator.add_labels(observations[keep], actions[keep], labels[keep], trainers[keep])
    estimator.update()
    after = estimator.estimates()
    assert len(after) == 3 and after[2] == before[2] and estimator.paired_labels()[2] == 0
    np.testing.assert_allclose(after[:2], [0.9, 0.7], atol=0.05)


def test_a_loaded_model_pairs_the_buffer_it_trains_on_anew(tmp_path):
    model = labelled_cartpole_model("auto")
    model.train_feedback(1)
    pairs, paired = model.consistency_estimator.n_pairs, model.consistency_estimator.paired_labels()
    assert pairs > 500
    model.save(tmp_path / "model")
    model.save_feedback_buffer(tmp_path / "labels")
    # Loaded with its buffer: the same pairs, the same labels paired (not counted twice)
    loaded = PolicyShapingDQN.load(tmp_path / "model")
    loaded.load_feedback_buffer(tmp_path / "labels")
    loaded.train_feedback(1)
    assert loaded.consistency_estimator.n_pairs == pairs
    np.testing.assert_array_equal(loaded.consistency_estimator.paired_labels(), paired)
    # Loaded without it, then given more labels than the old buffer had, far apart: none of the old pairs stays
    fresh = PolicyShapingDQN.load(tmp_path / "model")
    far = np.random.default_rng(1).normal(size=(1200, 4)).astype(np.float32)
    fresh.feedback_buffer.add(far, np.zeros(1200, dtype=int), np.ones(1200, dtype=np.float32), 0)
    fresh.train_feedback(1)
    assert len(fresh.consistency_estimator) == 1200 and fresh.consistency_estimator.n_pairs < 50


def test_a_known_consistency_keeps_no_buffer_for_the_estimator(tmp_path):
    model = labelled_cartpole_model(0.8)
    model.train_feedback(1)
    model.save_feedback_buffer(tmp_path / "labels")
    model.load_feedback_buffer(tmp_path / "labels")
    model.train_feedback(1)
    assert model.consistency_estimator is None and model._consistency_buffer is None
