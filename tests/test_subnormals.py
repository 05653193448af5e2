"""Subnormal floats are flushed to zero while the package's networks compute, and only then."""

import numpy as np
import pytest
import torch as th

from sb3_policy_shaping import BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.subnormals import flushing_subnormals, subnormals_flushed

ENV = "DiscreteSparseReacher-v0"


def torch_flushes() -> bool:
    # The probe of torch's own kernels (what the flushing is for)
    return th.tensor(1e-40, dtype=th.float32).mul(1.0).item() == 0.0


@pytest.fixture(params=[False, True], ids=["not-flushing-before", "flushing-before"])
def setting_before(request):
    th.set_flush_denormal(request.param)
    yield request.param
    th.set_flush_denormal(False)


def test_the_probe_tells_what_torch_does(setting_before):
    assert flushing_subnormals() is torch_flushes() is setting_before


def test_the_previous_setting_is_put_back_even_after_an_error(setting_before):
    with subnormals_flushed():
        assert flushing_subnormals() and torch_flushes()
        # Products with a subnormal operand give zero inside
        assert th.tensor([1e-40], dtype=th.float32).mul(1.0).item() == 0.0
    assert flushing_subnormals() is setting_before
    with pytest.raises(KeyError), subnormals_flushed():
        raise KeyError("inside")
    assert flushing_subnormals() is torch_flushes() is setting_before


@pytest.mark.parametrize("cls", [BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, TamerDQN])
def test_training_and_acting_flush_and_put_the_setting_back(cls, setting_before, reacher_oracle):
    kwargs = dict(learning_starts=50, buffer_size=500, seed=0)
    if cls in (PolicyShapingDQN, TamerDQN):
        kwargs.update(teacher=reacher_oracle, feedback_stop=100)
    model = cls("MlpPolicy", ENV, **kwargs)
    seen: dict[str, list[bool]] = {"train": [], "act": [], "user": []}

    replay_sample = model.replay_buffer.sample

    def recording_replay_sample(*args, **kwargs):
        seen["train"].append(flushing_subnormals())
        return replay_sample(*args, **kwargs)

    model.replay_buffer.sample = recording_replay_sample
    action_logits = model.policy.action_logits

    def recording_action_logits(*args, **kwargs):
        seen["act"].append(flushing_subnormals())
        return action_logits(*args, **kwargs)

    model.policy.action_logits = recording_action_logits
    if cls in (PolicyShapingDQN, TamerDQN):
        feedback_sample = model.feedback_buffer.sample

        def recording_feedback_sample(*args, **kwargs):
            seen.setdefault("feedback", []).append(flushing_subnormals())
            return feedback_sample(*args, **kwargs)

        model.feedback_buffer.sample = recording_feedback_sample

    def user_callback(locals_, globals_):
        seen["user"].append(flushing_subnormals())
        return True

    model.learn(200, callback=user_callback)
    assert flushing_subnormals() is setting_before
    assert len(seen["train"]) > 10 and all(seen["train"])
    assert len(seen["act"]) >= 200 and all(seen["act"])
    if cls in (PolicyShapingDQN, TamerDQN):
        assert len(seen["feedback"]) > 10 and all(seen["feedback"])
    # The user's code between them runs with the user's setting
    assert len(seen["user"]) == 200 and all(value is setting_before for value in seen["user"])
    observation = np.zeros(model.observation_space.shape, dtype=np.float32)
    model.predict(observation)
    assert seen["act"][-1] and flushing_subnormals() is setting_before
