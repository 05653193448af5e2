"""The documentation: the Sphinx site builds without a warning, and every code block of the README and the docs runs
(tests/doc_examples.py runs a page as a reader would, at reduced step counts)."""

import pathlib
import re
import subprocess
import sys

import pytest
import tomllib

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from doc_examples import blocks_of, commands_of, not_run_reason, reduced, run_page

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
PAGES = [page for page in PAGES if "_build" not in page.parts]


def page_id(page: pathlib.Path) -> str:
    return str(page.relative_to(ROOT))


def test_the_docs_build_without_a_warning(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(ROOT / "docs"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    for page in ("index", "guide/install", "guide/quickstart", "algorithms/ps_dqn", "benchmarks", "changelog"):
        assert (tmp_path / f"{page}.html").exists(), page
    # Parameters come from the docstrings, rendered once: the algorithm page shows the constructor's
    ps_dqn = (tmp_path / "algorithms" / "ps_dqn.html").read_text()
    assert "feedback_gradient_steps_after_stop" in ps_dqn and "consistency_prior" in ps_dqn


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_every_code_block_of_the_page_runs(page, tmp_path):
    run_page(page, tmp_path)  # raises, with the block's output, at the first block that fails


def test_the_readme_is_one_screen_of_a_few_and_has_no_history():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for history in ("re-run", "Re-run", "did not reproduce", "before it", "commit "):
        assert history not in readme, history
    for section in ("## Installation", "## Quick start", "make demo", "make test", "sb3-policy-shaping teach"):
        assert section in readme, section


def test_the_commands_a_test_cannot_run_are_right():
    """The install lines name extras that exist; the make targets exist (``make -n``)."""
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    checked = 0
    for page in PAGES:
        for block in blocks_of(page):
            if block.language != "bash":
                continue
            for command in commands_of(block.code):
                if not_run_reason(command) is None:
                    continue
                checked += 1
                for named in re.findall(r"\[([\w,\-]+)\]", command):
                    assert set(named.split(",")) <= extras, f"{page_id(page)}: {command}"
                target = re.match(r"^make (\w+)", command)
                if target:
                    result = subprocess.run(["make", "-n", target[1]], cwd=ROOT, capture_output=True, text=True)
                    assert result.returncode == 0, f"{page_id(page)}: {command}: {result.stderr}"
    assert checked >= 3  # the README's two commands and its install line at least


def test_the_runner_reduces_and_refuses_what_it_should(tmp_path):
    assert (
        reduced("sb3-policy-shaping sweep --scale paper --steps 100000")
        == "sb3-policy-shaping sweep --scale smoke --steps 300"
    )
    assert reduced("python -m sb3_policy_shaping.zoo train --algo ps_dqn").endswith(" -n 300")
    assert reduced("sb3-policy-shaping teach --fps 10") == "sb3-policy-shaping teach --fps 50"
    assert not_run_reason("make demo") and not_run_reason("pip install -e '.[human]'")
    assert not_run_reason("sb3-policy-shaping train --steps 10") is None
    page = tmp_path / "page.md"
    page.write_text("```python\nraise SystemExit(3)\n```\n")
    with pytest.raises(AssertionError, match="SystemExit"):
        run_page(page, tmp_path)
    page.write_text("```bash\nfalse\n```\n")
    with pytest.raises(AssertionError, match="exit 1"):
        run_page(page, tmp_path)
    page.write_text("```sh\necho hi\n```\n")
    with pytest.raises(AssertionError, match="cannot run"):
        run_page(page, tmp_path)
    page.write_text("```python\nx = 2\n```\n\n```python\nassert x == 2\nopen('out.txt', 'w').write(str(x))\n```\n")
    assert len(run_page(page, tmp_path).ran) == 2 and (tmp_path / "out.txt").read_text() == "2"
