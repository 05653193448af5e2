"""
Speed: steps per second of SB3's DQN, BoltzmannDQN and PolicyShapingDQN (with the bundled oracle as teacher)
on DiscreteSparseReacher-v0, measured one after the other in this process, printed as ratios to DQN; and
PolicyShapingDQN with ``feedback_gradient_steps_after_stop=1`` (one gradient step per training once feedback
has stopped, instead of the default 4).

    python benchmarks/speed.py [--steps 100000] [--repeats 1]

The default budget is the paper's protocol: 100,000 steps, feedback during the first 10,000. Every algorithm
gets the same settings (learning rate 1e-4, target update every 2,500 steps, SB3's defaults otherwise) and one
torch thread. Targets: BoltzmannDQN / DQN time <= 1.05 and PolicyShapingDQN / DQN time <= 1.25.
"""

import argparse
import time

import torch as th
from stable_baselines3 import DQN

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN
from sb3_policy_shaping.teachers import load_reacher_oracle


def time_run(name: str, steps: int, seed: int) -> float:
    common = dict(learning_rate=1e-4, target_update_interval=2500, seed=seed, verbose=0)
    if name == "DQN":
        model = DQN("MlpPolicy", SPARSE_REACHER_ID, **common)
    elif name == "BoltzmannDQN":
        model = BoltzmannDQN("MlpPolicy", SPARSE_REACHER_ID, **common)
    elif name == "PolicyShapingDQN":
        model = PolicyShapingDQN("MlpPolicy", SPARSE_REACHER_ID, teacher=load_reacher_oracle(), **common)
    else:  # the lighter variant: one gradient step per training once feedback has stopped
        model = PolicyShapingDQN(
            "MlpPolicy", SPARSE_REACHER_ID, teacher=load_reacher_oracle(), feedback_gradient_steps_after_stop=1, **common
        )
    start = time.perf_counter()
    model.learn(steps)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--repeats", type=int, default=1, help="rounds of the three runs (default: 1)")
    args = parser.parse_args()
    th.set_num_threads(1)
    names = ["DQN", "BoltzmannDQN", "PolicyShapingDQN", "PolicyShapingDQN (1 step after stop)"]
    times: dict[str, list[float]] = {name: [] for name in names}
    for repeat in range(args.repeats):
        for name in names:
            times[name].append(time_run(name, args.steps, seed=repeat))
            print(f"round {repeat + 1}: {name}: {args.steps / times[name][-1]:.0f} steps/s", flush=True)
    baseline = sum(times["DQN"])
    boltzmann = sum(times["BoltzmannDQN"])
    print(f"\n{args.steps} steps x {args.repeats} round(s) on {SPARSE_REACHER_ID}, torch {th.__version__}, 1 thread")
    print("| algorithm | steps/s | time / DQN time | target | time / BoltzmannDQN time |")
    print("|---|---:|---:|---:|---:|")
    targets = {"DQN": "", "BoltzmannDQN": "<= 1.05", "PolicyShapingDQN": "<= 1.25", names[3]: "<= 1.25"}
    for name in names:
        total = sum(times[name])
        # The cost of the feedback alone: PolicyShapingDQN is a BoltzmannDQN with a teacher and an ensemble
        over_boltzmann = f"{total / boltzmann:.3f}" if name.startswith("PolicyShaping") else ""
        steps_per_second = args.steps * args.repeats / total
        print(f"| {name} | {steps_per_second:.0f} | {total / baseline:.3f} | {targets[name]} | {over_boltzmann} |")


if __name__ == "__main__":
    main()
