"""The package's imports form layers, with no circle: envs -> teachers -> common -> algorithms -> applications."""

import ast
import pathlib
import subprocess
import sys

import pytest

import sb3_policy_shaping

PACKAGE_DIR = pathlib.Path(sb3_policy_shaping.__file__).parent
NAME = "sb3_policy_shaping"

#: Each layer may import only from its own layer and those before it
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("foundation", ("paper", "checks", "numpy_twin", "version", "rendering", "token_bucket", "subnormals")),
    ("envs", ("envs",)),
    ("teachers", ("teachers",)),
    ("common", ("common",)),
    ("algorithms", ("boltzmann_dqn", "boltzmann_qrdqn", "ps_dqn", "ps_qrdqn", "tamer_dqn")),
    ("applications", ("engine", "experiments", "zoo", "human", "cli", "__main__")),
    ("package", ("",)),  # sb3_policy_shaping/__init__.py: the public API, imported by nobody inside
]


def module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def package_modules() -> dict[str, pathlib.Path]:
    return {module_name(path): path for path in sorted(PACKAGE_DIR.rglob("*.py"))}


def imports_of(path: pathlib.Path, modules: dict[str, pathlib.Path]) -> set[str]:
    """The package's modules that ``path`` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # "from package import module" imports the module; "from module import name" the module
            names = [
                f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules else node.module
                for alias in node.names
            ]
        else:
            continue
        found.update(name for name in names if name == NAME or name.startswith(NAME + "."))
    return found


def layer_of(module: str) -> int:
    relative = module[len(NAME) + 1 :] if module != NAME else ""
    top = relative.split(".")[0]
    for index, (_, tops) in enumerate(LAYERS):
        if top in tops:
            return index
    raise AssertionError(f"{module} belongs to no layer: add it to LAYERS")


def import_graph() -> dict[str, set[str]]:
    modules = package_modules()
    return {name: imports_of(path, modules) - {name} for name, path in modules.items()}


def test_the_graph_holds_the_known_imports():
    # If the import finder found nothing, the tests below would pass trivially
    graph = import_graph()
    assert {f"{NAME}.boltzmann_dqn", f"{NAME}.common.policy_shaping"} <= graph[f"{NAME}.ps_dqn.ps_dqn"]
    assert f"{NAME}.experiments.runs" in graph[f"{NAME}.experiments.protocol"]
    assert f"{NAME}.paper" in graph[f"{NAME}.common.shaping"]
    # A function-level import counts too (experiments.runs imports the algorithms inside algorithm_registry)
    assert f"{NAME}.ps_dqn" in graph[f"{NAME}.experiments.runs"]


def test_no_relative_imports():
    for path in PACKAGE_DIR.rglob("*.py"):
        tree = ast.parse(path.read_text())
        assert not [node for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.level], path


def test_every_import_goes_down_the_layers():
    graph = import_graph()
    upward = [
        f"{module} ({LAYERS[layer_of(module)][0]}) imports {imported} ({LAYERS[layer_of(imported)][0]})"
        for module, imported_modules in graph.items()
        for imported in imported_modules
        if layer_of(imported) > layer_of(module)
    ]
    assert not upward, "\n".join(upward)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for successor in sorted(graph.get(node, ())):
            if state.get(successor) == 1:
                return [*path[path.index(successor) :], successor]
            if successor not in state:
                cycle = visit(successor)
                if cycle:
                    return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_no_import_circle():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle or [])


def test_the_checks_find_a_circle_and_an_upward_import():
    # The test's own machinery, on a made-up graph: it must be able to fail
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert layer_of(f"{NAME}.teachers.oracles") < layer_of(f"{NAME}.common.feedback")
    with pytest.raises(AssertionError, match="no layer"):
        layer_of(f"{NAME}.somewhere_new")


def test_the_core_imports_no_extra():
    # Ray, rl-zoo3 (and Optuna through it), the web server of the human extra (websockets, Playwright for its tests) are
    # optional: importing the package and its algorithms loads none of them
    extras = ("ray", "rl_zoo3", "optuna", "websockets", "playwright", "sb3_policy_shaping.human")
    code = (
        "import sys, sb3_policy_shaping, sb3_policy_shaping.experiments, sb3_policy_shaping.cli;"
        f"print(sorted(m for m in {extras!r} if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_no_module_outside_the_human_extra_imports_it():
    # The core (everything but sb3_policy_shaping.human, and the command line that starts it lazily) must work without
    # websockets: no module-level import of it or of the human package
    for path in PACKAGE_DIR.rglob("*.py"):
        if path.is_relative_to(PACKAGE_DIR / "human"):
            continue
        tree = ast.parse(path.read_text())
        for node in tree.body:
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            bad = [n for n in names if n.split(".")[0] == "websockets" or n.startswith(f"{NAME}.human")]
            assert not bad, f"{path} imports {bad} at module level"
