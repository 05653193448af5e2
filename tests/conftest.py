import numpy as np
import pytest
import torch as th

import sb3_policy_shaping  # noqa: F401  (registers DiscreteSparseReacher-v0)

th.set_num_threads(1)


def first_action_teacher(observations, actions):
    """A toy teacher for any environment: action 0 is the optimal one."""
    return (np.asarray(actions) == 0).astype(np.float32)


@pytest.fixture(scope="session")
def reacher_oracle():
    from sb3_policy_shaping.teachers import load_reacher_oracle

    return load_reacher_oracle()
