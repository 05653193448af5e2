"""
What torch's default number of threads costs the package's small networks on a CPU.

    python benchmarks/threads.py [--steps 5000] [--rounds 2]

Trains PolicyShapingDQN on DiscreteSparseReacher-v0 (the bundled oracle labels every step) with torch's default
number of threads and with one thread, interleaved over the rounds, each in a fresh process, and prints the steps
per second of each, with the machine's load average when it started (other work on the machine makes many
threads much slower: they wait for each other).
"""

import argparse
import json
import os
import subprocess
import sys
import time

CHILD = """
import json, sys, time, torch
threads = int(sys.argv[1])
if threads:
    torch.set_num_threads(threads)
from sb3_policy_shaping import PolicyShapingDQN
from sb3_policy_shaping.teachers import load_reacher_oracle
model = PolicyShapingDQN("MlpPolicy", "DiscreteSparseReacher-v0", teacher=load_reacher_oracle(), seed=0)
start = time.perf_counter()
model.learn(int(sys.argv[2]))
print(json.dumps({"threads": torch.get_num_threads(), "steps_per_second": int(sys.argv[2]) / (time.perf_counter() - start)}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000, help="steps per run (default: 5000)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds (default: 2)")
    args = parser.parse_args()
    environment = {key: value for key, value in os.environ.items() if key not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    print(f"cores: {os.cpu_count()}, load average at the start: {os.getloadavg()[0]:.2f}")
    results: dict[str, list[float]] = {"default": [], "one": []}
    for round_ in range(args.rounds):
        for name in ("default", "one") if round_ % 2 == 0 else ("one", "default"):
            threads = "0" if name == "default" else "1"
            output = subprocess.run(
                [sys.executable, "-c", CHILD, threads, str(args.steps)],
                env=environment,
                capture_output=True,
                text=True,
                check=True,
            ).stdout
            row = json.loads(output.strip().splitlines()[-1])
            results[name].append(row["steps_per_second"])
            print(f"round {round_}: {row['threads']} thread(s): {row['steps_per_second']:.0f} steps/s", flush=True)
    for name, values in results.items():
        print(f"{name} thread(s): {sum(values) / len(values):.0f} steps/s (mean of {len(values)})")
    print(f"one thread / default: {sum(results['one']) / sum(results['default']):.2f}x ({time.strftime('%Y-%m-%d')})")


if __name__ == "__main__":
    main()
