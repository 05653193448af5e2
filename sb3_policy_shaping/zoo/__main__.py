"""
    python -m sb3_policy_shaping.zoo train --algo ps_dqn --env DiscreteSparseReacher-v0 [rl-zoo3 train options]
    python -m sb3_policy_shaping.zoo enjoy --algo ps_dqn --env DiscreteSparseReacher-v0 -f logs/ [enjoy options]

Registers the package's algorithms (ps_dqn, ps_qrdqn, tamer_dqn, boltzmann_dqn) with rl-zoo3, then runs rl-zoo3's
own ``train`` or ``enjoy`` with the given options. For the package's algorithms ``train`` reads
``zoo_configs/<algo>.yml`` (from the current folder, else the package's source tree) unless ``-conf`` is given.
"""

import pathlib
import sys

from sb3_policy_shaping.zoo import ZOO_NAMES, register_algorithms


def _config_for(algo: str) -> str | None:
    for root in (pathlib.Path.cwd(), pathlib.Path(__file__).resolve().parents[2]):
        path = root / "zoo_configs" / f"{algo}.yml"
        if path.exists():
            return str(path)
    return None


def _option(argv: list[str], *names: str) -> str | None:
    for index, argument in enumerate(argv):
        for name in names:
            if argument == name and index + 1 < len(argv):
                return argv[index + 1]
            if argument.startswith(name + "="):
                return argument.split("=", 1)[1]
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in ("train", "enjoy"):
        print(__doc__)
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    command, options = argv[0], argv[1:]
    import sb3_policy_shaping  # noqa: F401  (registers DiscreteSparseReacher-v0)

    register_algorithms()
    algo = _option(options, "--algo")
    if command == "train" and algo in ZOO_NAMES and _option(options, "-conf", "--conf-file") is None:
        config = _config_for(algo)
        if config is not None:
            options += ["-conf", config]
    sys.argv = [f"rl_zoo3 {command}", *options]
    if command == "train":
        from rl_zoo3.train import train

        train()
    else:
        from rl_zoo3.enjoy import enjoy

        enjoy()
    return 0


if __name__ == "__main__":
    sys.exit(main())
