from sb3_policy_shaping.teachers.base import CallableTeacher, Teacher, as_teacher
from sb3_policy_shaping.teachers.oracles import (
    REACHER_ORACLE_PATH,
    AdviceTeacher,
    NoisyTeacher,
    QValueOracle,
    load_reacher_oracle,
    reacher_oracle_card,
)
from sb3_policy_shaping.teachers.people import (
    BoltzmannRationalTeacher,
    DelayedTeacher,
    PeriodicTeacher,
    RateLimitedTeacher,
    SparseTeacher,
    TeacherPanel,
    TeacherWrapper,
)

__all__ = [
    "REACHER_ORACLE_PATH",
    "AdviceTeacher",
    "BoltzmannRationalTeacher",
    "CallableTeacher",
    "DelayedTeacher",
    "NoisyTeacher",
    "PeriodicTeacher",
    "QValueOracle",
    "RateLimitedTeacher",
    "SparseTeacher",
    "Teacher",
    "TeacherPanel",
    "TeacherWrapper",
    "as_teacher",
    "load_reacher_oracle",
    "reacher_oracle_card",
]
