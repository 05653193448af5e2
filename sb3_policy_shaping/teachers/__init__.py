from sb3_policy_shaping.teachers.base import CallableTeacher, Teacher, as_teacher
from sb3_policy_shaping.teachers.oracles import (
    REACHER_ORACLE_PATH,
    NoisyTeacher,
    QValueOracle,
    load_reacher_oracle,
    reacher_oracle_card,
)

__all__ = [
    "REACHER_ORACLE_PATH",
    "CallableTeacher",
    "NoisyTeacher",
    "QValueOracle",
    "Teacher",
    "as_teacher",
    "load_reacher_oracle",
    "reacher_oracle_card",
]
