"""
    python -m sb3_policy_shaping.zoo train --algo ps_dqn --env DiscreteSparseReacher-v0 [rl-zoo3 train options]
    python -m sb3_policy_shaping.zoo enjoy --algo ps_dqn --env DiscreteSparseReacher-v0 -f logs/ [enjoy options]

Registers the package's algorithms (``ZOO_NAMES``: ps_dqn, ps_qrdqn, tamer_dqn, boltzmann_dqn, boltzmann_qrdqn) with
rl-zoo3, then runs rl-zoo3's own ``train`` or ``enjoy`` with the given options. For the package's algorithms ``train`` reads
``zoo_configs/<algo>.yml`` from the current folder (a user override) or else the configs shipped with the package
(``sb3_policy_shaping.zoo.configs``, built from the top-level ``zoo_configs/`` folder), unless ``-conf`` is given.
"""

import importlib.resources
import pathlib
import sys

from sb3_policy_shaping.envs import register_envs
from sb3_policy_shaping.zoo.algorithms import ZOO_NAMES, register_algorithms


def _shipped_config(name: str) -> pathlib.Path | None:
    """``zoo_configs/<name>`` as installed with the package. A wheel holds the folder as the package
    ``sb3_policy_shaping.zoo.configs`` (pyproject.toml maps the top-level folder onto it). An editable install
    (``pip install -e .``) cannot import that folder (it has no ``__init__.py``), nor can a source tree put on
    ``sys.path``: for them the ``zoo_configs/`` folder beside the package is read."""
    try:
        resource = importlib.resources.files("sb3_policy_shaping.zoo.configs") / name
    except ModuleNotFoundError:
        resource = None
    if resource is not None and resource.is_file():
        return pathlib.Path(str(resource))  # an installed package is a plain folder (a zipped one would need as_file())
    path = pathlib.Path(__file__).resolve().parents[2] / "zoo_configs" / name
    return path if path.is_file() else None


def _config_for(algo: str) -> str | None:
    """The default configuration of ``algo``: ``./zoo_configs/<algo>.yml`` if there is one, else the shipped one."""
    path = pathlib.Path.cwd() / "zoo_configs" / f"{algo}.yml"
    if path.is_file():
        return str(path)
    shipped = _shipped_config(f"{algo}.yml")
    return None if shipped is None else str(shipped)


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
    register_envs()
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
